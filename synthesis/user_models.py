"""The user's own models: a folder of PLY meshes with a models_info file, as renderable objects.

Two folder layouts are read, the two that the dataset readers know:

- BOP: ``obj_OOOOOO.ply`` (six digits) with ``models_info.json``; symmetries come from its
  ``symmetries_discrete`` / ``symmetries_continuous`` fields.
- Linemod: ``obj_NN.ply`` (two digits) with ``models_info.yml``, which has no symmetry field.

Ids and diameters come from the models_info file, never from the file names alone, so that the
written dataset and the user's own evaluation files agree. Vertex colours are used when the PLY
has them; textures and UV coordinates are not (the rasteriser interpolates vertex colours only).

Example:
    >>> objects = load_user_objects("my_models", object_ids=[1, 5])  # doctest: +SKIP
"""

import os
import sys

import numpy as np

from generators.object_models import load_models_info, load_ply, model_diameter
from synthesis.meshes import Mesh, SyntheticObject, mask_value_for

MODELS_INFO_FILES = ("models_info.json", "models_info.yml", "models_info.yaml")
PLY_NAME_FORMATS = ("obj_{:06d}.ply", "obj_{:02d}.ply")
SYMMETRY_FIELDS = ("symmetries_discrete", "symmetries_continuous")
# A light grey shows the shading, and so the shape, of a model without vertex colours.
DEFAULT_OBJECT_COLOR = (180, 180, 180)
# Linemod, BOP and the readers work in mm: a diameter below 1 is a model in metres.
METRES_DIAMETER_LIMIT = 1.0
# Above 10 m a model is in a smaller unit than mm (micrometres, 0.1 mm), or not an object to render.
HUGE_DIAMETER_MM = 10_000.0
# The mesh's own extent and the models_info diameter: beyond this ratio they are in different units
# (10 for cm, 25.4 for inches, 1000 for m or µm); beyond the warning ratio the diameter is suspect
# (a bounding-box diagonal is at most √3 times the diameter).
UNIT_MISMATCH_RATIO = 5.0
SUSPECT_DIAMETER_RATIO = 2.0
# A bounding sphere of the model, projected at its centre depth, must fit the image minus the
# border that placement keeps (scenes.VIEW_MARGIN_PX on both sides, plus the last pixel).
FIT_MARGIN_PX = 5


class ModelInputError(ValueError):
    """A user's model folder cannot be rendered; the message names the file."""


def find_models_info(models_dir):
    """The models_info file of ``models_dir`` (BOP's JSON first, then Linemod's YAML).

    Raises:
        ModelInputError: the folder is missing or holds no models_info file.
    """
    models_dir = os.fspath(models_dir)
    if not os.path.isdir(models_dir):
        raise ModelInputError(f"--models {models_dir}: not a directory")
    for name in MODELS_INFO_FILES:
        path = os.path.join(models_dir, name)
        if os.path.isfile(path):
            return path
    raise ModelInputError(
        f"--models {models_dir}: no {' or '.join(MODELS_INFO_FILES[:2])} (ids and diameters of the models)"
    )


def model_path(models_dir, object_id, info_path):
    """The PLY of ``object_id``: ``obj_OOOOOO.ply`` or ``obj_NN.ply``.

    Raises:
        ModelInputError: neither exists (the message names the models_info entry).
    """
    candidates = [os.path.join(models_dir, pattern.format(object_id)) for pattern in PLY_NAME_FORMATS]
    for path in candidates:
        if os.path.isfile(path):
            return path
    raise ModelInputError(
        f"{info_path}: object {object_id} has no model file ({' or '.join(os.path.basename(c) for c in candidates)})"
    )


def vertex_normals(points, faces):
    """Area-weighted unit vertex normals of a triangle mesh (for PLYs without normals)."""
    corners = points[faces]
    face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = np.zeros_like(points)
    for corner in range(3):
        np.add.at(normals, faces[:, corner], face_normals)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(length > 0, length, 1.0)


def _checked_mesh(path, model, object_color, model_scale):
    points = model["points"]
    if model["faces"] is None or len(model["faces"]) == 0:
        raise ModelInputError(
            f"{path}: PLY has no faces (a point cloud cannot be rendered): export a triangle mesh, "
            "or reconstruct one (e.g. MeshLab's Screened Poisson)"
        )
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise ModelInputError(
            f"{path}: {int(bad.sum())} of {len(points)} vertices are NaN or infinite (first: vertex "
            f"{int(np.argmax(bad))}): clean the mesh before rendering"
        )
    faces = model["faces"]
    colors = model["colors"]
    if colors is None:
        colors = np.tile(np.asarray(object_color or DEFAULT_OBJECT_COLOR, np.uint8), (len(points), 1))
    normals = model["normals"]
    if normals is None or not np.isfinite(normals).all():
        normals = vertex_normals(points, faces)
    else:
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = normals / np.where(length > 0, length, 1.0)
    return Mesh(points * model_scale, faces, colors, normals)


