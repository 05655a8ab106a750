"""File helpers shared by the dataset readers: every error names the file and the field.

YAML and JSON reading, images and masks, poses and camera matrices with their checks, the object
catalog synthesize.py writes, and sampled model points (cached per file). Nothing here imports
Keras, so inference.py reads camera files without waiting for it.
"""
import functools
import json
import os

import cv2
import numpy as np
import yaml

from core import geometry
from generators.object_models import load_ply, original_model_points

# Tolerance on |RᵀR − I| for poses read from disk: real LM-O annotations deviate by up to 0.0094
# (det up to 1.014), so they are accepted and projected onto the nearest rotation; a larger
# deviation is a broken file.
POSE_ORTHONORMALITY_TOLERANCE = 0.05
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


# Linemod object names (Hinterstoisser et al. 2012), by object id.
LINEMOD_OBJECT_NAMES = {
    1: "ape", 2: "benchvise", 3: "bowl", 4: "camera", 5: "can", 6: "cat", 7: "cup", 8: "driller",
    9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher", 13: "iron", 14: "lamp", 15: "phone",
}
# The objects the paper and the original implementation treat as symmetric (ADD-S).
LINEMOD_SYMMETRIC_OBJECTS = (10, 11)
# Optional catalog written by synthesize.py: {id: {"name", "symmetric", "mask_value"}}.
OBJECT_CATALOG_FILE = "objects.json"

class DatasetError(ValueError):
    """A dataset file exists but its content cannot be used; the message names file and field."""



def require_file(path, what):
    """Raises FileNotFoundError naming ``what`` and ``path`` unless the file exists."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{what} not found: {path}")
    return path


def read_yaml(path):
    """Parses a YAML file; malformed content raises DatasetError naming the file."""
    require_file(path, "YAML file")
    with open(path, encoding="utf-8") as file:
        try:
            return yaml.load(file, Loader=_YAML_LOADER)
        except yaml.YAMLError as error:
            raise DatasetError(f"{path}: malformed YAML ({error})") from error


def read_json(path):
    """Parses a JSON file; malformed content raises DatasetError naming the file."""
    require_file(path, "JSON file")
    with open(path, encoding="utf-8") as file:
        try:
            return json.load(file)
        except json.JSONDecodeError as error:
            raise DatasetError(f"{path}: malformed JSON ({error})") from error


def read_rgb(path):
    """Reads an image file as RGB uint8 (cv2 reads BGR: converted once, here)."""
    image = cv2.imread(require_file(path, "rgb image"), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(f"{path}: unreadable image file")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_mask(path):
    """Reads a mask as (H, W) uint8; a 3-channel mask keeps its first channel (all are equal)."""
    mask = cv2.imread(require_file(path, "mask"), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise DatasetError(f"{path}: unreadable mask file")
    if mask.ndim == 3:
        mask = mask[..., 0]
    return mask.astype(np.uint8, copy=False)


def numeric_field(entry, key, length, path, context):
    """A finite float vector ``entry[key]`` of ``length`` values, or a DatasetError naming it."""
    if not isinstance(entry, dict) or key not in entry:
        raise DatasetError(f"{path}: {context}: missing field '{key}'")
    try:
        values = np.asarray(entry[key], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise DatasetError(f"{path}: {context}: field '{key}' is not numeric ({entry[key]!r})") from None
    if values.size != length:
        raise DatasetError(f"{path}: {context}: field '{key}' has {values.size} values, expected {length}")
    if not np.all(np.isfinite(values)):
        raise DatasetError(f"{path}: {context}: field '{key}' contains NaN or inf ({values.tolist()})")
    return values


def integer_field(entry, key, path, context):
    """An integer ``entry[key]`` (``5``, ``5.0`` or ``"5"``), or a DatasetError naming it (``"one"``, 1.5, true)."""
    if not isinstance(entry, dict) or key not in entry:
        raise DatasetError(f"{path}: {context}: missing field '{key}'")
    value = entry[key]
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, str):
        try:
            return int(value)
        except ValueError:
            pass
    raise DatasetError(f"{path}: {context}: field '{key}' is not an integer ({value!r})")


def parse_pose(entry, path, context, rotation_key="cam_R_m2c", translation_key="cam_t_m2c"):
    """Axis-angle rotation and translation from a Linemod/BOP ground-truth entry.

    Args:
        entry (dict): holds a row-major 3x3 rotation and a translation.
        path (str): file the entry comes from (for messages).
        context (str): e.g. ``"image 3, object 5"`` (for messages).
        rotation_key (str): name of the rotation field.
        translation_key (str): name of the translation field.

    Returns:
        tuple[np.ndarray, np.ndarray]: (3,) axis-angle radians, (3,) translation.
    """
    rotation = numeric_field(entry, rotation_key, 9, path, context).reshape(3, 3)
    translation = numeric_field(entry, translation_key, 3, path, context)
    gram_error = np.abs(rotation.T @ rotation - np.eye(3)).max()
    if gram_error > POSE_ORTHONORMALITY_TOLERANCE or np.linalg.det(rotation) <= 0:
        raise DatasetError(
            f"{path}: {context}: '{rotation_key}' is not a rotation matrix "
            f"(max |RᵀR − I| = {gram_error:.3g}, det = {np.linalg.det(rotation):.4g})"
        )
    if translation[2] <= 0:
        raise DatasetError(f"{path}: {context}: '{translation_key}' has non-positive depth {translation[2]}")
    left, _, right = np.linalg.svd(rotation)
    return geometry.matrix_to_axis_angle(left @ right), translation


def parse_camera_matrix(values, path, context):
    """A 3x3 camera matrix from 9 row-major values, checked for positive focal lengths."""
    K = numeric_field({"cam_K": values}, "cam_K", 9, path, context).reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DatasetError(f"{path}: {context}: 'cam_K' has non-positive focal length")
    return K


def read_object_catalog(models_dir):
    """The optional ``models/objects.json`` (names, symmetry, merged-mask values) or None.

    Args:
        models_dir (str): the dataset's models folder.

    Returns:
        dict[int, dict] | None: per object id, any of ``name``, ``symmetric``, ``mask_value``.
    """
    path = os.path.join(models_dir, OBJECT_CATALOG_FILE)
    if not os.path.isfile(path):
        return None
    raw = read_json(path)
    if not isinstance(raw, dict):
        raise DatasetError(f"{path}: expected a mapping of object id -> entry")
    catalog = {}
    for key, entry in raw.items():
        try:
            object_id = int(key)
        except ValueError:
            raise DatasetError(f"{path}: object id {key!r} is not an integer") from None
        if not isinstance(entry, dict):
            raise DatasetError(f"{path}: object {key}: expected a mapping")
        catalog[object_id] = entry
    return catalog


def catalog_names(catalog, object_ids, default_name):
    """Class name per object id: the catalog's, else ``default_name(object_id)``."""
    catalog = catalog or {}
    return {i: str(catalog.get(i, {}).get("name", default_name(i))) for i in object_ids}


