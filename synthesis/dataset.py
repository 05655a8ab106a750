"""The dataset driver: objects, camera, splits, one :class:`Synthesizer` per output folder."""

import numbers
import pathlib

import numpy as np
from tqdm import tqdm

from core.geometry import LINEMOD_CAMERA_MATRIX, LINEMOD_IMAGE_SIZE
from synthesis.meshes import make_objects
from synthesis.scenes import _Backgrounds, _scene_record, render_scene
from synthesis.user_models import check_models_fit, load_user_objects
from synthesis.writers import OCCLUSION_FOLDER, BopWriter, LinemodWriter

LAYOUTS = ("linemod", "occlusion", "bop")
LIGHTING_MODES = ("standard", "varied")

# Linemod's camera as (fx, fy, cx, cy), for its 640x480 images (geometry.LINEMOD_CAMERA_MATRIX).
LINEMOD_CAMERA = tuple(float(value) for value in (
    LINEMOD_CAMERA_MATRIX[0, 0], LINEMOD_CAMERA_MATRIX[1, 1], LINEMOD_CAMERA_MATRIX[0, 2], LINEMOD_CAMERA_MATRIX[1, 2]))


def camera_matrix_for(width, height, camera=None):
    """The camera matrix: ``camera`` (fx, fy, cx, cy), or Linemod's scaled to the image size."""
    if camera is None:
        scale_x, scale_y = width / LINEMOD_IMAGE_SIZE[0], height / LINEMOD_IMAGE_SIZE[1]
        fx, fy, cx, cy = LINEMOD_CAMERA
        camera = (fx * scale_x, fy * scale_y, cx * scale_x, cy * scale_y)
    fx, fy, cx, cy = (float(value) for value in camera)
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def split_image_ids(num_images, train_fraction, rng):
    """Image ids of the training split (sorted); the rest are the test split.

    With at least two images and 0 < ``train_fraction`` < 1 both splits get at least one image.
    """
    if not 0.0 <= train_fraction <= 1.0:
        raise ValueError(f"train_fraction must be in [0, 1], got {train_fraction}")
    num_train = round(train_fraction * num_images)
    if num_images >= 2 and 0.0 < train_fraction < 1.0:
        num_train = min(max(num_train, 1), num_images - 1)
    return {int(i) for i in rng.permutation(num_images)[:num_train]}


def _check_arguments(
    layout, num_images, instances_per_object, min_depth, max_depth, occlusion, min_visible_fraction, max_rotation_deg
):
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    if num_images < 1:
        raise ValueError(f"num_images must be at least 1, got {num_images}")
    if instances_per_object < 1:
        raise ValueError(f"instances_per_object must be at least 1, got {instances_per_object}")
    if instances_per_object > 1 and layout != "bop":
        raise ValueError("instances_per_object > 1 needs layout 'bop': Linemod files cannot tell instances apart")
    if not 0 < min_depth <= max_depth:
        raise ValueError(f"need 0 < min_depth <= max_depth, got {min_depth}, {max_depth}")
    if not 0.0 <= occlusion <= 1.0:
        raise ValueError(f"occlusion must be in [0, 1], got {occlusion}")
    if not 0.0 <= min_visible_fraction <= 1.0:
        raise ValueError(f"min_visible_fraction must be in [0, 1], got {min_visible_fraction}")
    if max_rotation_deg is not None and not 0.0 <= max_rotation_deg <= 180.0:
        raise ValueError(f"max_rotation_deg must be in [0, 180] or None, got {max_rotation_deg}")


def _check_photo_options(lighting, blur, noise, model_scale):
    if lighting not in LIGHTING_MODES:
        raise ValueError(f"lighting must be one of {LIGHTING_MODES}, got {lighting!r}")
    if blur < 0 or noise < 0:
        raise ValueError(f"blur and noise must be at least 0, got {blur}, {noise}")
    if not model_scale > 0:
        raise ValueError(f"model_scale must be positive, got {model_scale}")


