"""Scenes: backgrounds, random poses that keep every object in view, and one rendered image."""

import dataclasses
import os

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from core.geometry import project_points
from synthesis.rasteriser import render

BACKGROUND_IMAGES = (
    "astronaut", "coffee", "chelsea", "rocket", "hubble_deep_field",
    "immunohistochemistry", "brick", "grass", "gravel", "camera",
)  # fmt: skip
AMBIENT_RANGE = (0.35, 0.55)
# --lighting varied: wider than the standard light, so that a detector does not learn one light.
VARIED_AMBIENT_RANGE = (0.2, 0.6)
INTENSITY_RANGE = (0.6, 1.3)
# The light stays at least this much (of a unit normal draw) on the camera side, so that front
# faces are lit.
VARIED_LIGHT_MIN_FRONT = 0.3
# Below this sigma a Gaussian blur changes no 8-bit pixel noticeably.
MIN_BLUR_SIGMA = 0.3
MAX_BACKGROUND_SIDE_PX = 2048
# Projected models keep this many pixels from the image border.
VIEW_MARGIN_PX = 2
MAX_PLACEMENT_TRIES = 200
MAX_SCENE_TRIES = 50
POSE_DECIMALS = 8
# The canonical view of ``max_rotation_deg``: the model z axis points up in the image, tilted 25°
# towards the camera (the top is seen), and the object is turned 30° about that axis, so that
# two sides and the top of a box face the camera. Camera frame: x right, y down, z forward.
CANONICAL_ROTATION = Rotation.from_euler("x", 115.0, degrees=True) * Rotation.from_euler("z", 30.0, degrees=True)


class _Backgrounds:
    """Random crops of background photographs, loaded once.

    Args:
        directory (str | os.PathLike | None): the user's photos (any size; every file that
            OpenCV reads, in name order); None for the photographs that ship with scikit-image.

    Raises:
        ValueError: ``directory`` is not a folder or holds no readable image (names the folder).
    """

    def __init__(self, directory=None):
        self.photos = _bundled_photos() if directory is None else _user_photos(directory)

    def sample(self, rng, width, height):
        photo = self.photos[rng.integers(len(self.photos))]
        photo_height, photo_width = photo.shape[:2]
        aspect = width / height
        crop_width = min(photo_width, photo_height * aspect) * rng.uniform(0.5, 1.0)
        crop_height = crop_width / aspect
        x = rng.uniform(0, photo_width - crop_width)
        y = rng.uniform(0, photo_height - crop_height)
        crop = photo[int(y) : int(y + crop_height), int(x) : int(x + crop_width)]
        if rng.uniform() < 0.5:
            crop = crop[:, ::-1]
        return cv2.resize(np.ascontiguousarray(crop), (width, height), interpolation=cv2.INTER_LINEAR)


def _bundled_photos():
    import skimage.data  # deferred: only the synthesiser needs scikit-image

    photos = []
    for name in BACKGROUND_IMAGES:
        photo = np.asarray(getattr(skimage.data, name)())
        if photo.ndim == 2:
            photo = np.repeat(photo[..., None], 3, axis=-1)
        photos.append(np.ascontiguousarray(photo[..., :3]))
    return photos


