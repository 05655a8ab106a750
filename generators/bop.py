"""Reader of the BOP layout (Hodaň et al., BOP challenge), every instance of every object.

Layout (as ``lmo_sample/bop`` and ``synthesize.py --layout bop``)::

    models/obj_OOOOOO.ply, models/models_info.json, [models/objects.json]
    <split>/<scene>/rgb/IIIIII.png (or .jpg), <split>/<scene>/mask/IIIIII_KKKKKK.png,
    <split>/<scene>/scene_gt.json, scene_camera.json, [scene_gt_info.json, mask_visib/]

The scene files are read by the one BOP scene reader, ``generators.io.bop_scene``; the camera
matrix comes per image from ``scene_camera.json``. Instance k of an image has the
mask ``mask/{image:06d}_{k:06d}.png`` and keeps its own row, so several instances of one object
stay apart. The box is taken from the full (amodal) ``mask``, not ``mask_visib``: the
Linemod masks the original implementation trained on are full silhouettes too, and the full mask
keeps the box consistent with the projected model for occluded objects.

Symmetric objects default to those with ``symmetries_discrete`` or ``symmetries_continuous`` in
``models_info.json``; names come from ``models/objects.json`` when present, else ``obj_OOOOOO``.

Example:
    >>> generator = BOPGenerator("lmo", train=False, input_size=256)  # doctest: +SKIP
    >>> generator.size(), generator.num_classes()  # doctest: +SKIP
    (20, 8)
"""
import os

import numpy as np

from generators.common import Generator
from generators.files import (
    DatasetError,
    catalog_names,
    catalog_symmetric,
    parse_pose,
    read_mask,
    read_object_catalog,
    read_rgb,
)
from generators.io import bop_scene
from generators.object_models import load_models_info

# Split folders tried in order when none is given.
TRAIN_SPLITS = ("train", "train_pbr", "train_real", "train_synt")
TEST_SPLITS = ("test",)
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif")
SYMMETRY_FIELDS = ("symmetries_discrete", "symmetries_continuous")
# Training instances need at least this visible share of their silhouette (``visib_fract`` of
# scene_gt_info.json): BOP counts an instance as a target only when at least 10% of it is visible
# (Hodaň et al., ECCV 2018; bop_toolkit's visib_gt_min = 0.1), so an instance the benchmark would
# never ask for is not taught either. The test split keeps every instance by default.
DEFAULT_MIN_VISIBLE_FRACTION = 0.1


