"""benchmark.py and benchmarking: the object-count control, the side-by-side table, the runtimes'
thread settings, and a small end-to-end run of main()."""
import json

import numpy as np
import pytest

import benchmark
import benchmarking
import runtime


def test_threshold_for_count_keeps_exactly_k():
    kept = np.array([0.9, 0.7, 0.4, 0.35, -1.0, -1.0])
    assert benchmarking.threshold_for_count(kept, 1) == pytest.approx(0.8)
    assert benchmarking.threshold_for_count(kept, 3) == pytest.approx(0.375)
    for count in (1, 2, 3):
        assert int((kept >= benchmarking.threshold_for_count(kept, count)).sum()) == count
    with pytest.raises(benchmarking.CalibrationError, match="need more than 4"):
        benchmarking.threshold_for_count(kept, 4)
    with pytest.raises(benchmarking.CalibrationError, match="tie"):
        benchmarking.threshold_for_count(np.array([0.5, 0.5, 0.1]), 1)


def test_widest_gap_count():
    assert benchmarking.widest_gap_count(np.array([0.9, 0.85, 0.5, 0.45, 0.44]), 3) == (2, pytest.approx(0.35))


def test_nearest_count_threshold_when_scores_tie():
    # A trained model on noise: three detections saturate at 1.0, then 0.6 and 0.2.
    kept = np.array([1.0, 1.0, 1.0, 0.6, 0.2, -1.0])
    assert benchmarking.nearest_count_threshold(kept, 4) == (pytest.approx(0.4), 4)
    threshold, achieved = benchmarking.nearest_count_threshold(kept, 1)  # 1 and 2 are not separable: 3 is nearest
    assert achieved == 3 and int((kept >= threshold).sum()) == 3
    threshold, achieved = benchmarking.nearest_count_threshold(kept, 8)
    assert achieved == 5 and int((kept >= threshold).sum()) == 5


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


def _run(backend, variant, median, batch_size=1, precision="f32", objects=2):
    return {"model": "EfficientPose", "backend": backend, "precision": precision, "variant": variant,
            "objects": objects, "batch_size": batch_size, "detections": [objects],
            "end_to_end": {"median": median, "min": median - 1.0, "max": median + 2.0},
            "images_per_s": 1000.0 * batch_size / median, "threads_used": {"tf_intra_op": 2}}


def test_side_by_side_rows_pair_batch_one_with_throughput_and_give_the_keras_ratios():
    runs = [_run("keras", "folded-fixed", 50.0), _run("keras", "folded-free", 65.0), _run("keras", "built-fixed", 60.0),
            _run("keras", "built-free", 78.0), _run("keras", "folded-fixed", 320.0, batch_size=8),
            _run("openvino", "export", 40.0), _run("openvino", "export", 30.0, precision="bf16"),
            _run("openvino", "export", 200.0, batch_size=8), _run("keras", "folded-fixed", 51.0, objects=8)]
    block = benchmark.side_by_side(runs, 8)
    rows = {(row["backend"], row["precision"], row["variant"]): row for row in block["rows"]}
    assert set(rows) == {("keras", "f32", v) for v in benchmark.KERAS_VARIANTS} | {
        ("openvino", "f32", "export"), ("openvino", "bf16", "export")}
    assert rows["keras", "f32", "folded-fixed"]["images_per_s_throughput"] == pytest.approx(25.0)  # 8 images / 320 ms
    assert rows["openvino", "f32", "export"]["images_per_s_throughput"] == pytest.approx(40.0)
    assert rows["openvino", "bf16", "export"]["images_per_s_throughput"] is None  # not timed at batch 8
    assert rows["keras", "f32", "built-free"]["median"] == 78.0 and rows["keras", "f32", "built-free"]["max"] == 80.0
    assert block["keras_ratios"] == {"folded_free_over_fixed_batch": pytest.approx(1.3),
                                     "as_built_free_over_fixed_batch": pytest.approx(1.3),
                                     "as_built_over_folded_fixed_batch": pytest.approx(1.2)}
    results = {"side_by_side": block, "settings": {"throughput_batch": 8, "runs": 30, "threads": 2},
               "unavailable": [{"backend": "onnx", "precision": "bf16", "reason": "no bf16 mode"}]}
    printed = benchmark.format_side_by_side(results)
    assert "onnx        bf16      not available: no bf16 mode" in printed
    assert "keras f32: tf_intra_op=2" in printed and "folded free over fixed batch: 1.300x" in printed


def _tiny_onnx(path, size=8):
    """An ONNX model with the predictor's inputs and outputs: the score is the image mean, the box the camera's first four values."""
    import onnx
    from onnx import TensorProto, helper

    nodes = [
        helper.make_node("ReduceMean", ["image"], ["mean"], keepdims=0, axes=[1, 2, 3]),
        helper.make_node("Unsqueeze", ["mean", "one"], ["scores"]),
        helper.make_node("Slice", ["camera_parameters", "zero", "four", "one"], ["first_four"]),
        helper.make_node("Unsqueeze", ["first_four", "one"], ["boxes"]),
        helper.make_node("Cast", ["scores"], ["labels"], to=TensorProto.INT32),
    ]
    constants = [helper.make_tensor(name, TensorProto.INT64, [1], [value])
                 for name, value in (("zero", 0), ("one", 1), ("four", 4))]
    graph = helper.make_graph(
        nodes, "tiny",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, size, size, 3]),
         helper.make_tensor_value_info("camera_parameters", TensorProto.FLOAT, [1, 6])],
        [helper.make_tensor_value_info("boxes", TensorProto.FLOAT, [1, 1, 4]),
         helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, 1]),
         helper.make_tensor_value_info("labels", TensorProto.INT32, [1, 1])],
        initializer=constants,
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)]), str(path))
    return path


@pytest.mark.parametrize("threads", [1, 2])
def test_onnx_and_openvino_report_the_threads_they_were_given(tmp_path, threads):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("openvino")
    path = _tiny_onnx(tmp_path / "tiny.onnx")
    image = np.random.default_rng(1).uniform(0, 255, (1, 8, 8, 3)).astype(np.float32)
    camera = np.arange(6, dtype=np.float32)[None]
    onnx_predictor = runtime.OnnxPredictor(path, threads=threads)
    openvino_predictor = runtime.OpenVinoPredictor(path, threads=threads)  # OpenVINO reads ONNX files too
    assert onnx_predictor.thread_settings()["ort_intra_op"] == threads
    assert onnx_predictor.thread_settings()["ort_inter_op"] == 1
    assert openvino_predictor.thread_settings()["ov_inference_num_threads"] == str(threads)
    for predictor in (onnx_predictor, openvino_predictor):
        outputs = predictor.predict(image, camera)
        np.testing.assert_allclose(outputs["scores"][0, 0], image.mean(), rtol=1e-5)
        np.testing.assert_array_equal(outputs["boxes"][0, 0], [0, 1, 2, 3])