def _user_photos(directory):
    directory = os.fspath(directory)
    if not os.path.isdir(directory):
        raise ValueError(f"--backgrounds {directory}: not a directory")
    names = sorted(name for name in os.listdir(directory) if os.path.isfile(os.path.join(directory, name)))
    photos = []
    for name in names:
        photo = cv2.imread(os.path.join(directory, name), cv2.IMREAD_COLOR)
        if photo is None:
            continue  # not an image (a README, a thumbnail database): skipped
        scale = MAX_BACKGROUND_SIDE_PX / max(photo.shape[:2])
        if scale < 1.0:  # large photos are cropped to 640x480 anyway; keep memory bounded
            photo = cv2.resize(photo, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        photos.append(np.ascontiguousarray(cv2.cvtColor(photo, cv2.COLOR_BGR2RGB)))
    if not photos:
        raise ValueError(f"--backgrounds {directory}: no readable image among {len(names)} files (png, jpg, ...)")
    return photos


@dataclasses.dataclass
class Scene:
    """One image's annotations.

    Attributes:
        image_id (int): image id.
        train (bool): in the training split.
        object_ids (list[int]): per instance.
        rotations (np.ndarray): (N, 3, 3).
        translations (np.ndarray): (N, 3) mm.
        boxes (np.ndarray): (N, 4) int ``[x, y, w, h]`` of the full masks.
        visible_boxes (np.ndarray): (N, 4) int, of the visible masks (-1 when invisible).
        pixel_counts (np.ndarray): (N,) full-mask pixels.
        visible_pixel_counts (np.ndarray): (N,) visible-mask pixels.
    """

    image_id: int
    train: bool
    object_ids: list
    rotations: np.ndarray
    translations: np.ndarray
    boxes: np.ndarray
    visible_boxes: np.ndarray
    pixel_counts: np.ndarray
    visible_pixel_counts: np.ndarray


def mask_box(mask):
    """``[x, y, w, h]`` of a mask with ``w = x_max - x_min`` (bop_toolkit), or -1s when empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]


def _varied_light(rng):
    """Any direction of the half space facing the camera, an intensity and an ambient share."""
    direction = rng.normal(size=3)
    direction[2] = -abs(direction[2]) - VARIED_LIGHT_MIN_FRONT
    return direction / np.linalg.norm(direction), rng.uniform(*VARIED_AMBIENT_RANGE), rng.uniform(*INTENSITY_RANGE)


def _photo_effects(image, blur, noise, rng):
    """A random Gaussian blur (sigma up to ``blur`` px) and sensor noise (std ``noise`` levels)."""
    if blur > 0:
        sigma = rng.uniform(0.0, blur)
        if sigma >= MIN_BLUR_SIGMA:
            image = cv2.GaussianBlur(image, (0, 0), sigma)
    if noise > 0:
        noisy = image.astype(np.float32) + rng.normal(0.0, noise, image.shape).astype(np.float32)
        image = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return image


def _random_light(rng):
    # Towards the camera side (negative z), so that front faces are lit.
    direction = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), -rng.uniform(0.5, 1.5)])
    return direction / np.linalg.norm(direction)


def _place(mesh, rotation, camera_matrix, width, height, depth_range, anchor, rng):
    """A translation that keeps the whole projected mesh inside the image, or None."""
    fx, fy, cx, cy = camera_matrix[0, 0], camera_matrix[1, 1], camera_matrix[0, 2], camera_matrix[1, 2]
    for _ in range(MAX_PLACEMENT_TRIES):
        depth = rng.uniform(*depth_range)
        if anchor is None:
            center = rng.uniform([0, 0], [width, height])
        else:
            center_xy, radius = anchor
            angle = rng.uniform(0, 2 * np.pi)
            center = center_xy + rng.uniform(0.6, 1.3) * radius * np.array([np.cos(angle), np.sin(angle)])
        translation = np.array([(center[0] - cx) * depth / fx, (center[1] - cy) * depth / fy, depth])
        uv = project_points(mesh.points, rotation, translation, camera_matrix)
        if uv.min() >= VIEW_MARGIN_PX and np.all(
            uv.max(0) <= [width - 1 - VIEW_MARGIN_PX, height - 1 - VIEW_MARGIN_PX]
        ):
            return translation, (uv.mean(0), 0.5 * (uv.max(0) - uv.min(0)).mean())
    return None, None


def random_rotations(count, rng, max_rotation_deg=None):
    """Model-to-camera rotations: uniform on SO(3), or within ``max_rotation_deg`` of the canonical view.

    With ``max_rotation_deg`` the rotation is ``delta * CANONICAL_ROTATION``, where ``delta`` turns
    about a uniformly random axis (camera frame) by an angle drawn so that its rotation vector is
    uniform in the ball of that radius; the angle to the canonical view never exceeds it.

    Args:
        count (int): how many.
        rng (np.random.Generator): random numbers.
        max_rotation_deg (float | None): largest angle to the canonical view; None for SO(3).

    Returns:
        np.ndarray: (count, 3, 3).
    """
    if max_rotation_deg is None:
        return Rotation.random(count, random_state=rng).as_matrix()
    axes = rng.normal(size=(count, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.radians(max_rotation_deg) * rng.uniform(size=count) ** (1.0 / 3.0)
    return (Rotation.from_rotvec(axes * angles[:, None]) * CANONICAL_ROTATION).as_matrix()


def _random_poses(meshes, camera_matrix, width, height, depth_range, occlusion, rng, max_rotation_deg=None):
    rotations = random_rotations(len(meshes), rng, max_rotation_deg)
    translations, placed = [], []
    for mesh, rotation in zip(meshes, rotations):
        anchor = placed[rng.integers(len(placed))] if placed and rng.uniform() < occlusion else None
        translation, footprint = _place(mesh, rotation, camera_matrix, width, height, depth_range, anchor, rng)
        if translation is None and anchor is not None:
            translation, footprint = _place(mesh, rotation, camera_matrix, width, height, depth_range, None, rng)
        if translation is None:
            return None, None
        translations.append(translation)
        placed.append(footprint)
    return rotations, np.array(translations)


def render_scene(objects, instances, camera_matrix, width, height, options, backgrounds, rng):
    """Draws poses until every instance is visible enough, then renders the scene.

    Args:
        objects (list[SyntheticObject]): the dataset's objects.
        instances (list[int]): index into ``objects`` per instance.
        camera_matrix (np.ndarray): (3, 3).
        width (int): image width.
        height (int): image height.
        options (dict): ``depth_range`` (mm, mm), ``occlusion`` (probability of placing an
            instance next to an earlier one), ``min_visible_fraction`` and, optionally,
            ``max_rotation_deg`` (see :func:`random_rotations`), ``lighting`` (``standard``: a
            random direction towards the camera side and ambient share; ``varied``: any direction
            facing the camera, wider ambient range and an intensity factor), ``blur`` (largest
            Gaussian sigma, px) and ``noise`` (Gaussian std, grey levels), applied to the image only.
        backgrounds (_Backgrounds): background photographs.
        rng (np.random.Generator): this image's random numbers.

    Returns:
        tuple: (RenderResult, rotations (N, 3, 3), translations (N, 3)).

    Raises:
        RuntimeError: no valid scene after ``MAX_SCENE_TRIES`` draws (objects too large for the
            image or the depth range).
    """
    meshes = [objects[index].mesh for index in instances]
    background = backgrounds.sample(rng, width, height)
    if options.get("lighting", "standard") == "varied":
        light, ambient, intensity = _varied_light(rng)
    else:
        light, ambient, intensity = _random_light(rng), rng.uniform(*AMBIENT_RANGE), 1.0
    for _ in range(MAX_SCENE_TRIES):
        rotations, translations = _random_poses(
            meshes, camera_matrix, width, height, options["depth_range"], options["occlusion"], rng,
            options.get("max_rotation_deg"),
        )
        if rotations is None:
            continue
        rotations = np.round(rotations, POSE_DECIMALS)
        translations = np.round(translations, POSE_DECIMALS)
        result = render(
            meshes, rotations, translations, camera_matrix, width, height, background, light, ambient, intensity
        )
        full = result.masks.reshape(len(meshes), -1).sum(1)
        visible = result.visible_masks.reshape(len(meshes), -1).sum(1)
        if np.all(full > 0) and np.all(visible >= options["min_visible_fraction"] * full):
            result.image = _photo_effects(result.image, options.get("blur", 0.0), options.get("noise", 0.0), rng)
            return result, rotations, translations
    raise RuntimeError(
        f"could not place {len(meshes)} objects in a {width}x{height} image at depths "
        f"{options['depth_range']} mm with {options['min_visible_fraction']:.0%} visible after "
        f"{MAX_SCENE_TRIES} tries: raise --max-depth, the image size or lower --min-visible"
    )


def _scene_record(image_id, train, objects, instances, rotations, translations, result):
    return Scene(
        image_id=image_id,
        train=train,
        object_ids=[objects[index].object_id for index in instances],
        rotations=rotations,
        translations=translations,
        boxes=np.array([mask_box(mask) for mask in result.masks]),
        visible_boxes=np.array([mask_box(mask) for mask in result.visible_masks]),
        pixel_counts=result.masks.reshape(len(instances), -1).sum(1),
        visible_pixel_counts=result.visible_masks.reshape(len(instances), -1).sum(1),
    )
