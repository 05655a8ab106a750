"""eval/metrics.py against separately written NumPy formulas, SciPy, OpenCV and hand-computed cases."""
import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.geometry import InvalidRotationError, axis_angle_to_matrix, rotation_z
from eval import metrics

K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


@pytest.fixture
def points():
    return np.random.default_rng(0).uniform(-50.0, 50.0, size=(200, 3))


def _pose(seed):
    rng = np.random.default_rng(seed)
    return axis_angle_to_matrix(rng.normal(size=3)), rng.uniform([-100, -100, 500], [100, 100, 1200])


def test_identity_pose_gives_zero(points):
    R, t = _pose(1)
    assert metrics.add(R, t, R, t, points) == 0.0
    assert metrics.adds(R, t, R, t, points) == 0.0
    assert metrics.proj2d(R, t, R, t, points, K) == 0.0
    assert metrics.rotation_error(R, R) == pytest.approx(0.0, abs=1e-5)
    assert metrics.translation_error(t, t) == 0.0


def test_pure_translation_gives_add_equal_to_distance(points):
    R, t = _pose(2)
    offset = np.array([3.0, -4.0, 12.0])  # |offset| = 13
    assert metrics.add(R, t + offset, R, t, points) == pytest.approx(13.0, rel=1e-12)
    assert metrics.translation_error(t + offset, t) == pytest.approx(13.0, rel=1e-12)
    # ADD-S can only be smaller: each point's own counterpart is one candidate of the minimum.
    assert metrics.adds(R, t + offset, R, t, points) <= 13.0 + 1e-9


def test_symmetric_object_gives_small_adds_large_add():
    # 36 points on each of 5 circles around z: symmetric under rotations about z by 10 degrees.
    angles = np.deg2rad(np.arange(0, 360, 10))
    heights = np.linspace(-30.0, 30.0, 5)
    ring = np.stack([40.0 * np.cos(angles), 40.0 * np.sin(angles)], axis=1)
    cylinder = np.concatenate([np.c_[ring, np.full(len(ring), h)] for h in heights])
    R_gt, t_gt = _pose(3)
    R_est = R_gt @ rotation_z(90.0)  # 90° is 9 symmetry steps: the same shape
    assert metrics.adds(R_est, t_gt, R_gt, t_gt, cylinder) < 1e-9
    assert metrics.add(R_est, t_gt, R_gt, t_gt, cylinder) == pytest.approx(40.0 * np.sqrt(2.0), rel=1e-9)


def _brute_force_adds(R_est, t_est, R_gt, t_gt, points):
    est = np.einsum("ij,mj->mi", R_est, points) + t_est
    gt = np.einsum("ij,mj->mi", R_gt, points) + t_gt
    distances = np.sqrt(((gt[:, None, :] - est[None, :, :]) ** 2).sum(axis=-1))
    return distances.min(axis=1).mean()


def _brute_force_add(R_est, t_est, R_gt, t_gt, points):
    est = np.einsum("ij,mj->mi", R_est, points) + t_est
    gt = np.einsum("ij,mj->mi", R_gt, points) + t_gt
    return np.sqrt(((est - gt) ** 2).sum(axis=1)).mean()


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_add_and_adds_match_brute_force(points, seed):
    R_gt, t_gt = _pose(seed)
    R_est, t_est = _pose(seed + 100)
    assert metrics.adds(R_est, t_est, R_gt, t_gt, points) == pytest.approx(
        _brute_force_adds(R_est, t_est, R_gt, t_gt, points), rel=1e-10
    )
    assert metrics.add(R_est, t_est, R_gt, t_gt, points) == pytest.approx(
        _brute_force_add(R_est, t_est, R_gt, t_gt, points), rel=1e-10
    )
    small_change = axis_angle_to_matrix([0.05, -0.02, 0.03]) @ R_gt
    assert metrics.adds(small_change, t_gt + 2.0, R_gt, t_gt, points) == pytest.approx(
        _brute_force_adds(small_change, t_gt + 2.0, R_gt, t_gt, points), rel=1e-10
    )


