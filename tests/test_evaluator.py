"""eval/evaluator.py: matching and scoring, checked against hand-built poses and cv2."""
import cv2
import numpy as np
import pytest

from eval import evaluator

DIAMETER = 100.0
K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def _cube_points():
    """Corners and edge midpoints of a 100 mm-diagonal-ish box; closed under Rz(180°)."""
    grid = np.array(np.meshgrid([-30.0, 0.0, 30.0], [-30.0, 0.0, 30.0], [-20.0, 20.0])).reshape(3, -1).T
    return grid


def _objects(symmetric=False):
    points = _cube_points()
    diameter = float(np.max(np.linalg.norm(points[:, None] - points[None], axis=-1)))
    return {
        0: evaluator.ObjectInfo("ape", points, diameter, False, 1),
        1: evaluator.ObjectInfo("eggbox", points, diameter, symmetric, 10),
    }


def _project_box(points, rvec, tvec):
    projected, _ = cv2.projectPoints(points, rvec, tvec, K, None)
    projected = projected.reshape(-1, 2)
    return np.concatenate([projected.min(axis=0), projected.max(axis=0)])


def _scene(num_images=4, seed=0):
    """Ground truth with both objects in every image, at random plausible poses."""
    rng = np.random.default_rng(seed)
    points = _cube_points()
    truths = []
    for _ in range(num_images):
        rotations = rng.uniform(-1.0, 1.0, size=(2, 3))
        translations = np.stack([[-80.0, 10.0, 900.0], [90.0, -20.0, 1000.0]]) + rng.uniform(-20, 20, size=(2, 3))
        boxes = np.stack([_project_box(points, r, t) for r, t in zip(rotations, translations)])
        truths.append({
            "labels": np.array([0, 1]), "bboxes": boxes, "rotations": rotations,
            "translations": translations, "camera_matrix": K,
        })  # fmt: skip
    return truths


def _as_predictions(truths, translation_offset=(0.0, 0.0, 0.0), padding=3):
    """Ground truth turned into prediction records, with label -1 padding rows appended."""
    predictions = []
    for truth in truths:
        count = len(truth["labels"])
        predictions.append({
            "boxes": np.concatenate([truth["bboxes"], np.zeros((padding, 4))]),
            "scores": np.concatenate([np.full(count, 0.9), np.zeros(padding)]),
            "labels": np.concatenate([truth["labels"], np.full(padding, -1)]),
            "rotations": np.concatenate([truth["rotations"], np.zeros((padding, 3))]),
            "translations": np.concatenate([truth["translations"] + np.asarray(translation_offset), np.zeros((padding, 3))]),
        })  # fmt: skip
    return predictions


def test_ground_truth_as_prediction_scores_perfectly():
    truths = _scene()
    results = evaluator.evaluate_predictions(_as_predictions(truths), truths, _objects())
    for summary in list(results["per_object"].values()) + [results["average"]]:
        for key in evaluator.ACCURACY_KEYS:
            assert summary[key] == 1.0, key
        for key in evaluator.ERROR_KEYS:
            assert summary[key] == pytest.approx(0.0, abs=1e-6), key
        assert summary[evaluator.NUM_DETECTED_KEY] == summary[evaluator.NUM_INSTANCES_KEY]
    assert results["per_object"][0][evaluator.AP_KEY] == pytest.approx(1.0)
    assert results["average"][evaluator.MEAN_AP_KEY] == pytest.approx(1.0)


def test_shift_of_a_fifth_of_the_diameter_fails_add():
    objects = _objects()
    diameter = objects[0].diameter
    truths = _scene()
    shift = np.array([0.2 * diameter, 0.0, 0.0])
    results = evaluator.evaluate_predictions(_as_predictions(truths, shift), truths, objects)
    for label in (0, 1):
        summary = results["per_object"][label]
        assert summary[evaluator.ADD_KEY] == 0.0
        assert summary[evaluator.MIXED_ADD_KEY] == 0.0
        # A pure translation moves every model point by the same vector: ADD = |shift| exactly.
        assert summary[evaluator.ADD_DISTANCE_MEAN_KEY] == pytest.approx(0.2 * diameter)
        assert summary[evaluator.TRANSLATION_MEAN_KEY] == pytest.approx(0.2 * diameter)
        assert summary[evaluator.ROTATION_MEAN_KEY] == pytest.approx(0.0, abs=1e-6)
        # 0.2 * diameter (~17 mm) is inside 5 cm, and the rotation is exact.
        assert summary[evaluator.CM_DEGREE_KEY] == 1.0


def test_small_shift_passes_add_and_proj2d_matches_cv2():
    objects = _objects()
    truths = _scene(num_images=3, seed=1)
    shift = np.array([0.0, 0.0, 0.05 * objects[0].diameter])
    results = evaluator.evaluate_predictions(_as_predictions(truths, shift), truths, objects)
    assert results["per_object"][0][evaluator.ADD_KEY] == 1.0
    expected = []
    for truth in truths:
        rvec, tvec = truth["rotations"][0], truth["translations"][0]
        gt_pixels, _ = cv2.projectPoints(objects[0].points, rvec, tvec, K, None)
        est_pixels, _ = cv2.projectPoints(objects[0].points, rvec, tvec + shift, K, None)
        expected.append(np.linalg.norm(gt_pixels - est_pixels, axis=-1).mean() < 5.0)
    assert results["per_object"][0][evaluator.PROJ2D_KEY] == pytest.approx(np.mean(expected))


