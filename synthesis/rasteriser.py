"""A vectorised NumPy z-buffer rasteriser with Lambertian shading (no OpenGL, no GPU).

The synthetic datasets and the VSD pose error (``eval/bop/metrics.py``) share it, so a
ground-truth pose renders the depth it was written with.
"""

import dataclasses

import numpy as np

from core.geometry import project_points
from synthesis.meshes import Mesh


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


def _shaded_colors(mesh, rotation, light_direction, ambient, intensity=1.0):
    """Lambertian vertex colours: intensity (ambient + (1 - ambient) max(0, n . l))."""
    normals = mesh.normals @ rotation.T
    diffuse = np.clip(normals @ light_direction, 0.0, None)
    shade = ambient + (1.0 - ambient) * diffuse
    if intensity != 1.0:  # the standard light stays bit-identical to earlier datasets
        shade = shade * intensity
    return mesh.colors * shade[:, None]


def render(
    meshes, rotations, translations, camera_matrix, width, height, background, light_direction, ambient=0.45,
    intensity=1.0,
):  # fmt: skip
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
        intensity (float): factor on the shaded colours (clipped to 255).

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
        colors = _shaded_colors(mesh, rotation, light_direction, ambient, intensity)
        corner_colors = colors[mesh.faces[face[mine]]]  # (M, 3 corners, 3 channels)
        shaded = np.einsum("mk,mkc->mc", barycentric[mine], corner_colors)
        image[pixel[mine]] = np.clip(np.rint(shaded), 0, 255).astype(np.uint8)
    visible = labels[None, :] == np.arange(num_instances)[:, None]
    shape = (num_instances, height, width)
    depth_image = np.where(np.isfinite(depth_buffer), depth_buffer, 0.0).reshape(height, width)
    return RenderResult(image.reshape(height, width, 3), masks.reshape(shape), visible.reshape(shape), depth_image)


def render_depth(points, faces, rotation, translation, camera_matrix, width, height):
    """Z-buffer depth image of one posed mesh, with the rasteriser that draws the datasets.

    The VSD pose error (eval/bop/metrics.py) compares such renders with a scene's depth image;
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
