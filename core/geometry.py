"""Rotation, projection and translation-recovery maths shared by data, model, losses and metrics.

NumPy functions work in float64 on single inputs and on batches (a leading N axis). Their
``keras.ops`` twins for the graph live beside their one user: ``losses.axis_angle_to_matrix_ops``
and ``layers.recover_translation_ops``.

Rotations are Rodrigues (axis-angle) vectors in radians or 3x3 matrices mapping model
coordinates to camera coordinates (x right, y down, z forward).

Example:
    >>> import numpy as np
    >>> rotation = axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2]))
    >>> np.allclose(matrix_to_axis_angle(rotation), [0.0, 0.0, np.pi / 2])
    True
"""
import numpy as np

# The camera vector and the Linemod camera live in core.config; geometry uses them and serves them.
from core.config import (  # noqa: F401
    CAMERA_FX,
    CAMERA_FY,
    CAMERA_IMAGE_SCALE,
    CAMERA_PX,
    CAMERA_PY,
    CAMERA_TRANSLATION_SCALE,
    DEFAULT_TRANSLATION_SCALE,
    LINEMOD_CAMERA_MATRIX,
    LINEMOD_IMAGE_SIZE,
    NUM_CAMERA_PARAMETERS,
)

# Below this angle (radians) sin(x)/x is replaced by its Taylor series, whose truncation error
# (x^6/5040) is far below float64 precision there and avoids 0/0.
SMALL_ANGLE = 1e-4
# Above this angle the axis is read from the symmetric part of R: the antisymmetric part
# (proportional to sin(theta)) vanishes at pi and would leave the axis undetermined.
NEAR_PI_COS = -0.9

# Corner order of cuboid_corners: the bottom face (min z) counter-clockwise seen from +z starting
# at (min_x, min_y), then the top face (max z) in the same order.
CUBOID_CORNER_SIGNS = np.array(
    [
        [0, 0, 0],
        [1, 0, 0],
        [1, 1, 0],
        [0, 1, 0],
        [0, 0, 1],
        [1, 0, 1],
        [1, 1, 1],
        [0, 1, 1],
    ],
    dtype=np.float64,
)
# The 12 edges of the cuboid as index pairs into cuboid_corners: bottom face, top face, pillars.
CUBOID_EDGES = [
    (0, 1), (1, 2), (2, 3), (3, 0),
    (4, 5), (5, 6), (6, 7), (7, 4),
    (0, 4), (1, 5), (2, 6), (3, 7),
]  # fmt: skip


class InvalidRotationError(ValueError):
    """A matrix that should be a rotation is not orthonormal with determinant +1."""


def _skew(vectors):
    """(N, 3) -> (N, 3, 3) cross-product matrices."""
    x, y, z = vectors[:, 0], vectors[:, 1], vectors[:, 2]
    zero = np.zeros_like(x)
    return np.stack(
        [
            np.stack([zero, -z, y], axis=-1),
            np.stack([z, zero, -x], axis=-1),
            np.stack([-y, x, zero], axis=-1),
        ],
        axis=-2,
    )


def _sinc(angles):
    """sin(x)/x, with the Taylor series 1 - x^2/6 + x^4/120 near 0."""
    safe = np.where(angles < SMALL_ANGLE, 1.0, angles)
    series = 1.0 - angles**2 / 6.0 + angles**4 / 120.0
    return np.where(angles < SMALL_ANGLE, series, np.sin(safe) / safe)


def _as_batch(array, single_ndim, name):
    array = np.asarray(array, dtype=np.float64)
    if array.ndim == single_ndim:
        return array[None], True
    if array.ndim == single_ndim + 1:
        return array, False
    raise ValueError(f"{name}: expected {single_ndim} or {single_ndim + 1} dimensions, got {array.shape}")