def _check_extent(path, info_path, object_id, extent, diameter):
    """The mesh's own extent agrees with the models_info diameter (both after ``--model-scale``).

    Raises:
        ModelInputError: they differ by more than :data:`UNIT_MISMATCH_RATIO` (different units).
    """
    if not (extent > 0 and diameter > 0):
        return
    ratio = extent / diameter
    factor = max(ratio, 1 / ratio)
    if factor <= SUSPECT_DIAMETER_RATIO:
        return
    detail = (f"{path}: its vertices span {extent:.6g} (the mesh's diameter), but {info_path} gives object "
              f"{object_id} diameter {diameter:.6g} mm: {factor:.0f} times {'larger' if ratio > 1 else 'smaller'}")
    if factor <= UNIT_MISMATCH_RATIO:
        print(f"warning: {detail}; the ADD(-S) threshold (a tenth of the diameter) follows the file's", file=sys.stderr)
        return
    raise ModelInputError(f"{detail}, so the two are in different units (a PLY in micrometres is 1000 times its "
                          "size in mm). Write both in mm, or both in the PLY's unit and pass --model-scale to convert "
                          "them to mm (e.g. --model-scale 0.001 for micrometres)")  # fmt: skip


def _symmetry(object_id, entry, symmetric_ids):
    """(symmetric, BOP symmetry fields or None) of one object."""
    fields = {key: entry[key] for key in SYMMETRY_FIELDS if entry.get(key)}
    if symmetric_ids is None:
        return bool(fields), fields or None
    symmetric = object_id in symmetric_ids
    return symmetric, (fields or None) if symmetric else None


def load_user_objects(models_dir, object_ids=None, symmetric_ids=None, object_color=None, model_scale=1.0):
    """Reads the user's models as :class:`SyntheticObject` s, in models_info order.

    Args:
        models_dir (str | os.PathLike): folder with the PLYs and the models_info file.
        object_ids (list[int] | None): the subset to render; None for every entry.
        symmetric_ids (list[int] | None): overrides the models_info symmetries: exactly these
            are symmetric (those without symmetry fields get a continuous one about model z).
            None keeps the file's symmetries.
        object_color (tuple | None): RGB of models without vertex colours; None for light grey.
        model_scale (float): factor on the vertices and diameters (1000 turns metres into mm).

    Returns:
        list[SyntheticObject]

    Raises:
        ModelInputError: a missing folder, models_info file or PLY; a PLY without faces or with
            non-finite vertices; an unknown id in ``object_ids`` or ``symmetric_ids``.
    """
    models_dir = os.fspath(models_dir)
    info_path = find_models_info(models_dir)
    info = load_models_info(info_path)
    for name, ids in (("--object-ids", object_ids), ("--symmetric-ids", symmetric_ids)):
        unknown = sorted(set(ids or ()) - set(info))
        if unknown:
            raise ModelInputError(f"{info_path}: {name} {unknown} not in the file (ids: {sorted(info)})")
    chosen = [object_id for object_id in info if object_ids is None or object_id in object_ids]
    if symmetric_ids is None and not any(entry.get(key) for entry in info.values() for key in SYMMETRY_FIELDS):
        print(f"note: {info_path} lists no symmetries: no object is symmetric (see --symmetric-ids)", file=sys.stderr)
    objects = []
    for index, object_id in enumerate(chosen):
        path = model_path(models_dir, object_id, info_path)
        mesh = _checked_mesh(path, load_ply(path), object_color, model_scale)
        diameter = info[object_id]["diameter"] * model_scale
        _check_extent(path, info_path, object_id, model_diameter(mesh.points), diameter)
        if diameter < METRES_DIAMETER_LIMIT:
            print(
                f"warning: {path}: diameter {diameter:g} < {METRES_DIAMETER_LIMIT:g}: the model is probably in "
                "metres, the readers expect mm (pass --model-scale 1000)",
                file=sys.stderr,
            )
        symmetric, symmetries = _symmetry(object_id, info[object_id], symmetric_ids)
        name = f"obj_{object_id:06d}"
        objects.append(SyntheticObject(object_id, name, mesh, symmetric, mask_value_for(index), diameter, symmetries, path))
    return objects


def fitting_depth(diameter, camera_matrix, width, height):
    """The smallest centre depth at which a model of ``diameter`` fits the image in any rotation.

    The model lies inside a sphere of radius ``diameter / 2`` about its centre; at centre depth
    ``z`` that sphere projects to at most ``diameter * f / (z - diameter / 2)`` pixels.
    """
    pixels_per_unit = max(
        camera_matrix[0, 0] / max(width - FIT_MARGIN_PX, 1), camera_matrix[1, 1] / max(height - FIT_MARGIN_PX, 1)
    )
    return diameter / 2 + diameter * pixels_per_unit


def check_models_fit(objects, camera_matrix, width, height, depth_range):
    """Fails early when a model cannot fit the view even at the farthest depth.

    Raises:
        ModelInputError: names the model, its diameter and the depths at which it would fit.
    """
    for obj in objects:
        if obj.diameter > HUGE_DIAMETER_MM:
            scale = 10.0 ** -np.ceil(np.log10(obj.diameter / HUGE_DIAMETER_MM * 10))
            raise ModelInputError(
                f"{obj.source or obj.name}: diameter {obj.diameter:.6g} mm ({obj.diameter / 1000:.3g} m) is huge for an "
                f"object: the model is probably in a unit smaller than mm (micrometres?); --model-scale {scale:g} "
                f"makes it {obj.diameter * scale:.4g} mm"
            )  # fmt: skip
        needed = fitting_depth(obj.diameter, camera_matrix, width, height)
        if needed > depth_range[1]:
            raise ModelInputError(
                f"{obj.source or obj.name}: diameter {obj.diameter:.1f} mm is larger than the {width}x{height} view at depths "
                f"{depth_range[0]:g}-{depth_range[1]:g} mm: it fits from a depth of {np.ceil(needed):.0f} mm "
                f"(e.g. --min-depth {np.ceil(needed):.0f} --max-depth {np.ceil(2 * needed):.0f})"
            )
