"""benchmark.py: the object-count control and a tiny end-to-end run of main()."""
import json

import numpy as np
import pytest

import benchmark


def test_threshold_for_count_keeps_exactly_k():
    kept = np.array([0.9, 0.7, 0.4, 0.35, -1.0, -1.0])
    assert benchmark.threshold_for_count(kept, 1) == pytest.approx(0.8)
    assert benchmark.threshold_for_count(kept, 3) == pytest.approx(0.375)
    for count in (1, 2, 3):
        assert int((kept >= benchmark.threshold_for_count(kept, count)).sum()) == count
    with pytest.raises(benchmark.CalibrationError, match="need more than 4"):
        benchmark.threshold_for_count(kept, 4)
    with pytest.raises(benchmark.CalibrationError, match="tie"):
        benchmark.threshold_for_count(np.array([0.5, 0.5, 0.1]), 1)


def test_widest_gap_count():
    assert benchmark.widest_gap_count(np.array([0.9, 0.85, 0.5, 0.45, 0.44]), 3) == (2, pytest.approx(0.35))


def test_main_small_run_records_the_requested_detection_counts(tmp_path, capsys):
    output = tmp_path / "bench"
    code = benchmark.main(["--input-size", "128", "--num-classes", "2", "--runs", "2", "--warmup", "1",
                           "--objects", "1", "--output", str(output)])
    assert code == 0
    results = json.loads((output / "benchmark.json").read_text())
    assert (output / "runtime_vs_objects.png").stat().st_size > 0
    runs = {(r["model"], r["objects"]): r for r in results["runs"]}
    assert set(runs) == {("EfficientPose", 1), ("EfficientDet", 1)}
    for (_, count), entry in runs.items():
        assert entry["raw_ms"]["detections"] == [count, count]  # every timed run, as requested
        assert entry["input_size"] == 128
        stages = entry["raw_ms"]
        # End to end contains preprocessing and network, run by run.
        for pre, net, total in zip(stages["preprocessing"], stages["network"], stages["end_to_end"]):
            assert pre + net <= total + 1e-6
        assert entry["end_to_end"]["min"] <= entry["end_to_end"]["median"] <= entry["end_to_end"]["max"]
    ratios = results["table5"]["keras"]["ratios"]
    expected = runs[("EfficientPose", 1)]["end_to_end"]["median"] / runs[("EfficientDet", 1)]["end_to_end"]["median"]
    assert ratios["pose_over_vanilla_single"] == pytest.approx(expected)
    printed = capsys.readouterr().out
    assert "CPU:" in printed and "Table 5" in printed and results["machine"]["cpu"] in printed


def test_nearest_count_threshold_when_scores_tie():
    # A trained model on noise: three detections saturate at 1.0, then 0.6 and 0.2.
    kept = np.array([1.0, 1.0, 1.0, 0.6, 0.2, -1.0])
    assert benchmark.nearest_count_threshold(kept, 4) == (pytest.approx(0.4), 4)
    threshold, achieved = benchmark.nearest_count_threshold(kept, 1)  # 1 and 2 are not separable: 3 is nearest
    assert achieved == 3 and int((kept >= threshold).sum()) == 3
    threshold, achieved = benchmark.nearest_count_threshold(kept, 8)
    assert achieved == 5 and int((kept >= threshold).sum()) == 5
