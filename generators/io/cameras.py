"""The one reader of camera files: a Linemod ``info.yml`` or a BOP ``scene_camera.json`` (a
``cam_K`` per image id, optionally a ``depth_scale``), or a BOP ``camera.json`` (``fx``, ``fy``,
``cx``, ``cy``: one camera for every image).

The dataset readers (``generators.linemod``, ``generators.occlusion``, ``generators.io.bop_scene``)
and inference's ``--camera-file`` (``runtime.cameras``) all read them here. Every error is a
:class:`generators.files.DatasetError` naming the file, the image and the field.

Example:
    >>> cameras = read_camera_entries("Linemod_preprocessed/data/01/info.yml")  # doctest: +SKIP
    >>> cameras[0].camera_matrix[0, 0]  # doctest: +SKIP
    572.4114
"""
import dataclasses

import numpy as np

from generators.files import DatasetError, numeric_field, parse_camera_matrix, read_json, read_yaml

# The fields of a single camera (BOP's camera.json).
INTRINSICS_FIELDS = ("fx", "fy", "cx", "cy")


@dataclasses.dataclass
class SceneCamera:
    """The camera of one image.

    Attributes:
        camera_matrix (np.ndarray): (3, 3) ``cam_K``.
        depth_scale (float | None): mm per depth unit, None when the entry has none.
    """

    camera_matrix: np.ndarray
    depth_scale: float = None


def image_id(key, path):
    """The integer image id of a JSON or YAML key, or a DatasetError naming the file."""
    try:
        return int(key)
    except (TypeError, ValueError):
        raise DatasetError(f"{path}: image id {key!r} is not an integer") from None


def image_mapping(content, path):
    """``content`` when it maps image ids to entries (a dict), else a DatasetError naming the file."""
    if not isinstance(content, dict):
        raise DatasetError(f"{path}: expected a mapping of image id -> entry")
    return content


def parse_camera_entries(content, path):
    """Cameras from a mapping image id -> ``{"cam_K": 9 values[, "depth_scale": s]}``.

    Args:
        content (dict): a parsed BOP ``scene_camera.json`` or Linemod ``info.yml``.
        path (str): the file, for messages.

    Returns:
        dict[int, SceneCamera]: per image id, in the file's order.

    Raises:
        DatasetError: not a mapping, an id that is not an integer (or that two keys share), or an
            entry without a valid ``cam_K`` (9 finite numbers, positive focal lengths) or with a
            non-numeric ``depth_scale``.
    """
    cameras = {}
    for key, entry in image_mapping(content, path).items():
        im_id = image_id(key, path)
        if im_id in cameras:
            raise DatasetError(f"{path}: image id {im_id} appears twice (key {key!r})")
        if not isinstance(entry, dict) or "cam_K" not in entry:
            raise DatasetError(f"{path}: image {key}: missing field 'cam_K'")
        depth_scale = entry.get("depth_scale")
        if depth_scale is not None:
            depth_scale = float(numeric_field(entry, "depth_scale", 1, path, f"image {im_id}")[0])
        cameras[im_id] = SceneCamera(parse_camera_matrix(entry["cam_K"], path, f"image {key}"), depth_scale)
    return cameras


def _read_mapping_file(path):
    """A JSON file (by its extension) or a YAML one, parsed."""
    return read_json(path) if str(path).lower().endswith(".json") else read_yaml(path)


def read_camera_entries(path):
    """The per-image cameras of a Linemod ``info.yml`` or a BOP ``scene_camera.json``.

    Args:
        path (str): the file; ``.json`` is read as JSON, anything else as YAML.

    Returns:
        dict[int, SceneCamera]: per image id, in the file's order.

    Raises:
        FileNotFoundError: no such file.
        DatasetError: see :func:`parse_camera_entries`.
    """
    return parse_camera_entries(_read_mapping_file(path), path)


def parse_intrinsics(content, path):
    """The camera matrix of a BOP ``camera.json`` (``fx``, ``fy``, ``cx``, ``cy``).

    Returns:
        np.ndarray: (3, 3) float64.

    Raises:
        DatasetError: a missing or non-numeric field, or a focal length that is not positive.
    """
    fx, fy, cx, cy = (float(numeric_field(content, name, 1, path, "camera")[0]) for name in INTRINSICS_FIELDS)
    if fx <= 0 or fy <= 0:
        raise DatasetError(f"{path}: camera: focal lengths 'fx' and 'fy' must be positive, got fx={fx}, fy={fy}")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def read_camera_file(path):
    """Any camera file: a ``camera.json`` (one camera) or an ``info.yml`` / ``scene_camera.json``.

    Args:
        path (str): the file; ``.json`` is read as JSON, anything else as YAML.

    Returns:
        tuple[np.ndarray | None, dict[int, SceneCamera]]: the one (3, 3) camera of a
        ``camera.json`` and no entries, or None and the cameras per image id.

    Raises:
        FileNotFoundError: no such file.
        DatasetError: an empty file or one that is not a mapping, or a malformed entry.
    """
    content = _read_mapping_file(path)
    if not isinstance(content, dict) or not content:
        raise DatasetError(f"{path}: expected a mapping (image id -> cam_K, or fx/fy/cx/cy)")
    if set(INTRINSICS_FIELDS) <= set(content):
        return parse_intrinsics(content, path), {}
    return None, parse_camera_entries(content, path)
