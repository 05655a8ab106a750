"""Renders a synthetic 6D-pose dataset on disk in the Linemod, Occlusion or BOP layout.

The dataset is the project's embedded default data: procedurally generated, vertex-coloured
meshes (in mm, 50-250 mm across like the Linemod objects) rendered with a vectorised NumPy
z-buffer rasteriser and Lambertian shading over real photographs from ``skimage.data``. The
same seed gives byte-identical files.

Every layout copies the real sample (``../shared/data/lmo_sample``) file for file, so the same
readers read both:

``linemod`` (``Linemod_preprocessed``)::

    models/obj_NN.ply, models/models_info.yml, models/objects.json
    data/NN/rgb/IIII.png, data/NN/mask/IIII.png (255 on the full silhouette),
    data/NN/mask_visib/IIII.png (255 where visible), data/NN/gt.yml, data/NN/info.yml,
    data/NN/train.txt, data/NN/test.txt

``occlusion``: everything of ``linemod`` plus the Occlusion folder ``data/02``::

    data/02/rgb/IIII.png, data/02/merged_masks/IIII.png (each object's ``mask_value`` where it is
    visible), data/02/valid_poses/<name>/<k>.txt, data/02/gt.yml (all objects per image),
    data/02/info.yml, data/02/train.txt, data/02/test.txt

``bop``::

    camera.json, models/obj_0000NN.ply, models/models_info.json, models/objects.json,
    test_targets_bop19.json (the test split),
    train/000000/ and test/000000/, each with rgb/IIIIII.png, depth/IIIIII.png (uint16,
    mm = value * depth_scale of scene_camera.json, 0 on the background),
    mask/IIIIII_KKKKKK.png and mask_visib/IIIIII_KKKKKK.png (K: instance index within the image),
    scene_gt.json, scene_camera.json, scene_gt_info.json

Conventions shared with the readers:

- Every scene shows all objects, so every ``data/NN`` folder holds all images; ``data/NN/gt.yml``
  lists only object NN (the others are unannotated clutter, as in Linemod).
- Object ids follow LM-O (1, 5, 6, 8, 9, 10, 11, 12, then 13, 14, ...) so that id 2 never
  exists and ``data/02`` stays the Occlusion folder, as in the real ``Linemod_preprocessed``.
- ``models/objects.json`` maps each object id to ``{"name", "symmetric", "mask_value"}``:
  the class name (also the ``valid_poses/<name>`` folder), whether the object is rotationally
  symmetric (Linemod's yml has no such field; BOP's ``models_info.json`` carries
  ``symmetries_continuous`` as well) and its value in ``merged_masks``.
- Image ids are 0..N-1 and unique across the train and test splits; ``train.txt``/``test.txt``
  list them as 4-digit ids; in the ``bop`` layout the split chooses the folder (``train/`` or
  ``test/``), scene id 0.
- ``obj_bb``/``bbox_obj``/``bbox_visib`` are ``[x, y, w, h]`` with ``w = x_max - x_min`` over
  the mask pixels, as bop_toolkit computes them; ``cam_R_m2c`` is row-major, ``cam_t_m2c`` in mm.
- The ``bop`` layout alone can hold several instances of one object per image
  (``instances_per_object``); merged masks could not tell them apart.

Python: ``synthesize(out_dir, layout, num_objects, num_images, seed, ...)`` writes a dataset and
returns a summary dict; :class:`Synthesizer` does the same one image at a time (``add_image``
returns the :class:`Scene` written, which the tests compare against the readers).

Example:
    >>> summary = synthesize("/tmp/synthetic", layout="occlusion", num_objects=3)  # doctest: +SKIP

Command line::

    python synthesize.py --out DIR [--layout linemod|occlusion|bop] [--num-objects K]
        [--num-images N] [--seed S]
"""

import argparse
import colorsys
import dataclasses
import json
import pathlib

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from generators.object_models import model_diameter, write_ply
from geometry import project_points

LAYOUTS = ("linemod", "occlusion", "bop")

# Linemod's camera (Hinterstoisser et al. 2012), for 640x480 images.
LINEMOD_CAMERA = (572.4114, 573.57043, 325.2611, 242.04899)
LINEMOD_IMAGE_SIZE = (640, 480)

# LM-O object ids and their merged-mask values in the Occlusion dataset; synthetic objects reuse
# them in order, then continue from 13 (values spread over what is left).
LMO_OBJECT_IDS = (1, 5, 6, 8, 9, 10, 11, 12)
LMO_MASK_VALUES = (21, 106, 128, 170, 191, 213, 234, 255)
MAX_OBJECTS = 50
OCCLUSION_FOLDER = "02"
BOP_SCENE_ID = 0
# BOP stores depth as uint16 PNGs, depth in mm = value * depth_scale. 0.1 mm steps (as YCB-V and
# T-LESS) keep the quantisation far below VSD's 15 mm tolerance and reach 6.5 m.
BOP_DEPTH_SCALE = 0.1

# Object sizes like Linemod's (diameters of 102-261 mm in LM-O).
MIN_DIAMETER_MM = 60.0
MAX_DIAMETER_MM = 240.0
# Object kinds in the order they are handed out; "vase" and "bottle" are symmetric about z.
OBJECT_KINDS = ("mug", "vase", "lblock", "stairs", "tblock", "bottle")
SYMMETRIC_KINDS = ("vase", "bottle")

