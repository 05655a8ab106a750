"""core/geometry.py (and its graph twins in losses and layers) against OpenCV (Rodrigues, projectPoints, warpAffine maths) and hand-computed values."""
import cv2
import numpy as np
import pytest

from core.geometry import (
    CUBOID_EDGES,
    InvalidRotationError,
    axis_angle_to_matrix,
    check_rotation_matrix,
    cuboid_corners,
    matrix_to_axis_angle,
    project_points,
    recover_translation,
    rotation_z,
)
from layers import recover_translation_ops
from losses import axis_angle_to_matrix_ops

SPECIAL_ANGLES = [0.0, 1e-8, np.pi - 1e-6]
K_LINEMOD = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


def _random_unit_vectors(count, seed):
    vectors = np.random.default_rng(seed).normal(size=(count, 3))
    return vectors / np.linalg.norm(vectors, axis=1, keepdims=True)


def _test_vectors():
    """Random rotations plus the special angles 0, 1e-8 and π − 1e-6 about random axes."""
    rng = np.random.default_rng(0)
    random = _random_unit_vectors(50, seed=1) * rng.uniform(0.0, np.pi, size=(50, 1))
    special = _random_unit_vectors(len(SPECIAL_ANGLES) * 3, seed=2) * np.repeat(SPECIAL_ANGLES, 3)[:, None]
    return np.concatenate([random, special])


def _relative_error(actual, expected):
    return np.linalg.norm(actual - expected) / max(np.linalg.norm(expected), 1.0)


def test_axis_angle_to_matrix_matches_cv2_rodrigues():
    for rvec in _test_vectors():
        expected, _ = cv2.Rodrigues(rvec)
        assert _relative_error(axis_angle_to_matrix(rvec), expected) < 1e-6, rvec


def test_matrix_to_axis_angle_matches_cv2_rodrigues():
    for rvec in _test_vectors():
        matrix, _ = cv2.Rodrigues(rvec)
        recovered = matrix_to_axis_angle(matrix)
        cv2_vector = cv2.Rodrigues(matrix)[0].ravel()
        angle = np.linalg.norm(rvec)
        if np.sin(angle) > 1e-5:
            assert np.linalg.norm(recovered - cv2_vector) / angle < 1e-6, rvec
        # Where sin θ < 1e-5 OpenCV rounds tiny angles to 0 and may return −axis near π, so
        # compare the rotations it rebuilds instead, and the vector with the one we started from.
        assert _relative_error(cv2.Rodrigues(recovered)[0], matrix) < 1e-6, rvec
        assert np.linalg.norm(recovered - rvec) <= 1e-6 * max(angle, 1e-300) + 1e-300, rvec


def test_matrix_to_axis_angle_at_exactly_pi():
    for axis in _random_unit_vectors(5, seed=4):
        matrix = 2.0 * np.outer(axis, axis) - np.eye(3)  # rotation by π about axis
        recovered = matrix_to_axis_angle(matrix)
        assert np.linalg.norm(recovered) == pytest.approx(np.pi, rel=1e-12)
        assert min(np.linalg.norm(recovered - np.pi * axis), np.linalg.norm(recovered + np.pi * axis)) < 1e-9


def test_batched_equals_loop_of_singles():
    vectors = _test_vectors()
    matrices = axis_angle_to_matrix(vectors)
    assert matrices.shape == (len(vectors), 3, 3)
    np.testing.assert_array_equal(matrices, np.stack([axis_angle_to_matrix(v) for v in vectors]))
    recovered = matrix_to_axis_angle(matrices)
    assert recovered.shape == vectors.shape
    np.testing.assert_array_equal(recovered, np.stack([matrix_to_axis_angle(m) for m in matrices]))