def _check_user_ids(objects, layout):
    if layout == "occlusion" and any(obj.object_id == int(OCCLUSION_FOLDER) for obj in objects):
        source = next(obj.source for obj in objects if obj.object_id == int(OCCLUSION_FOLDER))
        raise ValueError(
            f"{source}: object id {OCCLUSION_FOLDER} is the Occlusion folder data/{OCCLUSION_FOLDER} in the occlusion "
            "layout: use --layout bop or linemod, or renumber the model"
        )


class Synthesizer:
    """Renders and writes one dataset image at a time (``synthesize`` drives it; the benchmark
    times :meth:`add_image`).

    Args:
        out_dir (str | os.PathLike): dataset root (created).
        **options: the keyword arguments of :func:`synthesize` except ``progress``.
    """

    def __init__(
        self,
        out_dir,
        layout=None,
        num_objects=3,
        num_images=20,
        seed=0,
        train_fraction=0.15,
        width=640,
        height=480,
        camera=None,
        instances_per_object=1,
        min_depth=600.0,
        max_depth=1200.0,
        occlusion=0.3,
        min_visible_fraction=0.5,
        max_rotation_deg=None,
        models_dir=None,
        object_ids=None,
        symmetric_ids=None,
        object_color=None,
        model_scale=1.0,
        backgrounds_dir=None,
        lighting="standard",
        blur=0.0,
        noise=0.0,
    ):
        if layout is None:
            layout = "bop" if models_dir is not None else "linemod"
        _check_photo_options(lighting, blur, noise, model_scale)
        if not all(isinstance(side, numbers.Integral) and side >= 1 for side in (width, height)):
            raise ValueError(f"width and height must be whole numbers of pixels >= 1, got {width!r}, {height!r}")
        _check_arguments(
            layout,
            num_images,
            instances_per_object,
            min_depth,
            max_depth,
            occlusion,
            min_visible_fraction,
            max_rotation_deg,
        )
        self.root, self.layout, self.num_images = pathlib.Path(out_dir), layout, num_images
        self.width, self.height = width, height
        self.camera_matrix = camera_matrix_for(width, height, camera)
        # Independent streams per image: image k does not change when num_images does.
        object_seed, split_seed, *self.image_seeds = np.random.SeedSequence(seed).spawn(2 + num_images)
        depth_range = (min_depth, max_depth)
        if models_dir is None:
            self.objects = make_objects(num_objects, np.random.default_rng(object_seed))
        else:
            self.objects = load_user_objects(models_dir, object_ids, symmetric_ids, object_color, model_scale)
            _check_user_ids(self.objects, layout)
            check_models_fit(self.objects, self.camera_matrix, width, height, depth_range)
        num_objects = len(self.objects)
        self.train_ids = split_image_ids(num_images, train_fraction, np.random.default_rng(split_seed))
        if layout == "bop":
            self.writer = BopWriter(self.root, self.objects, self.camera_matrix, width, height)
        else:
            self.writer = LinemodWriter(self.root, self.objects, self.camera_matrix, occlusion=layout == "occlusion")
        self.instances = [index for index in range(num_objects) for _ in range(instances_per_object)]
        self.options = {
            "depth_range": depth_range,
            "occlusion": occlusion,
            "min_visible_fraction": min_visible_fraction,
            "max_rotation_deg": max_rotation_deg,
            "lighting": lighting,
            "blur": blur,
            "noise": noise,
        }
        self.backgrounds = _Backgrounds(backgrounds_dir)

    def add_image(self, image_id):
        """Renders image ``image_id`` and writes its files; returns its :class:`Scene`."""
        rng = np.random.default_rng(self.image_seeds[image_id])
        result, rotations, translations = render_scene(
            self.objects,
            self.instances,
            self.camera_matrix,
            self.width,
            self.height,
            self.options,
            self.backgrounds,
            rng,
        )
        scene = _scene_record(
            image_id, image_id in self.train_ids, self.objects, self.instances, rotations, translations, result
        )
        self.writer.add(scene, result)
        return scene

    def finish(self):
        """Writes the annotation and model files; returns the summary dict."""
        self.writer.finish()
        return _summary(self.root, self.layout, self.objects, self.num_images, self.train_ids, self.camera_matrix)