def test_missed_detection_counts_as_failure():
    truths = _scene(num_images=4)
    predictions = _as_predictions(truths)
    predictions[2]["labels"][0] = -1  # the object-0 detection of image 2 disappears
    results = evaluator.evaluate_predictions(predictions, truths, _objects())
    summary = results["per_object"][0]
    assert summary[evaluator.NUM_DETECTED_KEY] == 3
    for key in evaluator.ACCURACY_KEYS:
        assert summary[key] == pytest.approx(3 / 4), key
    assert results["per_object"][1][evaluator.ADD_KEY] == 1.0
    # Errors are averaged over the 3 matched instances, which are exact.
    assert summary[evaluator.TRANSLATION_MEAN_KEY] == pytest.approx(0.0, abs=1e-9)
    assert np.isinf(results["distances"][0]["add"][2])


def test_highest_score_detection_is_the_one_scored():
    truths = _scene(num_images=1)
    prediction = _as_predictions(truths, padding=0)[0]
    wrong = {key: value.copy() for key, value in prediction.items()}
    wrong["translations"][0] += 500.0
    wrong["scores"][0] = 0.95  # the wrong pose of object 0 now outranks the right one
    merged = {key: np.concatenate([prediction[key], wrong[key][:1]]) for key in prediction}
    results = evaluator.evaluate_predictions([merged], truths, _objects())
    assert results["per_object"][0][evaluator.ADD_KEY] == 0.0
    merged["scores"][-1] = 0.5
    results = evaluator.evaluate_predictions([merged], truths, _objects())
    assert results["per_object"][0][evaluator.ADD_KEY] == 1.0


def test_symmetric_object_uses_adds():
    objects = _objects(symmetric=True)
    truths = _scene(num_images=2)
    predictions = _as_predictions(truths)
    for prediction, truth in zip(predictions, truths):
        # Rotating object 1 by 180° about its own z axis maps its point set onto itself.
        gt_rotation, _ = cv2.Rodrigues(truth["rotations"][1])
        flipped, _ = cv2.Rodrigues(gt_rotation @ np.diag([-1.0, -1.0, 1.0]))
        prediction["rotations"][1] = flipped.ravel()
    summary = evaluator.evaluate_predictions(predictions, truths, objects)["per_object"][1]
    assert summary[evaluator.ADD_KEY] == 0.0
    assert summary[evaluator.ADDS_KEY] == 1.0
    assert summary[evaluator.MIXED_ADD_KEY] == 1.0
    assert summary[evaluator.ROTATION_MEAN_KEY] == pytest.approx(180.0, abs=1e-4)


def _two_instances_of_one_object(detection_boxes, detection_scores, depth_offsets):
    """Two instances of object 0 (boxes and depths by hand); detections differing only in depth."""
    truth = {
        "labels": np.array([0, 0]), "bboxes": np.array([[0.0, 0.0, 10.0, 10.0], [100.0, 100.0, 120.0, 120.0]]),
        "rotations": np.zeros((2, 3)), "translations": np.array([[0.0, 0.0, 1000.0], [0.0, 0.0, 2000.0]]),
        "camera_matrix": K,
    }  # fmt: skip
    count = len(detection_scores)
    prediction = {
        "boxes": np.asarray(detection_boxes, dtype=np.float64), "scores": np.asarray(detection_scores, dtype=np.float64),
        "labels": np.zeros(count, dtype=np.int64), "rotations": np.zeros((count, 3)),
        "translations": np.array([[0.0, 0.0, 1000.0 + offset] for offset in depth_offsets]),
    }  # fmt: skip
    errors, _, _ = evaluator.collect_instance_errors([prediction], [truth], _objects())
    return errors[0]


def test_multi_instance_matching_follows_score_then_box_overlap():
    # Listed lower score first: both overlap instance 0 (IoU 0.82 and 1); the better-scored exact
    # box (3 mm deeper) takes it, the other is left the disjoint instance 1 (1000 mm off, minus 7).
    errors = _two_instances_of_one_object([[1.0, 0.0, 11.0, 10.0], [0.0, 0.0, 10.0, 10.0]], [0.5, 0.9], [7.0, 3.0])
    np.testing.assert_allclose(errors["te"], [3.0, 993.0])
    assert errors["detected"].tolist() == [True, True]
    # One detection overlapping instance 1 only: instance 0 is a miss (inf errors).
    errors = _two_instances_of_one_object([[101.0, 99.0, 121.0, 119.0]], [0.9], [1000.0])
    assert errors["detected"].tolist() == [False, True] and errors["te"].tolist() == [np.inf, 0.0]
    # With no overlap at all the nearest box centre wins: (35, 35) is nearer (5, 5) than (110, 110).
    errors = _two_instances_of_one_object([[30.0, 30.0, 40.0, 40.0]], [0.5], [0.0])
    assert errors["detected"].tolist() == [True, False] and errors["te"].tolist() == [0.0, np.inf]


def test_non_finite_prediction_is_a_failure_not_a_crash():
    truths = _scene(num_images=2)
    predictions = _as_predictions(truths)
    predictions[0]["rotations"][0] = np.nan
    summary = evaluator.evaluate_predictions(predictions, truths, _objects())["per_object"][0]
    assert summary[evaluator.ADD_KEY] == 0.5


def test_accuracy_curve_counts_below_threshold():
    curve = evaluator.accuracy_curve(np.array([5.0, 15.0, np.inf]), 100.0, np.array([0.01, 0.1, 0.2]))
    np.testing.assert_allclose(curve, [0.0, 1 / 3, 2 / 3])
