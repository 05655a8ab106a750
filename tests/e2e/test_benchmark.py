"""benchmark.py end to end: a small run of main() records the requested detection counts, the
timings, Table 5's ratios, throughput mode and the runtimes' thread settings. (The count control:
test_runtime_benchmarking.py; timing: test_runtime_timing.py; the tables: test_runtime_benchmark_report.py.)"""
import json

import numpy as np
import pytest

import benchmark


def test_main_small_run_records_the_requested_detection_counts(tmp_path, capsys):
    output = tmp_path / "bench"
    code = benchmark.main(["--input-size", "128", "--num-classes", "2", "--runs", "2", "--warmup", "1",
                           "--objects", "1", "--keras-variants", "--throughput-batch", "3", "--precision", "f32",
                           "bf16", "--output", str(output)])
    assert code == 0
    results = json.loads((output / "benchmark.json").read_text())
    assert (output / "runtime_vs_objects.png").stat().st_size > 0
    assert (output / "side_by_side.png").stat().st_size > 0
    runs = {(r["model"], r["objects"]): r for r in results["runs"] if r["batch_size"] == 1}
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
    # Throughput mode: three copies of the image per call, one pose in each, in every timed call.
    (throughput,) = [r for r in results["runs"] if r["batch_size"] == 3]
    assert throughput["model"] == "EfficientPose" and throughput["raw_ms"]["detections"] == [1] * 6
    assert throughput["images_per_s"] == pytest.approx(3000.0 / np.median(throughput["raw_ms"]["end_to_end"]))
    (row,) = results["side_by_side"]["rows"]
    assert row["images_per_s_throughput"] == pytest.approx(throughput["images_per_s"])
    assert [(m["backend"], m["precision"]) for m in results["unavailable"]] == [("keras", "bf16")]
    import tensorflow as tf

    intra = tf.config.threading.get_intra_op_parallelism_threads()
    assert row["threads_used"] == {"tf_intra_op": intra, "tf_inter_op": tf.config.threading.get_inter_op_parallelism_threads()}
    printed = capsys.readouterr().out
    assert "CPU:" in printed and "Table 5" in printed and results["machine"]["cpu"] in printed
    assert "Side by side" in printed and "not available" in printed and f"tf_intra_op={intra}" in printed


def test_unavailable_pairs_name_the_reason():
    assert benchmark.unavailable_reason("onnx", "f32") is None
    assert benchmark.unavailable_reason("openvino", "bf16") is None
    assert benchmark.unavailable_reason("openvino", "int8") is None
    assert "no bf16 inference mode" in benchmark.unavailable_reason("tflite", "bf16")
    assert "int8 formats: openvino" in benchmark.unavailable_reason("onnx", "int8")
