"""runtime.detections: the detection filter and the one matcher against hand-worked numbers, and the two
export parity checks (f32: the same detections within 1e-3; bf16/int8: the same confident ones)."""
import numpy as np
import pytest

from runtime.detections import (
    ParityError,
    apply_score_threshold,
    compare_outputs,
    detection_drift,
    kept_detections,
    match_detections,
)


def _outputs(boxes, scores, labels, translations):
    count = len(labels)
    return {"boxes": np.asarray(boxes, np.float32)[None], "scores": np.asarray(scores, np.float32)[None],
            "labels": np.asarray(labels, np.int32)[None], "rotations": np.zeros((1, count, 3), np.float32),
            "translations": np.asarray(translations, np.float32)[None]}  # fmt: skip


def test_kept_detections_and_apply_score_threshold_agree():
    outputs = _outputs([[0, 0, 1, 1], [1, 1, 2, 2], [2, 2, 3, 3]], [0.9, 0.4, -1.0], [1, 0, -1],
                       [[0, 0, 500], [1, 1, 600], [0, 0, 0]])  # fmt: skip
    kept = kept_detections(outputs)
    assert kept["labels"].tolist() == [1, 0] and kept["translations"].shape == (2, 3)
    above = kept_detections(outputs, score_threshold=0.5)
    assert above["labels"].tolist() == [1] and above["scores"].tolist() == pytest.approx([0.9])
    raised = apply_score_threshold(outputs, 0.5)
    assert raised["labels"].tolist() == [[1, -1, -1]] and raised["scores"].tolist() == [[pytest.approx(0.9), -1, -1]]
    assert raised["translations"][0, 1].tolist() == [0, 0, 0] and raised["labels"].dtype == np.int32
    for name, value in kept_detections(raised).items():  # the padded batch keeps the same detections
        np.testing.assert_array_equal(value, above[name])


def test_match_detections_prefers_overlap_then_distance_and_can_share_a_target():
    source = {"labels": np.array([0, 0, 1]), "boxes": np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60]], float)}
    target = {"labels": np.array([0, 1, 0]), "boxes": np.array([[100, 0, 110, 10], [50, 50, 60, 61], [1, 0, 11, 10]], float)}
    # Row 0 overlaps target 2 (IoU 9/11); one to one, row 1 then has only the disjoint target 0 left,
    # which a minimum overlap refuses.
    assert match_detections(source, target) == ([(0, 2), (1, 0), (2, 1)], [])
    assert match_detections(source, target, min_iou=0.5) == ([(0, 2), (2, 1)], [1])
    assert match_detections(source, target, min_iou=0.5, one_to_one=False) == ([(0, 2), (1, 2), (2, 1)], [])
    # Nothing overlaps: the nearest box of the label wins.
    far = {"labels": np.array([0, 0]), "boxes": np.array([[300, 0, 310, 10], [30, 0, 40, 10]], float)}
    assert match_detections({"labels": np.array([0]), "boxes": np.array([[0, 0, 10, 10]], float)}, far) == ([(0, 1)], [])


def test_match_detections_breaks_ties_by_box_centre_and_refuses_non_finite_boxes():
    box = {"labels": np.array([0]), "boxes": np.array([[0, 0, 10, 10]], float)}
    # Neither target overlaps the box (centre (5, 5)). Target 0's centre (5, 13) is 8 away, target
    # 1's (16, 5) 11 away; by summed corner distance target 1 would be nearer (22 against 76).
    disjoint = {"labels": np.array([0, 0]), "boxes": np.array([[-30, 11, 40, 15], [11, 0, 21, 10]], float)}
    assert match_detections(box, disjoint) == ([(0, 0)], [])
    # A box of a diverged model overlaps nothing, even where any overlap is accepted.
    broken = {"labels": np.array([0]), "boxes": np.array([[np.nan, 0, 10, 10]])}
    assert match_detections(broken, disjoint) == ([], [0])
    # Float32 boxes (an export's) pair as float64 ones do; labels must agree.
    assert match_detections({**box, "boxes": box["boxes"].astype(np.float32)}, disjoint) == ([(0, 0)], [])
    assert match_detections({**box, "labels": np.array([1])}, disjoint) == ([], [0])


