"""The one reader of a BOP scene's annotation files: ``scene_gt.json``, ``scene_camera.json`` and
``scene_gt_info.json`` (Hodaň et al., BOP; ``docs/datasets_format.md`` of bop_toolkit).

It returns what the files hold, checked (every error is a :class:`generators.files.DatasetError`
naming the file, the image and the field) but not altered: rotations stay the 3x3 matrices of the
file, since BOP scores against them as they are. What a user does on top (training projects them
onto the nearest rotation) is the user's own.

``scene_camera.json`` is read by the one camera-file reader, ``generators.io.cameras``, which
reads Linemod's ``info.yml`` (the same mapping of image ids to ``cam_K``) too.

Example:
    >>> images = read_scene("lmo/test/000002")  # doctest: +SKIP
    >>> images[3].camera.camera_matrix.shape, images[3].instances[0].obj_id  # doctest: +SKIP
    ((3, 3), 1)
"""
import dataclasses
import os

import numpy as np

from generators.files import DatasetError, integer_field, numeric_field, read_json
from generators.io.cameras import SceneCamera, image_id, image_mapping, read_camera_entries

SCENE_GT_FILE = "scene_gt.json"
SCENE_CAMERA_FILE = "scene_camera.json"
SCENE_GT_INFO_FILE = "scene_gt_info.json"


@dataclasses.dataclass
class SceneInstance:
    """One ground-truth instance of ``scene_gt.json``.

    Attributes:
        obj_id (int): the object id.
        rotation (np.ndarray): (3, 3) ``cam_R_m2c``, model to camera, as written.
        translation (np.ndarray): (3,) ``cam_t_m2c`` (mm in BOP).
    """

    obj_id: int
    rotation: np.ndarray
    translation: np.ndarray


@dataclasses.dataclass
class SceneImage:
    """Everything the scene files say about one image.

    Attributes:
        im_id (int): the image id.
        camera (SceneCamera): its camera.
        instances (list[SceneInstance]): its ground truth, in the file's order.
        visible_fractions (np.ndarray | None): (G,) ``visib_fract`` per instance, None without
            ``scene_gt_info.json`` (or an entry for this image in it).
    """

    im_id: int
    camera: SceneCamera
    instances: list
    visible_fractions: np.ndarray = None


def read_scene_gt(path):
    """``scene_gt.json``: the ground-truth instances per image id, in the file's order.

    Returns:
        dict[int, list[SceneInstance]]
    """
    images = {}
    for key, entries in image_mapping(read_json(path), path).items():
        im_id = image_id(key, path)
        if im_id in images:
            raise DatasetError(f"{path}: image id {im_id} appears twice (key {key!r})")
        if not isinstance(entries, list):
            raise DatasetError(f"{path}: image {im_id}: expected a list of instances")
        instances = []
        for index, entry in enumerate(entries):
            context = f"image {im_id}, instance {index}"
            instances.append(SceneInstance(
                obj_id=integer_field(entry, "obj_id", path, context),
                rotation=numeric_field(entry, "cam_R_m2c", 9, path, context).reshape(3, 3),
                translation=numeric_field(entry, "cam_t_m2c", 3, path, context),
            ))  # fmt: skip
        images[im_id] = instances
    return images


def read_scene_gt_info(path):
    """``scene_gt_info.json``: ``visib_fract`` per instance and image id.

    Returns:
        dict[int, np.ndarray]: (G,) float64 per image id.
    """
    fractions = {}
    for key, entries in image_mapping(read_json(path), path).items():
        im_id = image_id(key, path)
        try:
            fractions[im_id] = np.array([float(entry["visib_fract"]) for entry in entries], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise DatasetError(f"{path}: image {key}: every instance needs a numeric 'visib_fract'") from None
    return fractions


def read_scene(scene_dir, with_info=True):
    """The images of one scene folder: ground truth, camera and visible fractions per image.

    Args:
        scene_dir (str): ``<split>/<scene>``, holding ``scene_gt.json`` and ``scene_camera.json``
            (and optionally ``scene_gt_info.json``).
        with_info (bool): read ``scene_gt_info.json`` when it is there.

    Returns:
        dict[int, SceneImage]: per image id of ``scene_gt.json``, in its order.

    Raises:
        FileNotFoundError: ``scene_gt.json`` or ``scene_camera.json`` is missing.
        DatasetError: a malformed entry, an image without a camera, or an info entry whose length
            differs from the image's instances.
    """
    gt_path = os.path.join(scene_dir, SCENE_GT_FILE)
    camera_path = os.path.join(scene_dir, SCENE_CAMERA_FILE)
    info_path = os.path.join(scene_dir, SCENE_GT_INFO_FILE)
    scene_gt, cameras = read_scene_gt(gt_path), read_camera_entries(camera_path)
    infos = read_scene_gt_info(info_path) if with_info and os.path.isfile(info_path) else {}
    images = {}
    for im_id, instances in scene_gt.items():
        if im_id not in cameras:
            raise DatasetError(f"{camera_path}: image {im_id}: missing field 'cam_K'")
        visible = infos.get(im_id)
        if visible is not None and len(visible) != len(instances):
            raise DatasetError(f"{info_path}: image {im_id}: {len(visible)} entries for {len(instances)} instances")
        images[im_id] = SceneImage(im_id, cameras[im_id], instances, visible)
    return images