def catalog_symmetric(catalog):
    """Symmetric object ids listed in the catalog, or None without a catalog."""
    if catalog is None:
        return None
    return {i for i, entry in catalog.items() if entry.get("symmetric", False)}


def linemod_name(object_id):
    """Linemod's name of an object id, ``obj_NN`` when unknown."""
    return LINEMOD_OBJECT_NAMES.get(int(object_id), f"obj_{int(object_id):02d}")


def boxes_from_mask(mask, mask_values):
    """Tight x1, y1, x2, y2 boxes (x2, y2 exclusive, like cv2.boundingRect) of mask regions.

    Args:
        mask (np.ndarray): (H, W) label image, object k = ``mask == mask_values[k]``; or
            (H, W, N) stack of instance masks, object k = ``mask[..., mask_values[k]] > 0``.
        mask_values (np.ndarray): (N,) label value or channel per object.

    Returns:
        tuple[np.ndarray, np.ndarray]: (N, 4) float64 boxes and (N,) bool, False where the
        object has no pixel (its box row is zero).
    """
    boxes = np.zeros((len(mask_values), 4), dtype=np.float64)
    present = np.zeros(len(mask_values), dtype=bool)
    for k, value in enumerate(mask_values):
        region = mask[..., int(value)] > 0 if mask.ndim == 3 else mask == value
        x, y, width, height = cv2.boundingRect(region.view(np.uint8))
        if width > 0 and height > 0:
            boxes[k] = (x, y, x + width, y + height)
            present[k] = True
    return boxes, present


def _model_points(path, num_points):
    """The original's loss model points (``original_model_points``), cached per (file, modification
    time): ASCII PLYs take ~1 s to parse, and training builds a training and an evaluation
    generator over the same models."""
    require_file(path, "model file")
    return _cached_model_points(path, os.path.getmtime(path), num_points).copy()


@functools.lru_cache(maxsize=64)
def _cached_model_points(path, modification_time, num_points):
    return original_model_points(load_ply(path)["points"], num_points).astype(np.float32)