def synthesize(out_dir, layout=None, num_objects=3, num_images=20, seed=0, progress=False, **options):
    """Renders a dataset into ``out_dir``.

    Args:
        out_dir (str | os.PathLike): dataset root (created).
        layout (str | None): ``linemod``, ``occlusion`` or ``bop`` (see synthesize.py's docstring);
            None for ``bop`` with ``models_dir`` and ``linemod`` without.
        num_objects (int): number of distinct procedural objects (ignored with ``models_dir``).
        num_images (int): number of images.
        seed (int): seed of everything; the same seed gives byte-identical files.
        progress (bool): show a tqdm progress bar.
        **options: further keywords of :class:`Synthesizer`:
            ``train_fraction`` (float, 0.15): share of images in the training split;
            ``width``, ``height`` (int, 640, 480): image size in pixels;
            ``camera`` (tuple | None): fx, fy, cx, cy; None for Linemod's, scaled to the image size;
            ``instances_per_object`` (int, 1): instances of every object per image (``bop`` only);
            ``min_depth``, ``max_depth`` (float, 600, 1200): object-origin depth range, mm;
            ``occlusion`` (float, 0.3): probability of placing an instance next to an earlier one;
            ``min_visible_fraction`` (float, 0.5): every instance keeps this share of its silhouette;
            ``max_rotation_deg`` (float | None, None): rotations within this angle of the canonical
            view (``CANONICAL_ROTATION``) instead of uniform on SO(3);
            ``models_dir`` (str | None, None): the user's PLYs and models_info file instead of
            procedural objects; ``object_ids``, ``symmetric_ids``, ``object_color`` and
            ``model_scale`` as :func:`synthesis.user_models.load_user_objects`;
            ``backgrounds_dir`` (str | None, None): the user's photos instead of the bundled ones;
            ``lighting`` (``standard`` | ``varied``), ``blur`` (px), ``noise`` (grey levels): see
            :func:`synthesis.scenes.render_scene`.

    Returns:
        dict: ``root``, ``layout``, ``objects`` (id, name, symmetric, diameter), ``symmetric_ids``,
        ``num_images``, ``train_ids``, ``test_ids``, ``camera_matrix`` and ``paths``.
    """
    synthesizer = Synthesizer(out_dir, layout, num_objects, num_images, seed, **options)
    for image_id in tqdm(range(num_images), desc=f"synthesize {synthesizer.layout}", unit="img", disable=not progress):
        synthesizer.add_image(image_id)
    return synthesizer.finish()


def _summary(root, layout, objects, num_images, train_ids, camera_matrix):
    if layout == "bop":
        paths = {"models": str(root / "models"), "train": str(root / "train"), "test": str(root / "test")}
    else:
        paths = {"models": str(root / "models"), "data": str(root / "data")}
        if layout == "occlusion":
            paths["occlusion"] = str(root / "data" / OCCLUSION_FOLDER)
    return {
        "root": str(root),
        "layout": layout,
        "objects": [
            {"id": obj.object_id, "name": obj.name, "symmetric": obj.symmetric, "diameter": obj.diameter}
            for obj in objects
        ],
        "symmetric_ids": [obj.object_id for obj in objects if obj.symmetric],
        "num_images": num_images,
        "train_ids": sorted(train_ids),
        "test_ids": sorted(set(range(num_images)) - train_ids),
        "camera_matrix": camera_matrix.tolist(),
        "paths": paths,
    }