BACKGROUND_IMAGES = (
    "astronaut", "coffee", "chelsea", "rocket", "hubble_deep_field",
    "immunohistochemistry", "brick", "grass", "gravel", "camera",
)  # fmt: skip
AMBIENT_RANGE = (0.35, 0.55)
# Projected models keep this many pixels from the image border.
VIEW_MARGIN_PX = 2
MAX_PLACEMENT_TRIES = 200
MAX_SCENE_TRIES = 50
POSE_DECIMALS = 8
# The canonical view of ``max_rotation_deg``: the model z axis points up in the image, tilted 25°
# towards the camera (the top is seen), and the object is turned 30° about that axis, so that
# two sides and the top of a box face the camera. Camera frame: x right, y down, z forward.
CANONICAL_ROTATION = Rotation.from_euler("x", 115.0, degrees=True) * Rotation.from_euler("z", 30.0, degrees=True)


# ---------------------------------------------------------------------------------------------
# Meshes
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Mesh:
    """A triangle mesh with per-vertex colours and normals, model frame, mm.

    Attributes:
        points (np.ndarray): (V, 3) float64 vertices.
        faces (np.ndarray): (F, 3) int64, counter-clockwise seen from outside.
        colors (np.ndarray): (V, 3) uint8 RGB.
        normals (np.ndarray): (V, 3) float64 unit outward normals.
    """

    points: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    normals: np.ndarray


@dataclasses.dataclass
class SyntheticObject:
    """One generated object.

    Attributes:
        object_id (int): dataset object id.
        name (str): class name.
        mesh (Mesh): geometry and colours, centred on its bounding box.
        symmetric (bool): rotationally symmetric about the model z axis.
        mask_value (int): value in Occlusion ``merged_masks``.
    """

    object_id: int
    name: str
    mesh: Mesh
    symmetric: bool
    mask_value: int

    @property
    def diameter(self):
        return model_diameter(self.mesh.points)


def _merge(meshes):
    offsets = np.cumsum([0] + [len(mesh.points) for mesh in meshes[:-1]])
    return Mesh(
        points=np.concatenate([mesh.points for mesh in meshes]),
        faces=np.concatenate([mesh.faces + offset for mesh, offset in zip(meshes, offsets)]),
        colors=np.concatenate([mesh.colors for mesh in meshes]),
        normals=np.concatenate([mesh.normals for mesh in meshes]),
    )


def _grid_face(origin, du, dv, subdivisions, color, pattern, rng):
    """A flat, subdivided quad with outward normal along du x dv and a vertex-colour pattern."""
    n = subdivisions
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    s, t = i / n, j / n
    points = origin + s[..., None] * du + t[..., None] * dv
    index = i * (n + 1) + j
    a, b, c, d = index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    normal = np.cross(du, dv)
    normal = normal / np.linalg.norm(normal)
    shade = _pattern(pattern, s, t, rng).reshape(-1, 1)
    colors = np.clip(np.asarray(color, dtype=np.float64) * shade, 0, 255).astype(np.uint8)
    return Mesh(points.reshape(-1, 3), faces, colors, np.tile(normal, ((n + 1) ** 2, 1)))


def _pattern(kind, s, t, rng):
    """Brightness factors in [0.45, 1] that make the orientation of a face visible."""
    if kind == "checker":
        value = (np.floor(s * 4 - 1e-9) + np.floor(t * 4 - 1e-9)) % 2
    elif kind == "stripes":
        value = np.floor(s * 5 - 1e-9) % 2
    else:  # a ramp shows which way the face points
        value = s
    noise = rng.uniform(-0.08, 0.08, size=s.shape)
    return np.clip(0.5 + 0.5 * value + noise, 0.45, 1.0)


def _box(center, half_sizes, face_colors, patterns, subdivisions, rng):
    """A closed box of six subdivided faces, each with its own colour and pattern."""
    cx, cy, cz = center
    a, b, c = half_sizes
    corner = np.array([cx - a, cy - b, cz - c])
    ex, ey, ez = np.array([2 * a, 0, 0]), np.array([0, 2 * b, 0]), np.array([0, 0, 2 * c])
    faces = (  # (origin, du, dv) with du x dv outward
        (corner + ex, ey, ez),
        (corner, ez, ey),
        (corner + ey, ez, ex),
        (corner, ex, ez),
        (corner + ez, ex, ey),
        (corner, ey, ex),
    )
    return _merge(
        [
            _grid_face(origin, du, dv, subdivisions, face_colors[k], patterns[k % len(patterns)], rng)
            for k, (origin, du, dv) in enumerate(faces)
        ]
    )


def _revolution(radii, heights, colors, segments):
    """A closed surface of revolution about z: smooth sides, flat caps, colours per ring."""
    radii, heights = np.asarray(radii, np.float64), np.asarray(heights, np.float64)
    rings = len(radii)
    angles = 2 * np.pi * np.arange(segments) / segments
    cos, sin = np.cos(angles), np.sin(angles)
    side_points = np.stack(
        [radii[:, None] * cos, radii[:, None] * sin, np.broadcast_to(heights[:, None], (rings, segments))], -1
    ).reshape(-1, 3)
    # Outward normal of the profile (r(z), z): perpendicular to its tangent (dr, dz).
    dr, dz = np.gradient(radii), np.gradient(heights)
    profile_normal = np.stack([dz, -dr], -1)
    profile_normal /= np.linalg.norm(profile_normal, axis=-1, keepdims=True)
    side_normals = np.stack(
        [
            profile_normal[:, :1] * cos,
            profile_normal[:, :1] * sin,
            np.broadcast_to(profile_normal[:, 1:], (rings, segments)),
        ],
        -1,
    ).reshape(-1, 3)
    k, s = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    s_next = (s + 1) % segments
    a, b, c, d = k * segments + s, k * segments + s_next, (k + 1) * segments + s_next, (k + 1) * segments + s
    side_faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    side = Mesh(side_points, side_faces, np.repeat(colors, segments, axis=0), side_normals)
    return _merge(
        [
            side,
            _cap(radii[-1], heights[-1], colors[-1], cos, sin, 1.0),
            _cap(radii[0], heights[0], colors[0], cos, sin, -1.0),
        ]
    )