class BOPGenerator(Generator):
    """All scenes of one BOP split.

    Args:
        root (str): the BOP dataset folder (holding ``models/`` and the split folders).
        train (bool): reads the first existing of ``TRAIN_SPLITS`` when True, ``test`` otherwise.
        split (str | None): explicit split folder name (e.g. ``"test"``), overrides ``train``'s
            choice of folder; ``train`` still decides augmentation defaults and empty-mask checks.
        object_ids (Iterable[int] | None): restrict the classes (default: every model in
            ``models_info.json``); instances of other objects are not read.
        min_visible_fraction (float | None): skip instances whose ``visib_fract`` in
            ``scene_gt_info.json`` is below this (they stay in the image, unannotated); None gives
            ``DEFAULT_MIN_VISIBLE_FRACTION`` for training and 0 (keep all) otherwise. Without
            ``scene_gt_info.json`` every instance is kept.
        **kwargs: see :class:`generators.common.Generator`.
    """

    def __init__(self, root, train=True, split=None, object_ids=None, min_visible_fraction=None, **kwargs):
        super().__init__(train=train, **kwargs)
        if min_visible_fraction is None:
            min_visible_fraction = DEFAULT_MIN_VISIBLE_FRACTION if train else 0.0
        if not 0.0 <= float(min_visible_fraction) <= 1.0:
            raise ValueError(f"min_visible_fraction must be in [0, 1], got {min_visible_fraction}")
        self.min_visible_fraction = float(min_visible_fraction)
        self.root = os.fspath(root)
        self.split = self._choose_split(split)
        models_dir = os.path.join(self.root, "models")
        info_path = os.path.join(models_dir, "models_info.json")
        models_info = load_models_info(info_path)
        self._models_info_path, self._models_info_ids = info_path, set(models_info)
        known = sorted(models_info) if object_ids is None else sorted(int(i) for i in object_ids)
        missing = [i for i in known if i not in models_info]
        if missing:
            raise DatasetError(f"{info_path}: no entry for object ids {missing} (has {sorted(models_info)})")
        catalog = read_object_catalog(models_dir)
        symmetric = {i for i, info in models_info.items() if any(info.get(field) for field in SYMMETRY_FIELDS)}
        if catalog_symmetric(catalog):
            symmetric |= catalog_symmetric(catalog)
        self._register_objects(
            known,
            catalog_names(catalog, known, lambda i: f"obj_{i:06d}"),
            models_info,
            {i: os.path.join(models_dir, f"obj_{i:06d}.ply") for i in known},
            symmetric,
        )
        self._images = []
        split_dir = os.path.join(self.root, self.split)
        for scene in sorted(name for name in os.listdir(split_dir) if os.path.isdir(os.path.join(split_dir, name))):
            self._images.extend(self._read_scene(os.path.join(split_dir, scene)))
        if not self._images:
            raise DatasetError(f"{split_dir}: no annotated image of objects {known}")

    def _choose_split(self, split):
        candidates = (split,) if split is not None else (TRAIN_SPLITS if self.train else TEST_SPLITS)
        for name in candidates:
            if os.path.isdir(os.path.join(self.root, name)):
                return name
        existing = sorted(
            name for name in os.listdir(self.root) if os.path.isdir(os.path.join(self.root, name)) and name != "models"
        ) if os.path.isdir(self.root) else []
        raise FileNotFoundError(
            f"BOP split folder {' or '.join(candidates)} not found in {self.root}; "
            f"existing folders: {existing} (choose one with --train-split / --test-split)"
        )

    def _read_scene(self, scene_dir):
        """The annotated images of one scene folder, by image id (``generators.io.bop_scene`` reads the files)."""
        gt_path = os.path.join(scene_dir, bop_scene.SCENE_GT_FILE)
        scene = bop_scene.read_scene(scene_dir, with_info=self.min_visible_fraction > 0.0)
        images = [self._read_image(scene_dir, gt_path, scene[im_id]) for im_id in sorted(scene)]
        return [image for image in images if image is not None]

    def _read_image(self, scene_dir, gt_path, image):
        """One image's record: its camera and the instances of the chosen objects, visible enough."""
        instances = []
        for instance, entry in enumerate(image.instances):
            context = f"image {image.im_id}, instance {instance}"
            if entry.obj_id not in self._models_info_ids:
                raise DatasetError(f"{gt_path}: {context}: obj_id {entry.obj_id} has no entry in {self._models_info_path}")
            if entry.obj_id not in self._object_id_to_label:
                continue
            if image.visible_fractions is not None and image.visible_fractions[instance] < self.min_visible_fraction:
                continue
            # The reader keeps the file's matrix; training checks it and takes the nearest rotation.
            pose = {"cam_R_m2c": entry.rotation, "cam_t_m2c": entry.translation}
            rotation, translation = parse_pose(pose, gt_path, context)
            mask_path = os.path.join(scene_dir, "mask", f"{image.im_id:06d}_{instance:06d}.png")
            if not os.path.isfile(mask_path):
                raise FileNotFoundError(f"mask not found: {mask_path} ({context} of {gt_path})")
            instances.append((entry.obj_id, rotation, translation, mask_path))
        if not instances:
            return None
        return {
            "image_path": _find_image(scene_dir, image.im_id, gt_path),
            "camera_matrix": image.camera.camera_matrix,
            "instances": instances,
        }

    def size(self):
        return len(self._images)

    def image_path(self, image_index):
        return self._images[image_index]["image_path"]

    def mask_path(self, image_index):
        paths = [instance[3] for instance in self._images[image_index]["instances"]]
        return paths[0] if len(paths) == 1 else f"{os.path.dirname(paths[0])}/{os.path.basename(paths[0])[:6]}_*.png"

    def load_image(self, image_index):
        return read_rgb(self.image_path(image_index))

    def load_mask(self, image_index):
        """(H, W, N) uint8, channel k the full mask of instance k (instances overlap)."""
        masks = [read_mask(instance[3]) for instance in self._images[image_index]["instances"]]
        shapes = {mask.shape for mask in masks}
        if len(shapes) > 1:
            raise DatasetError(f"{self.mask_path(image_index)}: instance masks differ in size {sorted(shapes)}")
        return np.stack(masks, axis=-1)

    def load_camera_matrix(self, image_index):
        return self._images[image_index]["camera_matrix"].copy()

    def _read_annotations(self, image_index):
        instances = self._images[image_index]["instances"]
        return {
            "labels": np.array([self.object_id_to_label(instance[0]) for instance in instances], dtype=np.int64),
            "rotations": np.array([instance[1] for instance in instances], dtype=np.float64).reshape(-1, 3),
            "translations": np.array([instance[2] for instance in instances], dtype=np.float64).reshape(-1, 3),
            "mask_values": np.arange(len(instances), dtype=np.int64),
        }


def _find_image(scene_dir, image_id, gt_path):
    for extension in IMAGE_EXTENSIONS:
        path = os.path.join(scene_dir, "rgb", f"{image_id:06d}{extension}")
        if os.path.isfile(path):
            return path
    raise FileNotFoundError(
        f"rgb image not found: {os.path.join(scene_dir, 'rgb', f'{image_id:06d}')}"
        f"{{{','.join(IMAGE_EXTENSIONS)}}} (image {image_id} of {gt_path})"
    )
