"""eval/bop/metrics.py against hand-worked numbers: MSSD, MSPD, symmetries, VSD, greedy matching."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from eval.bop import metrics as bop_metrics

# A box centred on its origin: half sizes 30, 20, 10 mm, so that a turn of 180° about z maps it
# onto itself and the vertex farthest from the z axis is sqrt(30² + 20²) away.
BOX = np.array([[x, y, z] for x in (-30.0, 30.0) for y in (-20.0, 20.0) for z in (-10.0, 10.0)])
CAMERA = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def _turn_z(degrees):
    return Rotation.from_euler("z", degrees, degrees=True).as_matrix()


def _four_by_four(rotation):
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    return matrix.reshape(-1).tolist()


def test_mssd_of_a_translation_is_its_length():
    symmetries = bop_metrics.symmetry_transformations({})
    rotation = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()[None]
    shift = np.array([3.0, 4.0, 12.0])  # length 13
    errors = bop_metrics.mssd(rotation, np.array([[0, 0, 800.0]]) + shift, rotation, np.array([[0, 0, 800.0]]),
                              BOX, symmetries)  # fmt: skip
    assert errors.shape == (1, 1) and errors[0, 0] == pytest.approx(13.0)


def test_mssd_of_a_turn_is_the_chord_of_the_farthest_vertex():
    symmetries = bop_metrics.symmetry_transformations({})
    translation = np.array([[0.0, 0.0, 700.0]])
    errors = bop_metrics.mssd(_turn_z(60)[None], translation, np.eye(3)[None], translation, BOX, symmetries)
    # chord of 60° at radius r is 2 r sin(30°) = r
    assert errors[0, 0] == pytest.approx(np.hypot(30.0, 20.0))


def test_discrete_symmetry_makes_the_turned_box_exact():
    turn = _turn_z(180)
    translation = np.array([[10.0, -5.0, 900.0]])
    plain = bop_metrics.symmetry_transformations({})
    symmetric = bop_metrics.symmetry_transformations({"symmetries_discrete": [_four_by_four(turn)]})
    assert len(symmetric[0]) == 2
    estimate = (turn[None], translation)
    assert bop_metrics.mssd(*estimate, np.eye(3)[None], translation, BOX, plain)[0, 0] == pytest.approx(
        2 * np.hypot(30.0, 20.0))  # fmt: skip
    assert bop_metrics.mssd(*estimate, np.eye(3)[None], translation, BOX, symmetric)[0, 0] == pytest.approx(0, abs=1e-9)
    assert bop_metrics.mspd(*estimate, np.eye(3)[None], translation, CAMERA, BOX, symmetric)[0, 0] == pytest.approx(
        0, abs=1e-9)  # fmt: skip


def test_continuous_symmetry_is_discretised_as_bop_toolkit():
    info = {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
    rotations, translations = bop_metrics.symmetry_transformations(info)
    assert len(rotations) == int(np.ceil(np.pi / 0.01)) == 315
    assert np.allclose(rotations[0], np.eye(3)) and np.allclose(translations, 0)
    both = bop_metrics.symmetry_transformations(dict(info, symmetries_discrete=[_four_by_four(_turn_z(180))]))
    assert len(both[0]) == 630
    # Any turn about the axis lands within half a step (π / 315) of a discretised one.
    translation = np.array([[0.0, 0.0, 600.0]])
    error = bop_metrics.mssd(_turn_z(37)[None], translation, np.eye(3)[None], translation, BOX, (rotations, translations))
    assert error[0, 0] <= 2 * np.hypot(30, 20) * np.sin(np.pi / 315 / 2) + 1e-9


def test_continuous_symmetry_about_an_offset_axis():
    offset = np.array([5.0, 0.0, 0.0])
    rotations, translations = bop_metrics.symmetry_transformations(
        {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": offset.tolist()}]}
    )
    # Every transformation keeps the axis point where it is.
    assert np.allclose(np.einsum("sij,j->si", rotations, offset) + translations, offset)


def test_mspd_of_a_sideways_shift_of_a_fronto_parallel_plane():
    plane = np.array([[x, y, 0.0] for x in (-40.0, 40.0) for y in (-40.0, 40.0)])
    symmetries = bop_metrics.symmetry_transformations({})
    gt = np.array([[0.0, 0.0, 1000.0]])
    errors = bop_metrics.mspd(np.eye(3)[None], gt + [14.0, 0, 0], np.eye(3)[None], gt, CAMERA, plane, symmetries)
    assert errors[0, 0] == pytest.approx(500.0 * 14.0 / 1000.0)  # fx · Δx / z = 7 px


def test_vsd_hand_worked_pixels():
    # Four pixels. 0: both renders on the scene surface; 1: the estimate 10 mm behind it (visible
    # within δ = 15 mm, off by 0.1 of the diameter); 2: only the estimate, no scene depth (visible,
    # bop19 mode); 3: nothing.
    test = np.array([[100.0, 100.0, 0.0, 0.0]])
    gt = np.array([[100.0, 100.0, 0.0, 0.0]])
    est = np.array([[100.0, 110.0, 100.0, 0.0]])
    errors = bop_metrics.vsd(test, gt, est, diameter=100.0, taus=np.array([0.05, 0.2]), delta=15.0)
    # union 3 pixels, intersection 2 (pixel 2 is the complement); pixel 1 misaligned only at τ 0.05
    assert errors == pytest.approx([(1 + 1) / 3, (0 + 1) / 3])


def test_vsd_occluded_ground_truth_and_estimate_inherits_its_visibility():
    # The scene has an occluder 50 mm in front on pixel 1: the ground truth is hidden there; on
    # pixel 0 the estimate is 30 mm behind the scene (hidden by itself) but visible because the
    # ground truth is (Eq. 14 of Hodaň et al. 2016).
    test = np.array([[100.0, 50.0]])
    gt = np.array([[100.0, 100.0]])
    est = np.array([[130.0, 100.0]])
    visible_gt, visible_est = bop_metrics.visibility_masks(test, gt, est, delta=15.0)
    assert visible_gt.tolist() == [[True, False]] and visible_est.tolist() == [[True, False]]
    assert bop_metrics.vsd(test, gt, est, 100.0, taus=np.array([0.2, 0.5]))[0] == pytest.approx(1.0)  # 0.3 >= 0.2
    assert bop_metrics.vsd(test, gt, est, 100.0, taus=np.array([0.2, 0.5]))[1] == pytest.approx(0.0)


def test_vsd_of_empty_renders_is_one():
    empty = np.zeros((2, 2))
    assert bop_metrics.vsd(empty, empty, empty, 50.0).tolist() == [1.0] * 10


def test_distance_image_on_the_optical_axis_and_off_it():
    depth = np.full((480, 640), 1000.0)
    distance = bop_metrics.distance_image(depth, CAMERA)
    assert distance[240, 320] == pytest.approx(1000.0)
    assert distance[240, 500] == pytest.approx(1000.0 * np.sqrt(1 + (180 / 500) ** 2))
    crop = bop_metrics.distance_image(depth[200:210, 500:510], CAMERA, offset=(500, 200))
    assert np.allclose(crop, distance[200:210, 500:510])


def test_greedy_matching_by_score_order():
    # Estimates in score order. Below 0.8 estimate 0 matches nothing, so estimate 1 takes ground
    # truth 0 (0.5). From 1 on, estimate 0 takes ground truth 0 first (its smallest error), leaving
    # estimate 1 only ground truth 1 at error 3.
    errors = np.array([[1.0, 2.0], [0.5, 3.0]])
    counts = bop_metrics.match_counts(errors, np.array([0.8, 2.5, 3.5]), valid=np.array([True, True]))
    assert counts.tolist() == [1, 1, 2]
    # A threshold is strict: an error equal to it is not correct.
    assert bop_metrics.match_counts(np.array([[2.0]]), np.array([2.0]), np.array([True])).tolist() == [0]


def test_matching_skips_invalid_ground_truth_and_handles_an_extra_axis():
    errors = np.array([[[0.1, 0.9], [0.2, 0.2]]])  # one estimate, two ground truths, two τ
    counts = bop_metrics.match_counts(errors, np.array([0.15, 0.5]), valid=np.array([False, True]))
    # Only ground truth 1 may be matched: τ0 error 0.2, τ1 error 0.2.
    assert counts.tolist() == [[0, 1], [0, 1]]


def _reference_errors(rotation_est, translation_est, rotation_gt, translation_gt, points, symmetries, camera=None):
    """MSSD (or MSPD with ``camera``) as written in the BOP19 definition: one symmetry at a time,
    the symmetric ground truth R_gt S_R, R_gt S_t + t_gt, plain loops."""
    def camera_points(rotation, translation):
        moved = points @ rotation.T + translation
        if camera is None:
            return moved
        projected = moved @ camera.T
        return projected[:, :2] / projected[:, 2:]

    estimated = camera_points(rotation_est, translation_est)
    errors = []
    for symmetry_rotation, symmetry_translation in zip(*symmetries):
        ground_truth = camera_points(rotation_gt @ symmetry_rotation, rotation_gt @ symmetry_translation + translation_gt)
        errors.append(max(np.linalg.norm(a - b) for a, b in zip(estimated, ground_truth)))
    return min(errors)


def test_mssd_and_mspd_agree_with_the_definition_on_random_poses():
    rng = np.random.default_rng(4)
    points = rng.uniform(-40, 40, size=(60, 3))
    info = {"symmetries_discrete": [_four_by_four(_turn_z(180))],
            "symmetries_continuous": [{"axis": [0, 1, 0], "offset": [2.0, 0.0, -3.0]}]}  # fmt: skip
    symmetries = bop_metrics.symmetry_transformations(info, max_step=0.3)  # 11 turns, 22 in all
    rotations_est = Rotation.random(3, random_state=1).as_matrix()
    rotations_gt = Rotation.random(2, random_state=2).as_matrix()
    translations_est = rng.normal(0, 20, (3, 3)) + [0, 0, 800]
    translations_gt = rng.normal(0, 20, (2, 3)) + [0, 0, 800]
    mssd = bop_metrics.mssd(rotations_est, translations_est, rotations_gt, translations_gt, points, symmetries)
    mspd = bop_metrics.mspd(rotations_est, translations_est, rotations_gt, translations_gt, CAMERA, points, symmetries)
    for e in range(3):
        for g in range(2):
            pose = (rotations_est[e], translations_est[e], rotations_gt[g], translations_gt[g], points, symmetries)
            assert mssd[e, g] == pytest.approx(_reference_errors(*pose))
            assert mspd[e, g] == pytest.approx(_reference_errors(*pose, camera=CAMERA))