def axis_angle_to_matrix(rvec):
    """Rodrigues' formula: axis-angle vectors to rotation matrices.

    R = I + sinc(θ)·[r]x + ½·sinc(θ/2)²·[r]x², which equals the textbook form with the unit axis
    but never divides by θ, so it is exact at θ = 0 and well conditioned at θ = π.

    Args:
        rvec (np.ndarray): (3,) or (N, 3) rotation vectors, radians.

    Returns:
        np.ndarray: (3, 3) or (N, 3, 3) float64.
    """
    vectors, single = _as_batch(rvec, 1, "axis_angle_to_matrix")
    if vectors.shape[-1] != 3:
        raise ValueError(f"axis_angle_to_matrix: expected (..., 3), got {vectors.shape}")
    angles = np.linalg.norm(vectors, axis=-1)
    skew = _skew(vectors)
    first = _sinc(angles)[:, None, None]
    # (1 - cos θ)/θ² = ½ sinc(θ/2)², without the cancellation of 1 - cos θ at small θ.
    second = (0.5 * _sinc(angles / 2.0) ** 2)[:, None, None]
    matrices = np.eye(3) + first * skew + second * (skew @ skew)
    return matrices[0] if single else matrices


def matrix_to_axis_angle(R):
    """Inverse Rodrigues: rotation matrices to axis-angle vectors.

    The angle comes from atan2(|v|, cos θ), with v the antisymmetric part (sin θ times the axis),
    which is accurate at both ends. Near π the axis is taken from the symmetric part, column of
    the largest diagonal entry, and its sign from v. At exactly π, r and −r are both valid.

    Args:
        R (np.ndarray): (3, 3) or (N, 3, 3) rotation matrices.

    Returns:
        np.ndarray: (3,) or (N, 3) float64, radians, with |r| in [0, π].
    """
    matrices, single = _as_batch(R, 2, "matrix_to_axis_angle")
    if matrices.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_axis_angle: expected (..., 3, 3), got {matrices.shape}")
    sin_axis = 0.5 * np.stack(
        [
            matrices[:, 2, 1] - matrices[:, 1, 2],
            matrices[:, 0, 2] - matrices[:, 2, 0],
            matrices[:, 1, 0] - matrices[:, 0, 1],
        ],
        axis=-1,
    )
    sin_angle = np.linalg.norm(sin_axis, axis=-1)
    cos_angle = np.clip(0.5 * (np.trace(matrices, axis1=1, axis2=2) - 1.0), -1.0, 1.0)
    angles = np.arctan2(sin_angle, cos_angle)
    vectors = sin_axis / _sinc(angles)[:, None]
    near_pi = cos_angle < NEAR_PI_COS
    if np.any(near_pi):
        vectors[near_pi] = _axis_near_pi(matrices[near_pi], cos_angle[near_pi], sin_axis[near_pi])
        vectors[near_pi] *= angles[near_pi, None]
    return vectors[0] if single else vectors


def _axis_near_pi(matrices, cos_angle, sin_axis):
    """Unit axes from (R + Rᵀ)/2 − cos θ·I = (1 − cos θ)·a·aᵀ."""
    outer = 0.5 * (matrices + np.swapaxes(matrices, 1, 2)) - cos_angle[:, None, None] * np.eye(3)
    rows = np.arange(len(matrices))
    best = np.argmax(np.diagonal(outer, axis1=1, axis2=2), axis=-1)
    axes = outer[rows, :, best]
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    # The symmetric part fixes the axis only up to sign; the antisymmetric part (sin θ·a) decides.
    flip = np.sum(axes * sin_axis, axis=-1) < 0
    axes[flip] *= -1.0
    return axes


def project_points(points, R, t, K):
    """Pinhole projection of model points.

    Args:
        points (np.ndarray): (M, 3) model points.
        R (np.ndarray): (3, 3) rotation, model -> camera.
        t (np.ndarray): (3,) translation, same unit as ``points``.
        K (np.ndarray): (3, 3) camera matrix.

    Returns:
        np.ndarray: (M, 2) pixel coordinates (x right, y down).
    """
    points = np.asarray(points, dtype=np.float64)
    camera_points = points @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64).reshape(1, 3)
    homogeneous = camera_points @ np.asarray(K, dtype=np.float64).T
    return homogeneous[:, :2] / homogeneous[:, 2:3]