def test_rotation_error_matches_scipy():
    for seed in range(10):
        R_gt, _ = _pose(seed)
        R_est, _ = _pose(seed + 50)
        expected = np.rad2deg(Rotation.from_matrix(R_est @ R_gt.T).magnitude())
        assert metrics.rotation_error(R_est, R_gt) == pytest.approx(expected, abs=1e-6)
    flipped = np.diag([1.0, -1.0, -1.0])  # 180° about x: the trace is exactly -1
    assert metrics.rotation_error(flipped, np.eye(3)) == pytest.approx(180.0)


def test_proj2d_matches_cv2(points):
    R_gt, t_gt = _pose(7)
    R_est, t_est = _pose(8)
    est = cv2.projectPoints(points, cv2.Rodrigues(R_est)[0], t_est, K, None)[0].reshape(-1, 2)
    gt = cv2.projectPoints(points, cv2.Rodrigues(R_gt)[0], t_gt, K, None)[0].reshape(-1, 2)
    expected = np.linalg.norm(est - gt, axis=1).mean()
    assert metrics.proj2d(R_est, t_est, R_gt, t_gt, points, K) == pytest.approx(expected, rel=1e-9)


def test_success_tests():
    np.testing.assert_array_equal(metrics.add_success([9.9, 10.0, 10.1], diameter=100.0), [True, False, False])
    assert metrics.add_success(19.0, diameter=100.0, threshold=0.2)
    np.testing.assert_array_equal(metrics.proj2d_success([4.99, 5.0]), [True, False])
    np.testing.assert_array_equal(
        metrics.cm_degree_success([4.0, 6.0, 4.0], [49.0, 10.0, 51.0]), [True, False, False]
    )
    assert metrics.cm_degree_success(4.0, 0.049, max_translation=0.05)


def test_voc_average_precision_hand_computed():
    # Ranked detections TP, FP, TP with 2 ground truths:
    # recall (0.5, 0.5, 1.0), precision (1, 1/2, 2/3); envelope (1, 2/3, 2/3);
    # AP = 0.5·1 + 0.5·(2/3) = 5/6.
    assert metrics.voc_average_precision([0.5, 0.5, 1.0], [1.0, 0.5, 2.0 / 3.0]) == pytest.approx(5.0 / 6.0)
    assert metrics.voc_average_precision([], []) == 0.0


def test_box_average_precision_hand_computed():
    ground_truths = [np.array([[0, 0, 10, 10], [20, 20, 30, 30]]), np.array([[0, 0, 10, 10]])]
    detections = [
        (np.array([[0, 0, 10, 10], [0, 0, 10, 10], [50, 50, 60, 60]]), np.array([0.9, 0.8, 0.7])),
        (np.array([[1, 0, 10, 10], [0, 0, 4, 4]]), np.array([0.6, 0.95])),
    ]
    # Ranked: 0.95 FP (IoU 0.16), 0.9 TP, 0.8 FP (duplicate), 0.7 FP, 0.6 TP (IoU 0.9); 3 gts.
    # recall (0, 1/3, 1/3, 1/3, 2/3), precision (0, 1/2, 1/3, 1/4, 2/5); envelope over the recall
    # steps at 1/3 and 2/3: 1/2 and 2/5. AP = (1/3)(1/2) + (1/3)(2/5) = 0.3.
    assert metrics.box_average_precision(detections, ground_truths) == pytest.approx(0.3)
    assert metrics.box_average_precision(detections, ground_truths, iou_threshold=0.95) == pytest.approx(1.0 / 6.0)
    perfect = [(gt, np.ones(len(gt))) for gt in ground_truths]
    assert metrics.box_average_precision(perfect, ground_truths) == pytest.approx(1.0)
    assert metrics.box_average_precision([(np.zeros((0, 4)), np.zeros(0))], [np.zeros((0, 4))]) == 0.0


@pytest.mark.parametrize("function", ["add", "adds", "proj2d"])
def test_non_orthonormal_rotation_names_the_argument(points, function):
    R, t = _pose(9)
    bad = R * 1.01
    args = (points, K) if function == "proj2d" else (points,)
    with pytest.raises(InvalidRotationError, match="R_est"):
        getattr(metrics, function)(bad, t, R, t, *args)
    with pytest.raises(InvalidRotationError, match="R_gt"):
        getattr(metrics, function)(R, t, bad, t, *args)
    with pytest.raises(InvalidRotationError, match="R_gt"):
        metrics.rotation_error(R, bad)