def _cap(radius, height, color, cos, sin, direction):
    ring = np.stack([radius * cos, radius * sin, np.full_like(cos, height)], -1)
    points = np.concatenate([[[0.0, 0.0, height]], ring])
    segments = len(cos)
    s = np.arange(segments)
    first, second = 1 + s, 1 + (s + 1) % segments
    if direction < 0:  # the bottom cap faces -z: reverse the winding
        first, second = second, first
    faces = np.stack([np.zeros_like(s), first, second], -1)
    normals = np.tile([0.0, 0.0, direction], (segments + 1, 1))
    return Mesh(points, faces, np.tile(color, (segments + 1, 1)).astype(np.uint8), normals)


def _palette(rng, count):
    """``count`` well-separated saturated colours around a random hue."""
    hue = rng.uniform()
    return [
        np.array(colorsys.hsv_to_rgb((hue + k / count) % 1.0, rng.uniform(0.55, 0.95), rng.uniform(0.7, 1.0))) * 255
        for k in range(count)
    ]


def _asymmetric_mesh(kind, rng):
    colors = _palette(rng, 6)
    patterns = [("checker", "stripes", "ramp")[k] for k in rng.permutation(3)]
    if kind == "mug":
        body = _box((0, 0, 0), (0.5, 0.4, 0.6), colors, patterns, 8, rng)
        handle_colors = _palette(rng, 6)
        parts = [
            _box((0.65, 0, 0.35), (0.18, 0.08, 0.05), handle_colors, patterns, 3, rng),
            _box((0.78, 0, 0.1), (0.05, 0.08, 0.3), handle_colors, patterns, 3, rng),
            _box((0.65, 0, -0.15), (0.18, 0.08, 0.05), handle_colors, patterns, 3, rng),
        ]
        return _merge([body] + parts)
    if kind == "lblock":
        return _merge(
            [
                _box((0, 0, 0), (0.6, 0.25, 0.2), colors, patterns, 7, rng),
                _box((-0.45, 0, 0.45), (0.15, 0.25, 0.3), colors[::-1], patterns, 5, rng),
            ]
        )
    if kind == "stairs":
        return _merge(
            [
                _box((-0.4, 0, -0.25), (0.2, 0.35, 0.15), colors, patterns, 5, rng),
                _box((0.0, 0, -0.1), (0.2, 0.35, 0.3), colors[1:] + colors[:1], patterns, 5, rng),
                _box((0.4, 0, 0.05), (0.2, 0.35, 0.45), colors[2:] + colors[:2], patterns, 5, rng),
            ]
        )
    if kind == "tblock":
        return _merge(
            [
                _box((0, 0, 0.4), (0.6, 0.2, 0.15), colors, patterns, 7, rng),
                _box((0.1, 0, -0.1), (0.15, 0.2, 0.4), colors[::-1], patterns, 5, rng),
            ]
        )
    raise ValueError(f"unknown object kind {kind!r}")