def cuboid_corners(model_info):
    """The 8 corners of a model's axis-aligned bounding box.

    Order (see ``CUBOID_CORNER_SIGNS``): corners 0-3 are the min-z face, going
    (min_x, min_y) -> (max_x, min_y) -> (max_x, max_y) -> (min_x, max_y); corners 4-7 are the
    max-z face in the same order. ``CUBOID_EDGES`` lists the 12 edges.

    Args:
        model_info (dict): one ``models_info`` entry with min_x/y/z and size_x/y/z.

    Returns:
        np.ndarray: (8, 3) float64, model frame.
    """
    try:
        minimum = np.array([model_info["min_x"], model_info["min_y"], model_info["min_z"]], dtype=np.float64)
        size = np.array([model_info["size_x"], model_info["size_y"], model_info["size_z"]], dtype=np.float64)
    except KeyError as error:
        raise ValueError(f"cuboid_corners: model_info lacks key {error}") from None
    return minimum + CUBOID_CORNER_SIGNS * size


def recover_translation(center_xy, tz, K):
    """Full translation from the 2D object centre and the depth (paper eq. 4-5).

    t_x = (c_x − p_x)·t_z / f_x and t_y = (c_y − p_y)·t_z / f_y (Bukschat & Vetter 2020, eq. 4
    and 5), the inverse of projecting t with K.

    Args:
        center_xy (np.ndarray): (..., 2) centre in pixels of the image K belongs to.
        tz (np.ndarray): (...) depth.
        K (np.ndarray): (3, 3) camera matrix.

    Returns:
        np.ndarray: (..., 3) translation in the unit of ``tz``.
    """
    K = np.asarray(K, dtype=np.float64)
    center_xy = np.asarray(center_xy, dtype=np.float64)
    tz = np.asarray(tz, dtype=np.float64)
    tx = (center_xy[..., 0] - K[0, 2]) * tz / K[0, 0]
    ty = (center_xy[..., 1] - K[1, 2]) * tz / K[1, 1]
    return np.stack([tx, ty, np.broadcast_to(tz, tx.shape)], axis=-1)


def rotation_z(angle_degrees):
    """Rotation about the camera z axis that matches an OpenCV image rotation.

    ``cv2.getRotationMatrix2D(center, angle, 1)`` maps a pixel u to
    u' − c = [[cos a, sin a], [−sin a, cos a]]·(u − c): counter-clockwise as displayed, because
    the image y axis points down. This function returns the same 2x2 block in 3D:

        rotation_z(a) = [[cos a, sin a, 0], [−sin a, cos a, 0], [0, 0, 1]]

    (a right-handed rotation by −a about +z). Contract used by the 6D augmentation: if the image
    is warped with ``cv2.getRotationMatrix2D((p_x, p_y), angle, 1)``, the pose
    R' = rotation_z(angle)·R, t' = rotation_z(angle)·t projects onto the warped image. This is
    exact when f_x = f_y; otherwise the pixel error grows with (f_y − f_x)/f.

    Args:
        angle_degrees (float): the angle passed to ``cv2.getRotationMatrix2D``, degrees.

    Returns:
        np.ndarray: (3, 3) float64.
    """
    angle = np.deg2rad(float(angle_degrees))
    cos, sin = np.cos(angle), np.sin(angle)
    return np.array([[cos, sin, 0.0], [-sin, cos, 0.0], [0.0, 0.0, 1.0]])


def check_rotation_matrix(R, name="rotation", atol=1e-4):
    """Raises unless R is a rotation (orthonormal, det +1, finite).

    Args:
        R (np.ndarray): (3, 3) or (..., 3, 3).
        name (str): argument name to put in the message, e.g. ``"R_est"``.
        atol (float): tolerance on RᵀR − I and on det R − 1.

    Returns:
        np.ndarray: R as float64.

    Raises:
        InvalidRotationError: with ``name`` in the message.
    """
    matrices = np.asarray(R, dtype=np.float64)
    if matrices.ndim < 2 or matrices.shape[-2:] != (3, 3):
        raise InvalidRotationError(f"{name}: expected a (3, 3) rotation matrix, got shape {matrices.shape}")
    if not np.all(np.isfinite(matrices)):
        raise InvalidRotationError(f"{name}: rotation matrix contains NaN or inf")
    gram_error = np.abs(np.swapaxes(matrices, -1, -2) @ matrices - np.eye(3)).max()
    if gram_error > atol:
        raise InvalidRotationError(f"{name}: not orthonormal (max |RᵀR − I| = {gram_error:.3g} > {atol})")
    determinant = np.linalg.det(matrices)
    if np.any(np.abs(determinant - 1.0) > atol):
        raise InvalidRotationError(f"{name}: determinant {np.min(determinant):.6g} is not +1 (a reflection?)")
    return matrices
