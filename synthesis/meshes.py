"""Procedural, vertex-coloured meshes (in mm): the objects of the embedded synthetic dataset.

``make_objects`` hands out boxes and surfaces of revolution; :mod:`synthesis.user_models` builds
the same :class:`SyntheticObject` from a user's PLY files instead.
"""

import colorsys
import dataclasses

import numpy as np

from generators.object_models import model_diameter

# LM-O object ids and their merged-mask values in the Occlusion dataset; synthetic objects reuse
# them in order, then continue from 13 (values spread over what is left).
LMO_OBJECT_IDS = (1, 5, 6, 8, 9, 10, 11, 12)
LMO_MASK_VALUES = (21, 106, 128, 170, 191, 213, 234, 255)
MAX_OBJECTS = 50

# Object sizes like Linemod's (diameters of 102-261 mm in LM-O).
MIN_DIAMETER_MM = 60.0
MAX_DIAMETER_MM = 240.0
# Object kinds in the order they are handed out; "vase" and "bottle" are symmetric about z.
OBJECT_KINDS = ("mug", "vase", "lblock", "stairs", "tblock", "bottle")
SYMMETRIC_KINDS = ("vase", "bottle")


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
        known_diameter (float | None): the diameter from a user's models_info file; None to
            compute it from the mesh.
        symmetries (dict | None): BOP ``symmetries_discrete``/``symmetries_continuous`` to write
            into models_info.json; None writes a continuous z-axis symmetry when ``symmetric``.
        source (str | None): the user's PLY file it was read from; None for procedural objects.
    """

    object_id: int
    name: str
    mesh: Mesh
    symmetric: bool
    mask_value: int
    known_diameter: float = None
    symmetries: dict = None
    source: str = None

    @property
    def diameter(self):
        """The models_info diameter when one was read, else the mesh's."""
        if self.known_diameter is not None:
            return self.known_diameter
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
    objects = []
    for index in range(num_objects):
        kind = OBJECT_KINDS[index % len(OBJECT_KINDS)]
        symmetric = kind in SYMMETRIC_KINDS
        mesh = _symmetric_mesh(kind, rng) if symmetric else _asymmetric_mesh(kind, rng)
        mesh = _centred_and_scaled(mesh, rng.uniform(MIN_DIAMETER_MM, MAX_DIAMETER_MM))
        cycle = index // len(OBJECT_KINDS)
        name = kind if cycle == 0 else f"{kind}{cycle + 1}"
        objects.append(SyntheticObject(ids[index], name, mesh, symmetric, mask_value_for(index)))
    return objects


def mask_value_for(index):
    """The Occlusion ``merged_masks`` value of the ``index``-th object: LM-O's, then spread out."""
    if index < len(LMO_MASK_VALUES):
        return LMO_MASK_VALUES[index]
    return int(np.linspace(40, 250, MAX_OBJECTS).astype(int)[index])