def _symmetric_mesh(kind, rng):
    rings = 14
    heights = np.linspace(-0.5, 0.5, rings)
    if kind == "vase":
        radii = 0.3 + 0.08 * np.sin(np.linspace(0, 1.6 * np.pi, rings) + rng.uniform(0, 1))
    else:  # bottle: a body, a shoulder and a neck
        radii = np.interp(heights, [-0.5, 0.1, 0.3, 0.5], [0.3, 0.3, 0.1, 0.1])
    band_colors = _palette(rng, 2)
    colors = np.array([band_colors[(k // 3) % 2] for k in range(rings)]).astype(np.uint8)
    return _revolution(radii, heights, colors, segments=40)


def _centred_and_scaled(mesh, diameter):
    center = 0.5 * (mesh.points.min(axis=0) + mesh.points.max(axis=0))
    scale = diameter / model_diameter(mesh.points - center)
    return dataclasses.replace(mesh, points=(mesh.points - center) * scale)


def make_objects(num_objects, rng):
    """Generates the dataset's objects.

    Kinds cycle through ``OBJECT_KINDS``: objects 2 and 6 of every cycle of six ("vase",
    "bottle") are surfaces of revolution coloured in rings, symmetric about their z axis; the
    others are unions of boxes with a differently coloured, patterned face on every side, so
    their pose is unambiguous. With one object there is no symmetric one.

    Args:
        num_objects (int): how many, 1 to ``MAX_OBJECTS``.
        rng (np.random.Generator): source of sizes, colours and patterns.

    Returns:
        list[SyntheticObject]
    """
    if not 1 <= num_objects <= MAX_OBJECTS:
        raise ValueError(f"num_objects must be in [1, {MAX_OBJECTS}], got {num_objects}")
    ids = list(LMO_OBJECT_IDS) + list(range(13, 13 + MAX_OBJECTS))
    extra_values = np.linspace(40, 250, MAX_OBJECTS).astype(int)
    objects = []
    for index in range(num_objects):
        kind = OBJECT_KINDS[index % len(OBJECT_KINDS)]
        symmetric = kind in SYMMETRIC_KINDS
        mesh = _symmetric_mesh(kind, rng) if symmetric else _asymmetric_mesh(kind, rng)
        mesh = _centred_and_scaled(mesh, rng.uniform(MIN_DIAMETER_MM, MAX_DIAMETER_MM))
        cycle = index // len(OBJECT_KINDS)
        name = kind if cycle == 0 else f"{kind}{cycle + 1}"
        mask_value = LMO_MASK_VALUES[index] if index < len(LMO_MASK_VALUES) else int(extra_values[index])
        objects.append(SyntheticObject(ids[index], name, mesh, symmetric, mask_value))
    return objects


# ---------------------------------------------------------------------------------------------
# Rasteriser
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass
class RenderResult:
    """What one rendered scene gives.

    Attributes:
        image (np.ndarray): (H, W, 3) uint8 RGB.
        masks (np.ndarray): (N, H, W) bool full silhouettes, one per instance.
        visible_masks (np.ndarray): (N, H, W) bool, where each instance is the nearest surface.
        depth (np.ndarray | None): (H, W) float64 z of the nearest surface in mm, 0 where no
            object covers the pixel (a depth sensor's "missing" value, as in BOP).
    """

    image: np.ndarray
    masks: np.ndarray
    visible_masks: np.ndarray
    depth: np.ndarray = None


def _fragments(mesh, rotation, translation, camera_matrix, width, height):
    """Pixel-centre samples of the front-facing triangles of one posed mesh.

    Every triangle's bounding box is expanded into its pixel centres (integer coordinates, as
    cv2.projectPoints uses) in one vectorised pass; the samples outside the triangle are dropped.

    Returns:
        tuple: flat pixel index (M,), depth (M,), face index (M,), perspective-correct
        barycentrics (M, 3).
    """
    camera_points = mesh.points @ rotation.T + translation
    uv = project_points(mesh.points, rotation, translation, camera_matrix)
    corners = camera_points[mesh.faces]
    face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    # Outward normals point away from the camera on back faces of a closed mesh.
    front = np.einsum("fk,fk->f", face_normals, corners[:, 0]) < 0
    faces = np.nonzero(front)[0]
    tri_uv = uv[mesh.faces[faces]]
    x0 = np.clip(np.ceil(tri_uv[..., 0].min(1)), 0, width).astype(np.int64)
    x1 = np.clip(np.floor(tri_uv[..., 0].max(1)), -1, width - 1).astype(np.int64)
    y0 = np.clip(np.ceil(tri_uv[..., 1].min(1)), 0, height).astype(np.int64)
    y1 = np.clip(np.floor(tri_uv[..., 1].max(1)), -1, height - 1).astype(np.int64)
    box_width, box_height = np.maximum(x1 - x0 + 1, 0), np.maximum(y1 - y0 + 1, 0)
    counts = box_width * box_height
    owner = np.repeat(np.arange(len(faces)), counts)
    offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    px = x0[owner] + offset % box_width[owner]
    py = y0[owner] + offset // box_width[owner]
    barycentric = _barycentrics(tri_uv, owner, px, py)
    inside = np.all(barycentric >= -1e-9, axis=1)
    owner, px, py, barycentric = owner[inside], px[inside], py[inside], barycentric[inside]
    # Screen-space barycentrics interpolate 1/z linearly (perspective-correct depth).
    inverse_depth = barycentric / camera_points[mesh.faces[faces[owner]], 2]
    inverse_sum = inverse_depth.sum(1)
    return py * width + px, 1.0 / inverse_sum, faces[owner], inverse_depth / inverse_sum[:, None]


def _barycentrics(tri_uv, owner, px, py):
    a, b, c = tri_uv[:, 0], tri_uv[:, 1], tri_uv[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    area = np.where(np.abs(area) < 1e-12, np.inf, area)  # degenerate triangles cover nothing
    # Edge functions w_k(p) = A_k x + B_k y + C_k, normalised by the doubled area.
    coefficients = []
    for p, q in ((b, c), (c, a), (a, b)):
        coefficients.append(
            np.stack(
                [
                    (p[:, 1] - q[:, 1]) / area,
                    (q[:, 0] - p[:, 0]) / area,
                    (p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]) / area,
                ],
                -1,
            )
        )
    coefficients = np.stack(coefficients, 1)[owner]  # (M, 3, 3)
    return coefficients[..., 0] * px[:, None] + coefficients[..., 1] * py[:, None] + coefficients[..., 2]


def _shaded_colors(mesh, rotation, light_direction, ambient):
    """Lambertian vertex colours: ambient + (1 - ambient) max(0, n . l)."""
    normals = mesh.normals @ rotation.T
    diffuse = np.clip(normals @ light_direction, 0.0, None)
    return mesh.colors * (ambient + (1.0 - ambient) * diffuse)[:, None]


def render(meshes, rotations, translations, camera_matrix, width, height, background, light_direction, ambient=0.45):
    """Renders posed meshes over a background with a z-buffer and Lambertian shading.

    Args:
        meshes (list[Mesh]): one per instance (the same mesh may repeat).
        rotations (np.ndarray): (N, 3, 3) model -> camera.
        translations (np.ndarray): (N, 3) mm.
        camera_matrix (np.ndarray): (3, 3).
        width (int): image width in pixels.
        height (int): image height in pixels.
        background (np.ndarray): (H, W, 3) uint8 RGB.
        light_direction (np.ndarray): (3,) unit vector from the surface towards the light,
            camera frame.
        ambient (float): ambient share of the lighting, in [0, 1].

    Returns:
        RenderResult
    """
    num_instances = len(meshes)
    masks = np.zeros((num_instances, height * width), dtype=bool)
    fragments = []
    for index, (mesh, rotation, translation) in enumerate(zip(meshes, rotations, translations)):
        pixel, depth, face, barycentric = _fragments(mesh, rotation, translation, camera_matrix, width, height)
        masks[index, pixel] = True
        fragments.append((pixel, depth, face, barycentric, np.full(len(pixel), index)))
    pixel, depth, face, barycentric, instance = (np.concatenate(parts) for parts in zip(*fragments))
    depth_buffer = np.full(height * width, np.inf)
    np.minimum.at(depth_buffer, pixel, depth)
    nearest = depth == depth_buffer[pixel]
    labels = np.full(height * width, -1, dtype=np.int64)
    labels[pixel[nearest]] = instance[nearest]
    image = background.reshape(-1, 3).copy()
    for index, (mesh, rotation) in enumerate(zip(meshes, rotations)):
        mine = nearest & (instance == index)
        colors = _shaded_colors(mesh, rotation, light_direction, ambient)
        corner_colors = colors[mesh.faces[face[mine]]]  # (M, 3 corners, 3 channels)
        shaded = np.einsum("mk,mkc->mc", barycentric[mine], corner_colors)
        image[pixel[mine]] = np.clip(np.rint(shaded), 0, 255).astype(np.uint8)
    visible = labels[None, :] == np.arange(num_instances)[:, None]
    shape = (num_instances, height, width)
    depth_image = np.where(np.isfinite(depth_buffer), depth_buffer, 0.0).reshape(height, width)
    return RenderResult(image.reshape(height, width, 3), masks.reshape(shape), visible.reshape(shape), depth_image)


def render_depth(points, faces, rotation, translation, camera_matrix, width, height):
    """Z-buffer depth image of one posed mesh, with the rasteriser that draws the datasets.

    The VSD pose error (eval/bop_metrics.py) compares such renders with a scene's depth image;
    using the same rasteriser as the synthetic depth keeps a ground-truth pose at zero error.

    Args:
        points (np.ndarray): (V, 3) model vertices.
        faces (np.ndarray): (F, 3) triangles, counter-clockwise seen from outside (back faces
            are culled).
        rotation (np.ndarray): (3, 3) model -> camera.
        translation (np.ndarray): (3,) in the unit of ``points``.
        camera_matrix (np.ndarray): (3, 3).
        width (int): image width in pixels.
        height (int): image height in pixels.

    Returns:
        np.ndarray: (H, W) float64 depth (z) in the unit of ``points``, 0 where the mesh is absent.
    """
    mesh = Mesh(np.asarray(points, np.float64), np.asarray(faces, np.int64), colors=None, normals=None)
    pixel, depth, _, _ = _fragments(
        mesh, np.asarray(rotation, np.float64), np.asarray(translation, np.float64).reshape(3), camera_matrix,
        width, height,
    )  # fmt: skip
    buffer = np.full(height * width, np.inf)
    np.minimum.at(buffer, pixel, depth)
    return np.where(np.isfinite(buffer), buffer, 0.0).reshape(height, width)


# ---------------------------------------------------------------------------------------------
# Scenes
# ---------------------------------------------------------------------------------------------


class _Backgrounds:
    """Random crops of the photographs that ship with scikit-image, loaded once."""

    def __init__(self):
        import skimage.data  # deferred: only the synthesiser needs scikit-image

        self.photos = []
        for name in BACKGROUND_IMAGES:
            photo = np.asarray(getattr(skimage.data, name)())
            if photo.ndim == 2:
                photo = np.repeat(photo[..., None], 3, axis=-1)
            self.photos.append(np.ascontiguousarray(photo[..., :3]))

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
            ``max_rotation_deg`` (see :func:`random_rotations`).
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
    light, ambient = _random_light(rng), rng.uniform(*AMBIENT_RANGE)
    for _ in range(MAX_SCENE_TRIES):
        rotations, translations = _random_poses(
            meshes, camera_matrix, width, height, options["depth_range"], options["occlusion"], rng,
            options.get("max_rotation_deg"),
        )
        if rotations is None:
            continue
        rotations = np.round(rotations, POSE_DECIMALS)
        translations = np.round(translations, POSE_DECIMALS)
        result = render(meshes, rotations, translations, camera_matrix, width, height, background, light, ambient)
        full = result.masks.reshape(len(meshes), -1).sum(1)
        visible = result.visible_masks.reshape(len(meshes), -1).sum(1)
        if np.all(full > 0) and np.all(visible >= options["min_visible_fraction"] * full):
            return result, rotations, translations
    raise RuntimeError(
        f"could not place {len(meshes)} objects in a {width}x{height} image at depths "
        f"{options['depth_range']} mm with {options['min_visible_fraction']:.0%} visible after "
        f"{MAX_SCENE_TRIES} tries: raise --max-depth, the image size or lower --min-visible"
    )


# ---------------------------------------------------------------------------------------------
# Writers
# ---------------------------------------------------------------------------------------------


def _format_floats(values, fmt="{:.8f}"):
    return "[" + ", ".join(fmt.format(float(value)) for value in values) + "]"


def _png(image):
    """PNG bytes of an RGB or single-channel uint8 image (encoded once, written many times)."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return encoded.tobytes()


def _write_bytes(path, data):
    with open(path, "wb") as file:
        file.write(data)


def _write_text(path, text):
    with open(path, "w", encoding="utf-8", newline="\n") as file:
        file.write(text)


def _camera_k_list(camera_matrix):
    return [float(value) for value in camera_matrix.reshape(-1)]


def _models_info(objects):
    info = {}
    for obj in objects:
        minimum, maximum = obj.mesh.points.min(0), obj.mesh.points.max(0)
        info[obj.object_id] = {
            "diameter": obj.diameter,
            "min_x": minimum[0], "min_y": minimum[1], "min_z": minimum[2],
            "size_x": maximum[0] - minimum[0], "size_y": maximum[1] - minimum[1], "size_z": maximum[2] - minimum[2],
        }  # fmt: skip
    return info


def _write_objects_json(models_dir, objects):
    table = {
        str(obj.object_id): {"name": obj.name, "symmetric": obj.symmetric, "mask_value": obj.mask_value}
        for obj in objects
    }
    _write_text(models_dir / "objects.json", json.dumps(table, indent=2) + "\n")


class LinemodWriter:
    """Writes the ``Linemod_preprocessed`` layout (and, with ``occlusion=True``, ``data/02``)."""

    def __init__(self, root, objects, camera_matrix, occlusion=False):
        self.root, self.objects, self.camera_matrix, self.occlusion = root, objects, camera_matrix, occlusion
        self.scenes = []
        for obj in objects:
            for sub in ("rgb", "mask", "mask_visib"):
                (self._object_dir(obj.object_id) / sub).mkdir(parents=True, exist_ok=True)
        if occlusion:
            for sub in ("rgb", "merged_masks"):
                (self._occlusion_dir() / sub).mkdir(parents=True, exist_ok=True)
            for obj in objects:
                (self._occlusion_dir() / "valid_poses" / obj.name).mkdir(parents=True, exist_ok=True)
        (root / "models").mkdir(parents=True, exist_ok=True)

    def _object_dir(self, object_id):
        return self.root / "data" / f"{object_id:02d}"

    def _occlusion_dir(self):
        return self.root / "data" / OCCLUSION_FOLDER

    def add(self, scene, result):
        name = f"{scene.image_id:04d}.png"
        rgb = _png(result.image)
        for index, object_id in enumerate(scene.object_ids):
            folder = self._object_dir(object_id)
            _write_bytes(folder / "rgb" / name, rgb)
            _write_bytes(folder / "mask" / name, _png(result.masks[index].astype(np.uint8) * 255))
            _write_bytes(folder / "mask_visib" / name, _png(result.visible_masks[index].astype(np.uint8) * 255))
        if self.occlusion:
            _write_bytes(self._occlusion_dir() / "rgb" / name, rgb)
            merged = np.zeros(result.image.shape[:2], dtype=np.uint8)
            values = {obj.object_id: obj.mask_value for obj in self.objects}
            for index, object_id in enumerate(scene.object_ids):
                merged[result.visible_masks[index]] = values[object_id]
            _write_bytes(self._occlusion_dir() / "merged_masks" / name, _png(merged))
        self.scenes.append(scene)

    def finish(self):
        for obj in self.objects:
            self._write_folder(self._object_dir(obj.object_id), only_object=obj.object_id)
        if self.occlusion:
            self._write_folder(self._occlusion_dir(), only_object=None)
            self._write_valid_poses()
        self._write_models()

    def _write_folder(self, folder, only_object):
        gt_lines, info_lines = [], []
        for scene in self.scenes:
            gt_lines.append(f"{scene.image_id}:")
            for index, object_id in enumerate(scene.object_ids):
                if only_object is not None and object_id != only_object:
                    continue
                gt_lines += [
                    f"- cam_R_m2c: {_format_floats(scene.rotations[index].reshape(-1))}",
                    f"  cam_t_m2c: {_format_floats(scene.translations[index])}",
                    f"  obj_bb: [{', '.join(str(int(v)) for v in scene.boxes[index])}]",
                    f"  obj_id: {object_id}",
                ]
            info_lines += [
                f"{scene.image_id}:",
                f"  cam_K: [{', '.join(repr(v) for v in _camera_k_list(self.camera_matrix))}]",
                "  depth_scale: 1.0",
            ]
        _write_text(folder / "gt.yml", "\n".join(gt_lines) + "\n")
        _write_text(folder / "info.yml", "\n".join(info_lines) + "\n")
        for split, train in (("train", True), ("test", False)):
            ids = [f"{scene.image_id:04d}\n" for scene in self.scenes if scene.train == train]
            _write_text(folder / f"{split}.txt", "".join(ids))

    def _write_valid_poses(self):
        for obj in self.objects:
            image_ids = [scene.image_id for scene in self.scenes if obj.object_id in scene.object_ids]
            for k, image_id in enumerate(image_ids):
                _write_text(self._occlusion_dir() / "valid_poses" / obj.name / f"{k}.txt", f"{image_id}\n")

    def _write_models(self):
        models_dir = self.root / "models"
        for obj in self.objects:
            mesh = obj.mesh
            write_ply(models_dir / f"obj_{obj.object_id:02d}.ply", mesh.points, mesh.faces, mesh.colors, mesh.normals)
        lines = []
        for object_id, entry in _models_info(self.objects).items():
            fields = ", ".join(f"{key}: {value:.8f}" for key, value in entry.items())
            lines.append(f"{object_id}: {{{fields}}}")
        _write_text(models_dir / "models_info.yml", "\n".join(lines) + "\n")
        _write_objects_json(models_dir, self.objects)


class BopWriter:
    """Writes the BOP layout: split folders ``train/000000`` and ``test/000000``."""

    def __init__(self, root, objects, camera_matrix, width, height):
        self.root, self.objects, self.camera_matrix = root, objects, camera_matrix
        self.width, self.height = width, height
        self.scenes = []
        for split in ("train", "test"):
            for sub in ("rgb", "depth", "mask", "mask_visib"):
                (self._scene_dir(split) / sub).mkdir(parents=True, exist_ok=True)
        (root / "models").mkdir(parents=True, exist_ok=True)

    def _scene_dir(self, split):
        return self.root / split / f"{BOP_SCENE_ID:06d}"

    def add(self, scene, result):
        folder = self._scene_dir("train" if scene.train else "test")
        _write_bytes(folder / "rgb" / f"{scene.image_id:06d}.png", _png(result.image))
        _write_bytes(folder / "depth" / f"{scene.image_id:06d}.png", _png(_depth_png_values(result.depth)))
        for index in range(len(scene.object_ids)):
            name = f"{scene.image_id:06d}_{index:06d}.png"
            _write_bytes(folder / "mask" / name, _png(result.masks[index].astype(np.uint8) * 255))
            _write_bytes(folder / "mask_visib" / name, _png(result.visible_masks[index].astype(np.uint8) * 255))
        self.scenes.append(scene)

    def finish(self):
        for split, train in (("train", True), ("test", False)):
            self._write_scene_files(self._scene_dir(split), [scene for scene in self.scenes if scene.train == train])
        fx, fy, cx, cy = (
            self.camera_matrix[0, 0],
            self.camera_matrix[1, 1],
            self.camera_matrix[0, 2],
            self.camera_matrix[1, 2],
        )
        camera = {
            "cx": cx,
            "cy": cy,
            "depth_scale": BOP_DEPTH_SCALE,
            "fx": fx,
            "fy": fy,
            "height": self.height,
            "width": self.width,
        }
        _write_text(self.root / "camera.json", json.dumps({k: _plain(v) for k, v in camera.items()}, indent=2) + "\n")
        targets = []
        for scene in self.scenes:
            if scene.train:
                continue
            for object_id in sorted(set(scene.object_ids)):
                count = scene.object_ids.count(object_id)
                targets.append(
                    {"im_id": scene.image_id, "inst_count": count, "obj_id": object_id, "scene_id": BOP_SCENE_ID}
                )
        _write_text(self.root / "test_targets_bop19.json", json.dumps(targets) + "\n")
        self._write_models()

    def _write_scene_files(self, folder, scenes):
        scene_gt, scene_camera, scene_gt_info = {}, {}, {}
        for scene in scenes:
            key = str(scene.image_id)
            scene_gt[key] = [
                {
                    "cam_R_m2c": [_plain(v) for v in scene.rotations[index].reshape(-1)],
                    "cam_t_m2c": [_plain(v) for v in scene.translations[index]],
                    "obj_id": object_id,
                }
                for index, object_id in enumerate(scene.object_ids)
            ]
            scene_camera[key] = {"cam_K": _camera_k_list(self.camera_matrix), "depth_scale": BOP_DEPTH_SCALE}
            scene_gt_info[key] = [
                {
                    "bbox_obj": [int(v) for v in scene.boxes[index]],
                    "bbox_visib": [int(v) for v in scene.visible_boxes[index]],
                    "px_count_all": int(scene.pixel_counts[index]),
                    # The depth image has a value on every silhouette pixel: all are valid.
                    "px_count_valid": int(scene.pixel_counts[index]),
                    "px_count_visib": int(scene.visible_pixel_counts[index]),
                    "visib_fract": float(scene.visible_pixel_counts[index] / scene.pixel_counts[index]),
                }
                for index in range(len(scene.object_ids))
            ]
        for name, content in (("scene_gt", scene_gt), ("scene_camera", scene_camera), ("scene_gt_info", scene_gt_info)):
            _write_text(folder / f"{name}.json", json.dumps(content, indent=1) + "\n")

    def _write_models(self):
        models_dir = self.root / "models"
        lines = []
        for obj in self.objects:
            mesh = obj.mesh
            write_ply(models_dir / f"obj_{obj.object_id:06d}.ply", mesh.points, mesh.faces, mesh.colors, mesh.normals)
        for object_id, entry in _models_info(self.objects).items():
            entry = {key: _plain(value) for key, value in entry.items()}
            if next(obj for obj in self.objects if obj.object_id == object_id).symmetric:
                entry["symmetries_continuous"] = [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
            lines.append(f'  "{object_id}": {json.dumps(entry)}')
        _write_text(models_dir / "models_info.json", "{\n" + ",\n".join(lines) + "\n}\n")
        _write_objects_json(models_dir, self.objects)


def _depth_png_values(depth):
    """Depth in mm as BOP's uint16 PNG values (``value * BOP_DEPTH_SCALE`` mm)."""
    return np.clip(np.rint(depth / BOP_DEPTH_SCALE), 0, np.iinfo(np.uint16).max).astype(np.uint16)


def _plain(value):
    """A JSON number rounded like the written poses (ints stay ints)."""
    if isinstance(value, (int, np.integer)):
        return int(value)
    return round(float(value), POSE_DECIMALS)


# ---------------------------------------------------------------------------------------------
# Entry points
# ---------------------------------------------------------------------------------------------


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
        layout="linemod",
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
    ):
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
        self.objects = make_objects(num_objects, np.random.default_rng(object_seed))
        self.train_ids = split_image_ids(num_images, train_fraction, np.random.default_rng(split_seed))
        if layout == "bop":
            self.writer = BopWriter(self.root, self.objects, self.camera_matrix, width, height)
        else:
            self.writer = LinemodWriter(self.root, self.objects, self.camera_matrix, occlusion=layout == "occlusion")
        self.instances = [index for index in range(num_objects) for _ in range(instances_per_object)]
        self.options = {
            "depth_range": (min_depth, max_depth),
            "occlusion": occlusion,
            "min_visible_fraction": min_visible_fraction,
            "max_rotation_deg": max_rotation_deg,
        }
        self.backgrounds = _Backgrounds()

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


def synthesize(out_dir, layout="linemod", num_objects=3, num_images=20, seed=0, progress=False, **options):
    """Renders a dataset into ``out_dir``.

    Args:
        out_dir (str | os.PathLike): dataset root (created).
        layout (str): ``linemod``, ``occlusion`` or ``bop`` (see the module docstring).
        num_objects (int): number of distinct objects.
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
            view (``CANONICAL_ROTATION``) instead of uniform on SO(3).

    Returns:
        dict: ``root``, ``layout``, ``objects`` (id, name, symmetric, diameter), ``symmetric_ids``,
        ``num_images``, ``train_ids``, ``test_ids``, ``camera_matrix`` and ``paths``.
    """
    synthesizer = Synthesizer(out_dir, layout, num_objects, num_images, seed, **options)
    for image_id in tqdm(range(num_images), desc=f"synthesize {layout}", unit="img", disable=not progress):
        synthesizer.add_image(image_id)
    return synthesizer.finish()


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


def _camera_argument(text):
    try:
        values = [float(value) for value in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"--camera expects fx,fy,cx,cy (four numbers), got {text!r}")
    return tuple(values)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        description="Render a synthetic 6D-pose dataset in the Linemod, Occlusion or BOP layout."
    )
    parser.add_argument("--out", required=True, help="output dataset root (created)")
    parser.add_argument("--layout", choices=LAYOUTS, default="linemod", help="on-disk layout (default: linemod)")
    parser.add_argument("--num-objects", type=int, default=3, help="number of distinct objects (default: 3)")
    parser.add_argument("--num-images", type=int, default=20, help="number of images (default: 20)")
    parser.add_argument(
        "--seed", type=int, default=0, help="random seed; the same seed gives identical files (default: 0)"
    )
    parser.add_argument(
        "--train-fraction",
        type=float,
        default=0.15,
        help="share of images in the training split (default: 0.15, as Linemod)",
    )
    parser.add_argument("--width", type=int, default=640, help="image width in pixels (default: 640)")
    parser.add_argument("--height", type=int, default=480, help="image height in pixels (default: 480)")
    parser.add_argument(
        "--camera", type=_camera_argument, default=None,
        help="intrinsics fx,fy,cx,cy in pixels (default: Linemod's 572.4114,573.57043,325.2611,242.04899, scaled to --width/--height)",
    )  # fmt: skip
    parser.add_argument(
        "--instances-per-object",
        type=int,
        default=1,
        help="instances of each object per image; bop layout only (default: 1)",
    )
    parser.add_argument("--min-depth", type=float, default=600.0, help="nearest object depth in mm (default: 600)")
    parser.add_argument("--max-depth", type=float, default=1200.0, help="farthest object depth in mm (default: 1200)")
    parser.add_argument(
        "--occlusion", type=float, default=0.3,
        help="probability in [0, 1] of placing an object next to an earlier one, so that they overlap (default: 0.3)",
    )  # fmt: skip
    parser.add_argument(
        "--min-visible",
        type=float,
        default=0.5,
        help="minimum visible share of every object's silhouette (default: 0.5)",
    )
    parser.add_argument(
        "--max-rotation-deg", type=float, default=None,
        help="rotations within this angle of a canonical view (upright, top visible) instead of uniform "
             "over all rotations (default: all rotations)",
    )  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    return parser.parse_args(argv)


def main(argv=None):
    """Command-line entry point; returns the summary dict."""
    args = parse_args(argv)
    summary = synthesize(
        args.out,
        layout=args.layout,
        num_objects=args.num_objects,
        num_images=args.num_images,
        seed=args.seed,
        train_fraction=args.train_fraction,
        width=args.width,
        height=args.height,
        camera=args.camera,
        instances_per_object=args.instances_per_object,
        min_depth=args.min_depth,
        max_depth=args.max_depth,
        occlusion=args.occlusion,
        min_visible_fraction=args.min_visible,
        max_rotation_deg=args.max_rotation_deg,
        progress=not args.quiet,
    )
    if not args.quiet:
        _print_summary(summary)
    return summary


def _print_summary(summary):
    print(f"layout {summary['layout']}: {summary['root']}")
    for obj in summary["objects"]:
        flag = " (symmetric)" if obj["symmetric"] else ""
        print(f"  object {obj['id']:2d} {obj['name']:<10s} diameter {obj['diameter']:.1f} mm{flag}")
    print(f"  symmetric ids: {summary['symmetric_ids']}")
    print(f"  images: {summary['num_images']} (train {len(summary['train_ids'])}, test {len(summary['test_ids'])})")
    for name, path in summary["paths"].items():
        print(f"  {name}: {path}")


if __name__ == "__main__":
    main()
