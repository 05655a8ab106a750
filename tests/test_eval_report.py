"""eval/report.py: the paper's tables, the JSON of every number and the accuracy curve, on results
worked out by hand (two objects, one of them 30 mm off in one of two images)."""
import math

import numpy as np
import pytest

from eval import evaluator, report


def _perfect_results():
    objects = {
        0: evaluator.ObjectInfo("ape", np.eye(3) * 10.0, 20.0, False, 1),
        1: evaluator.ObjectInfo("glue", np.eye(3) * 10.0, 20.0, True, 12),
    }
    truths, predictions = [], []
    for shift in (0.0, 30.0):
        truth = {
            "labels": np.array([0, 1]), "bboxes": np.array([[10, 10, 50, 50], [60, 60, 90, 90]], float),
            "rotations": np.zeros((2, 3)), "translations": np.array([[0, 0, 500.0], [40, 0, 600.0]]),
            "camera_matrix": np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]),
        }  # fmt: skip
        truths.append(truth)
        prediction = {"boxes": truth["bboxes"], "scores": np.ones(2), "labels": truth["labels"],
                      "rotations": truth["rotations"], "translations": truth["translations"].copy()}
        prediction["translations"][0, 0] += shift  # object 0 wrong in the second image
        predictions.append(prediction)
    return evaluator.evaluate_predictions(predictions, truths, objects), objects


def test_tables_follow_the_paper_layout():
    results, objects = _perfect_results()
    table = report.paper_table(results, objects)
    header, _, row = table.splitlines()
    assert [c.strip() for c in header.split("|")] == ["Method", "ape", "glue*", "Average"]
    assert [c.strip() for c in row.split("|")] == ["ADD(-S) [%]", "50.00", "100.00", "75.00"]
    lines = report.metrics_table(results, objects).splitlines()
    assert lines[2].startswith("01 ape") and lines[3].startswith("12 glue*") and lines[4].startswith("Average")
    # Translation error of object 0: 0 and 30 mm -> 15 ± 15.
    assert "15.0 ±  15.0" in lines[2]


def test_accuracy_curve_plot_and_json_have_every_instance(tmp_path):
    results, objects = _perfect_results()
    data = report.results_to_json(results, objects, {})
    assert data["per_object"]["ape"]["per_instance_distances"]["add"] == [0.0, 30.0]
    report.save_plot(results, objects, tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 1000


def test_undefined_numbers_are_dashes_in_tables_and_null_in_json():
    results, objects = _perfect_results()
    results["per_object"][0][evaluator.ROTATION_MEAN_KEY] = float("nan")
    results["average"][evaluator.MIXED_ADD_KEY] = float("inf")
    assert report.paper_table(results, objects).splitlines()[2].split("|")[-1].strip() == "-"
    assert "      -      " in report.metrics_table(results, objects).splitlines()[2]
    data = report.results_to_json(results, objects, {"phi": 0})
    assert data["average"][evaluator.MIXED_ADD_KEY] is None and data["settings"] == {"phi": 0}
    assert data["per_object"]["ape"]["metrics"][evaluator.ROTATION_MEAN_KEY] is None
    assert data["per_object"]["glue"]["symmetric"] is True and data["per_object"]["glue"]["object_id"] == 12
    assert math.isclose(data["per_object"]["ape"]["diameter"], 20.0)


def test_plot_thresholds_run_to_half_the_diameter():
    assert report.PLOT_THRESHOLDS[0] == 0.0 and report.PLOT_THRESHOLDS[-1] == pytest.approx(0.5)
    assert np.all(np.diff(report.PLOT_THRESHOLDS) > 0)
