"""3D object models: PLY meshes and ``models_info`` files, read and written in one place.

Every dataset reader and the synthesiser go through this module, so that a malformed model file
fails the same way everywhere: with an error that names the file and the offending field.

Example:
    >>> model = load_ply("models/obj_01.ply")  # doctest: +SKIP
    >>> points = sample_model_points(model["points"], num_points=500)  # doctest: +SKIP
    >>> info = load_models_info("models/models_info.yml")[1]  # doctest: +SKIP
"""
import json
import os

import numpy as np
import plyfile
import yaml
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist

# The paper samples a fixed number of model points for the transformation loss (Sec. 3.3).
DEFAULT_NUM_MODEL_POINTS = 500

MODELS_INFO_KEYS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")

_COLOR_PROPERTY_NAMES = (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"))
_NORMAL_PROPERTY_NAMES = ("nx", "ny", "nz")
_FACE_PROPERTY_NAMES = ("vertex_indices", "vertex_index")


class ModelFileError(ValueError):
    """A model or models_info file exists but its content cannot be used."""


def _check_exists(path):
    if not os.path.isfile(path):
        raise FileNotFoundError(f"model file not found: {path}")


def load_ply(path):
    """Reads a binary or ASCII PLY mesh.

    Args:
        path (str | os.PathLike): the ``.ply`` file.

    Returns:
        dict: ``points`` (V, 3) float64; ``faces`` (F, 3) int64 or None (polygons with more than
        three corners are split into triangle fans); ``colors`` (V, 3) uint8 or None;
        ``normals`` (V, 3) float64 or None.

    Raises:
        FileNotFoundError: the file does not exist.
        ModelFileError: the file is truncated or corrupt, has no ``vertex`` element, or its
            vertices lack x, y or z. The message names the file.
    """
    path = os.fspath(path)
    _check_exists(path)
    try:
        ply = plyfile.PlyData.read(path)
    except (plyfile.PlyParseError, ValueError, EOFError, UnicodeDecodeError, IndexError) as error:
        raise ModelFileError(f"{path}: corrupt or truncated PLY file ({error})") from error
    element_names = [element.name for element in ply.elements]
    if "vertex" not in element_names:
        raise ModelFileError(f"{path}: PLY file has no 'vertex' element (found {element_names})")
    vertices = ply["vertex"].data
    names = vertices.dtype.names or ()
    missing = [axis for axis in ("x", "y", "z") if axis not in names]
    if missing:
        raise ModelFileError(
            f"{path}: PLY 'vertex' element lacks propert{'y' if len(missing) == 1 else 'ies'} "
            f"{', '.join(missing)} (has {list(names)})"
        )
    return {
        "points": _stack_fields(vertices, ("x", "y", "z"), np.float64),
        "faces": _read_faces(ply, path, len(vertices)) if "face" in element_names else None,
        "colors": _read_colors(vertices),
        "normals": _read_normals(vertices),
    }


def _stack_fields(structured, fields, dtype):
    return np.stack([np.asarray(structured[field], dtype=dtype) for field in fields], axis=-1)


def _read_colors(vertices):
    names = vertices.dtype.names
    for fields in _COLOR_PROPERTY_NAMES:
        if all(field in names for field in fields):
            return _stack_fields(vertices, fields, np.uint8)
    return None


def _read_normals(vertices):
    if all(field in vertices.dtype.names for field in _NORMAL_PROPERTY_NAMES):
        return _stack_fields(vertices, _NORMAL_PROPERTY_NAMES, np.float64)
    return None


def _read_faces(ply, path, num_vertices):
    faces = ply["face"].data
    field = next((name for name in _FACE_PROPERTY_NAMES if name in (faces.dtype.names or ())), None)
    if field is None:
        raise ModelFileError(f"{path}: PLY 'face' element lacks 'vertex_indices'")
    polygons = faces[field]
    corner_counts = np.fromiter((len(polygon) for polygon in polygons), dtype=np.int64, count=len(polygons))
    if corner_counts.size and corner_counts.min() < 3:
        raise ModelFileError(f"{path}: PLY face with {corner_counts.min()} corners")
    if np.all(corner_counts == 3):
        triangles = np.stack(list(polygons)) if len(polygons) else np.zeros((0, 3))
    else:
        # A fan keeps every polygon (quads from some exporters) instead of dropping it.
        triangles = [
            (polygon[0], polygon[corner], polygon[corner + 1])
            for polygon in polygons
            for corner in range(1, len(polygon) - 1)
        ]
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if triangles.size and (triangles.min() < 0 or triangles.max() >= num_vertices):
        raise ModelFileError(f"{path}: PLY face index outside [0, {num_vertices})")
    return triangles


def write_ply(path, points, faces=None, colors=None, normals=None, binary=True):
    """Writes a mesh that :func:`load_ply` reads back.

    Coordinates and normals are stored as float32 (what renderers and MeshLab expect), so a
    round trip is exact to float32 precision.

    Args:
        path (str | os.PathLike): output ``.ply`` file.
        points (np.ndarray): (V, 3) vertex coordinates.
        faces (np.ndarray | None): (F, 3) vertex indices.
        colors (np.ndarray | None): (V, 3) RGB in [0, 255].
        normals (np.ndarray | None): (V, 3) vertex normals.
        binary (bool): binary little-endian when True, ASCII otherwise.
    """
    points = np.asarray(points, dtype=np.float64)
    _check_per_vertex("points", points, len(points))
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    columns = [points[:, 0], points[:, 1], points[:, 2]]
    if normals is not None:
        normals = np.asarray(normals)
        _check_per_vertex("normals", normals, len(points))
        fields += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
        columns += [normals[:, 0], normals[:, 1], normals[:, 2]]
    if colors is not None:
        colors = np.asarray(colors)
        _check_per_vertex("colors", colors, len(points))
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        columns += [colors[:, 0], colors[:, 1], colors[:, 2]]
    vertex_data = np.empty(len(points), dtype=fields)
    for (name, _), column in zip(fields, columns):
        vertex_data[name] = column
    elements = [plyfile.PlyElement.describe(vertex_data, "vertex")]
    if faces is not None:
        elements.append(_face_element(faces, len(points)))
    plyfile.PlyData(elements, text=not binary).write(os.fspath(path))


def _check_per_vertex(name, array, num_vertices):
    if array.ndim != 2 or array.shape[1] != 3 or len(array) != num_vertices:
        raise ValueError(f"write_ply: {name} must have shape ({num_vertices}, 3), got {array.shape}")


def _face_element(faces, num_vertices):
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"write_ply: faces must have shape (F, 3), got {faces.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= num_vertices):
        raise ValueError(f"write_ply: face index outside [0, {num_vertices})")
    face_data = np.empty(len(faces), dtype=[("vertex_indices", "i4", (3,))])
    face_data["vertex_indices"] = faces
    return plyfile.PlyElement.describe(
        face_data, "face", len_types={"vertex_indices": "u1"}, val_types={"vertex_indices": "i4"}
    )


def load_models_info(path):
    """Reads Linemod ``models_info.yml`` or BOP ``models_info.json``.

    Args:
        path (str | os.PathLike): the file; ``.json`` is parsed as JSON, anything else as YAML.

    Returns:
        dict[int, dict]: per object id, the keys of ``MODELS_INFO_KEYS`` as floats (dataset unit,
        mm for Linemod and BOP). Other keys (BOP's ``symmetries_discrete`` and
        ``symmetries_continuous``) are passed through as loaded.

    Raises:
        FileNotFoundError: the file does not exist.
        ModelFileError: the file does not parse, is not a mapping, has a non-integer object id,
            or an entry lacks a required key or has a non-numeric one (the message names the
            file, the object id and the key).
    """
    path = os.fspath(path)
    _check_exists(path)
    raw = _parse_mapping_file(path)
    if not isinstance(raw, dict):
        raise ModelFileError(f"{path}: expected a mapping of object id -> info, got {type(raw).__name__}")
    return {_object_id(path, key): _entry(path, key, entry) for key, entry in raw.items()}


def _parse_mapping_file(path):
    with open(path, encoding="utf-8") as file:
        try:
            if path.lower().endswith(".json"):
                return json.load(file)
            return yaml.safe_load(file)
        except (json.JSONDecodeError, yaml.YAMLError) as error:
            raise ModelFileError(f"{path}: malformed models_info file ({error})") from error


def _object_id(path, key):
    try:
        return int(key)
    except (TypeError, ValueError):
        raise ModelFileError(f"{path}: object id {key!r} is not an integer") from None


def _entry(path, key, entry):
    if not isinstance(entry, dict):
        raise ModelFileError(f"{path}: object {key}: expected a mapping, got {type(entry).__name__}")
    info = dict(entry)
    for name in MODELS_INFO_KEYS:
        if name not in entry:
            raise ModelFileError(f"{path}: object {key}: missing key '{name}'")
        try:
            info[name] = float(entry[name])
        except (TypeError, ValueError):
            raise ModelFileError(
                f"{path}: object {key}: key '{name}' is not a number ({entry[name]!r})"
            ) from None
    return info


def sample_model_points(points, num_points=DEFAULT_NUM_MODEL_POINTS, seed=0):
    """Deterministic subsample of exactly ``num_points`` model points.

    The transformation loss stacks the points of all classes into one (C, M, 3) tensor, so every
    model must yield the same M. With at least ``num_points`` vertices, distinct vertices are
    drawn without replacement (kept in their file order); with fewer, all vertices are kept and
    repeated cyclically up to ``num_points`` rows (a repeated point only re-weights the mean in
    ADD, it adds no new geometry).

    Args:
        points (np.ndarray): (V, 3) model vertices.
        num_points (int): number of rows to return, M.
        seed (int): seed of the subsample; the same input and seed give the same output.

    Returns:
        np.ndarray: (num_points, 3) float64.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"sample_model_points: points must have shape (V>0, 3), got {points.shape}")
    if num_points <= 0:
        raise ValueError(f"sample_model_points: num_points must be positive, got {num_points}")
    if len(points) < num_points:
        return points[np.arange(num_points) % len(points)]
    chosen = np.random.default_rng(seed).choice(len(points), size=num_points, replace=False)
    return points[np.sort(chosen)]


def original_model_points(points, num_points=DEFAULT_NUM_MODEL_POINTS):
    """The model points the original EfficientPose's transformation loss uses.

    Every step-th vertex in file order, step = V // num_points - 1, the first ``num_points`` of
    them (for obj_08's 12,655 vertices: step 24). Models with fewer than 2 * num_points vertices
    take the first ``num_points`` (step 1). With fewer than ``num_points`` the original pads with
    zeros, i.e. points at the model origin that count in ADD; here they fall back to
    :func:`sample_model_points` (cyclic repetition), which keeps every point on the model.

    Args:
        points (np.ndarray): (V, 3) model vertices.
        num_points (int): M.

    Returns:
        np.ndarray: (num_points, 3) float64.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or num_points <= 0 or len(points) < num_points:
        return sample_model_points(points, num_points)  # which also refuses malformed input
    step = max(len(points) // num_points - 1, 1)
    return points[::step][:num_points]


def model_diameter(points):
    """Maximum distance between two model vertices (exact).

    The farthest pair lies on the convex hull, so only hull vertices enter the pairwise
    distances; flat or degenerate models fall back to all vertices.

    Args:
        points (np.ndarray): (V, 3) model vertices.

    Returns:
        float: the diameter in the unit of ``points``.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 2:
        return 0.0
    candidates = points
    if len(points) > 4:
        try:
            candidates = points[ConvexHull(points).vertices]
        except QhullError:
            candidates = points
    return float(pdist(candidates).max())