def test_ops_twin_matches_numpy_with_leading_axes():
    vectors = np.concatenate([_test_vectors(), [[np.pi, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    ops_matrices = np.asarray(axis_angle_to_matrix_ops(vectors.reshape(-1, 1, 3).astype(np.float32)))
    assert ops_matrices.shape == (len(vectors), 1, 3, 3) and ops_matrices.dtype == np.float32
    np.testing.assert_allclose(ops_matrices[:, 0], axis_angle_to_matrix(vectors), atol=1e-5)


def test_ops_gradient_is_finite_and_correct_at_zero_and_pi():
    import tensorflow as tf

    vectors = tf.Variable([[0.0, 0.0, 0.0], [np.pi, 0.0, 0.0], [0.0, np.pi, 0.0], [1.0, 2.0, -2.0]])
    with tf.GradientTape() as tape:
        matrices = axis_angle_to_matrix_ops(vectors)
        # R[2, 1] - R[1, 2]: its gradient at r = 0 is (2, 0, 0), since R ≈ I + [r]x there.
        antisymmetric_x = matrices[:, 2, 1] - matrices[:, 1, 2]
    gradient = tape.gradient(antisymmetric_x, vectors).numpy()
    assert np.all(np.isfinite(gradient))
    np.testing.assert_allclose(gradient[0], [2.0, 0.0, 0.0], atol=1e-6)
    # At |r| = π about x: R[2,1]-R[1,2] = 2 sin θ, so d/dθ = 2 cos π = -2.
    np.testing.assert_allclose(gradient[1], [-2.0, 0.0, 0.0], atol=1e-5)
    with tf.GradientTape() as tape:
        total = tf.reduce_sum(axis_angle_to_matrix_ops(vectors) ** 2)
    assert np.all(np.isfinite(tape.gradient(total, vectors).numpy()))


def test_project_points_matches_cv2():
    rng = np.random.default_rng(7)
    points = rng.uniform(-60.0, 60.0, size=(40, 3))
    rvec = np.array([0.3, -1.2, 2.0])
    tvec = np.array([40.0, -25.0, 900.0])
    expected = cv2.projectPoints(points, rvec, tvec, K_LINEMOD, None)[0].reshape(-1, 2)
    actual = project_points(points, axis_angle_to_matrix(rvec), tvec, K_LINEMOD)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=1e-9)


def test_recover_translation_hand_computed():
    K = np.array([[500.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])
    # t_x = (420 - 320) * 1000 / 500 = 200; t_y = (140 - 240) * 1000 / 400 = -250.
    np.testing.assert_allclose(recover_translation([420.0, 140.0], 1000.0, K), [200.0, -250.0, 1000.0])
    batch = recover_translation([[420.0, 140.0], [320.0, 240.0]], [1000.0, 2.0], K)
    np.testing.assert_allclose(batch, [[200.0, -250.0, 1000.0], [0.0, 0.0, 2.0]])
    ops_batch = recover_translation_ops(
        np.array([[420.0, 140.0], [320.0, 240.0]], np.float32), np.array([1000.0, 2.0], np.float32),
        500.0, 400.0, 320.0, 240.0,
    )  # fmt: skip
    np.testing.assert_allclose(np.asarray(ops_batch), batch, rtol=1e-6)


def test_recover_translation_inverts_projection():
    translations = np.random.default_rng(8).uniform([-200, -150, 400], [200, 150, 1500], size=(10, 3))
    centres = np.stack([project_points(np.zeros((1, 3)), np.eye(3), t, K_LINEMOD)[0] for t in translations])
    np.testing.assert_allclose(recover_translation(centres, translations[:, 2], K_LINEMOD), translations, rtol=1e-12)
    K = K_LINEMOD
    ops_result = recover_translation_ops(
        centres[None], translations[None, :, 2], K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    )  # fmt: skip
    np.testing.assert_allclose(np.asarray(ops_result)[0], translations, rtol=1e-10)


@pytest.mark.parametrize("angle", [0.0, 30.0, -75.0, 180.0, 123.4])
def test_rotation_z_matches_cv2_image_rotation(angle):
    """The 6D augmentation contract: rotating the image with cv2.getRotationMatrix2D about the
    principal point equals the pose R' = rotation_z(angle)·R, t' = rotation_z(angle)·t."""
    K = np.array([[572.4, 0.0, 325.26], [0.0, 572.4, 242.05], [0.0, 0.0, 1.0]])  # f_x = f_y: exact
    rng = np.random.default_rng(9)
    points = rng.uniform(-50.0, 50.0, size=(30, 3))
    rotation = axis_angle_to_matrix(rng.normal(size=3))
    translation = np.array([60.0, -40.0, 800.0])
    image_points = cv2.projectPoints(points, cv2.Rodrigues(rotation)[0], translation, K, None)[0].reshape(-1, 2)
    affine = cv2.getRotationMatrix2D((K[0, 2], K[1, 2]), angle, 1.0)
    warped = image_points @ affine[:, :2].T + affine[:, 2]
    rotation_about_z = rotation_z(angle)
    new_rotation = rotation_about_z @ rotation
    reprojected = cv2.projectPoints(points, cv2.Rodrigues(new_rotation)[0], rotation_about_z @ translation, K, None)
    # OpenCV stores the centre as float32, hence the 1e-3 px tolerance.
    np.testing.assert_allclose(reprojected[0].reshape(-1, 2), warped, rtol=0, atol=1e-3)
    check_rotation_matrix(new_rotation)


def test_rotation_z_hand_computed():
    np.testing.assert_allclose(rotation_z(90.0), [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(rotation_z(30.0) @ rotation_z(-30.0), np.eye(3), atol=1e-15)


def test_cuboid_corners_order_and_edges():
    info = {"min_x": -1.0, "min_y": -2.0, "min_z": -3.0, "size_x": 2.0, "size_y": 4.0, "size_z": 6.0}
    expected = [[-1, -2, -3], [1, -2, -3], [1, 2, -3], [-1, 2, -3], [-1, -2, 3], [1, -2, 3], [1, 2, 3], [-1, 2, 3]]
    corners = cuboid_corners(info)
    np.testing.assert_array_equal(corners, expected)
    assert len({tuple(sorted(edge)) for edge in CUBOID_EDGES}) == 12
    # Every edge joins corners that differ along exactly one axis, by that axis's size.
    for first, second in CUBOID_EDGES:
        difference = np.abs(corners[first] - corners[second])
        assert np.count_nonzero(difference) == 1 and difference.max() in (2.0, 4.0, 6.0)
    with pytest.raises(ValueError, match="size_z"):
        cuboid_corners({key: value for key, value in info.items() if key != "size_z"})


def test_check_rotation_matrix_rejects_bad_matrices():
    check_rotation_matrix(axis_angle_to_matrix([0.1, 0.2, 0.3]))
    with pytest.raises(InvalidRotationError, match="R_test.*orthonormal"):
        check_rotation_matrix(np.diag([1.0, 1.0, 1.1]), name="R_test")
    with pytest.raises(InvalidRotationError, match="R_test.*determinant"):
        check_rotation_matrix(np.diag([1.0, 1.0, -1.0]), name="R_test")
    with pytest.raises(InvalidRotationError, match="R_test.*NaN"):
        check_rotation_matrix(np.full((3, 3), np.nan), name="R_test")
    with pytest.raises(InvalidRotationError, match="R_test.*shape"):
        check_rotation_matrix(np.eye(4), name="R_test")