def test_compare_outputs_rejects_differences():
    rng = np.random.default_rng(0)
    reference = {
        "boxes": rng.uniform(0, 100, (1, 5, 4)), "scores": np.array([[0.9, 0.8, 0.7, -1, -1]]),
        "labels": np.array([[0, 2, 1, -1, -1]]), "rotations": rng.normal(size=(1, 5, 3)),
        "translations": rng.normal(size=(1, 5, 3)) * 100 + [0, 0, 1000],
    }  # fmt: skip
    swapped = {name: value.copy() for name, value in reference.items()}
    for value in swapped.values():  # swapping two kept detections is still the same set
        value[0, [0, 1]] = value[0, [1, 0]]
    assert compare_outputs(reference, swapped)["detections"] == 3
    shifted = {name: value.copy() for name, value in reference.items()}
    shifted["translations"][0, 1, 2] *= 1.01  # 1 % of the depth: far above 1e-3 of the largest value
    with pytest.raises(ParityError, match="translations"):
        compare_outputs(reference, shifted)
    fewer = {name: value.copy() for name, value in reference.items()}
    fewer["labels"][0, 2] = -1
    with pytest.raises(ParityError, match="keeps 3 detections, the export 2"):
        compare_outputs(reference, fewer)
    relabelled = {name: value.copy() for name, value in reference.items()}
    relabelled["labels"][0, 1] = 0
    with pytest.raises(ParityError, match="detection of label 2 .* has no match"):
        compare_outputs(reference, relabelled)


def test_compare_outputs_leaves_out_scores_at_the_threshold():
    reference = _outputs([[0, 0, 10, 10], [20, 20, 30, 30]], [0.9, 0.500001], [0, 1], [[0, 0, 500], [0, 0, 600]])
    candidate = _outputs([[0, 0, 10, 10], [20, 20, 30, 30]], [0.9, 0.499999], [0, -1], [[0, 0, 500], [0, 0, 0]])
    assert compare_outputs(reference, candidate, score_threshold=0.5)["detections"] == 1
    with pytest.raises(ParityError, match="keeps 2 detections, the export 1"):
        compare_outputs(reference, candidate)


def test_detection_drift_reports_the_drift_and_refuses_lost_detections():
    reference = _outputs([[10, 10, 50, 50], [60, 60, 90, 90], [0, 0, 1, 1]], [0.9, 0.52, -1], [0, 1, -1],
                         [[0, 0, 500], [10, 10, 700], [0, 0, 0]])  # fmt: skip
    # Depth drifts by 7 of 700; the 0.52 detection (within the margin above 0.5) falls below the threshold.
    candidate = _outputs([[11, 10, 50, 51], [60, 60, 90, 90], [0, 0, 1, 1]], [0.88, 0.49, -1], [0, 1, -1],
                         [[0, 0, 507], [10, 10, 700], [0, 0, 0]])  # fmt: skip
    report = detection_drift(reference, candidate, score_threshold=0.5)
    assert report["detections"] == 1
    assert report["max_absolute_error"]["translations"] == pytest.approx(7.0)
    assert report["max_relative_error"]["translations"] == pytest.approx(7.0 / 500.0)
    lost = _outputs([[10, 10, 50, 50]], [0.4], [0], [[0, 0, 500]])
    with pytest.raises(ParityError, match="no match in the export"):
        detection_drift(reference, lost, score_threshold=0.5)
    relabelled = _outputs([[10, 10, 50, 50]], [0.9], [1], [[0, 0, 500]])
    with pytest.raises(ParityError, match="no match"):
        detection_drift(reference, relabelled, score_threshold=0.5)
