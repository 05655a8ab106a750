"""evaluate.py: loads a train.py checkpoint and prints the tables; JSON and plot outputs."""
import json
import os

import numpy as np
import pytest

import evaluate
import synthesize
import train
from eval import evaluator


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    base = tmp_path_factory.mktemp("evaluate")
    root = str(base / "occlusion")
    synthesize.synthesize(root, layout="occlusion", num_objects=2, num_images=4, seed=5, train_fraction=0.5,
                          width=320, height=240)
    run_dir = base / "run"
    train.main([
        "--input-size", "128", "--epochs", "1", "--steps", "1", "--seed", "0", "--run-eagerly",
        "--workers", "1", "--verbose", "0", "--no-evaluation", "--snapshot-path", str(run_dir),
        "--tensorboard-dir", "", "occlusion", root,
    ])  # fmt: skip
    return root, run_dir / "last.weights.h5"


def test_evaluate_loads_checkpoint_and_prints_tables(checkpoint, tmp_path, capsys):
    root, weights = checkpoint
    output, plot = tmp_path / "metrics.json", tmp_path / "curve.png"
    # φ and the input size come from the training_info.json beside the weights.
    results = evaluate.main(["--weights", str(weights), "--output", str(output), "--plot", str(plot),
                             "--no-progress", "occlusion", root])
    text = capsys.readouterr().out
    with open(os.path.join(root, "models", "objects.json"), encoding="utf-8") as file:
        names = [entry["name"] for entry in json.load(file).values()]
    assert "ADD(-S) [%]" in text and "Average" in text and "input 128" in text
    for name in names:
        assert name in text
    saved = json.loads(output.read_text())
    assert saved["settings"]["input_size"] == 128
    assert set(saved["per_object"]) == set(names)
    for entry in saved["per_object"].values():
        assert set(evaluator.ACCURACY_KEYS) <= set(entry["metrics"])
        assert len(entry["per_instance_distances"]["add"]) == entry["metrics"]["num_instances"] == 2
    assert saved["average"]["ADD(-S)"] == pytest.approx(results["average"]["ADD(-S)"])
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_wrong_phi_or_class_count_fails_strictly_with_what_the_file_looks_like(checkpoint, tmp_path):
    """A φ=0, 2-class checkpoint asked for as φ=1, or with another class count, is never half-loaded."""
    root, weights = checkpoint
    with pytest.raises(SystemExit, match=r"training_info.json says phi = 0, but 1 was asked for"):
        evaluate.main(["--weights", str(weights), "--phi", "1", "--input-size", "128", "--no-progress", "occlusion", root])
    # Without the training_info.json the strict loader itself refuses, listing what differs.
    lone = tmp_path / "lone" / "last.weights.h5"
    lone.parent.mkdir()
    lone.write_bytes(weights.read_bytes())
    with pytest.raises(SystemExit, match=r"looks like φ=0") as raised:
        evaluate.main(["--weights", str(lone), "--phi", "1", "--input-size", "128", "--no-progress", "occlusion", root])
    assert "missing from the file" in str(raised.value) or "shapes differ" in str(raised.value)


def test_output_of_another_program_is_refused_before_the_evaluation_and_replaced_with_overwrite(checkpoint, tmp_path,
                                                                                                 capsys):  # fmt: skip
    root, weights = checkpoint
    output = tmp_path / "results.json"
    output.write_text('{"my": "own results"}')
    with pytest.raises(ValueError, match="results.json.*did not write"):
        evaluate.main(["--weights", str(weights), "--output", str(output), "--no-progress", "occlusion", root])
    assert "ADD(-S) [%]" not in capsys.readouterr().out  # refused before any image was evaluated
    assert output.read_text() == '{"my": "own results"}'
    evaluate.main(["--weights", str(weights), "--output", str(output), "--overwrite", "--no-progress", "occlusion", root])
    assert "per_object" in json.loads(output.read_text())
    # Its own previous output is replaced by a rerun without --overwrite.
    evaluate.main(["--weights", str(weights), "--output", str(output), "--no-progress", "occlusion", root])


@pytest.fixture(scope="module")
def calibrated(checkpoint, tmp_path_factory):
    """A fresh φ=0 model for the checkpoint's 2 objects, batch norm calibrated on a test image so that
    its scores differ between anchors (a 1-step model scores every anchor alike), saved as train.py would."""
    import keras

    import model as model_lib
    from generators.occlusion import OcclusionGenerator
    from runtime import benchmarking
    from runtime.prediction import prepare_inputs

    root, checkpoint_weights = checkpoint
    reader = OcclusionGenerator(root, train=False, input_size=128)
    # Seeded: the initialisation must not depend on which tests ran before (seed 0 spreads the scores).
    keras.utils.set_random_seed(0)
    training_model, _ = model_lib.build_EfficientPose(0, 2, input_size=128, score_threshold=0.0)
    image, camera = prepare_inputs(reader.load_image(0), reader.load_camera_matrix(0), 128, 1000.0)
    benchmarking.calibrate_batch_norm(training_model, image, camera)
    # Random heads saturate the sigmoid on these flat synthetic images (every score 1.0): shrink the
    # class head's logits so that scores spread and a stable threshold exists.
    head = training_model.get_layer("class_net_predict")
    depthwise, pointwise, bias = head.get_weights()
    head.set_weights([depthwise, pointwise * 0.02, bias * 0.0])
    folder = tmp_path_factory.mktemp("calibrated")
    training_model.save_weights(folder / "model.weights.h5")
    (folder / "training_info.json").write_text((checkpoint_weights.parent / "training_info.json").read_text())
    return root, folder / "model.weights.h5"


@pytest.fixture(scope="module")
def stable_thresholds(calibrated):
    """Two score thresholds, each in a wide gap of the Keras model's best scores on the test images, so
    that float noise between runtimes cannot change which detections pass (as the export tests do):
    the widest gap among the best 40 scores, and the widest among the 40 scores below it (these flat
    synthetic images saturate many scores at 1.0, so the first gap sits under them)."""
    import runtime
    from generators.occlusion import OcclusionGenerator
    from runtime import benchmarking

    root, weights = calibrated
    reader = OcclusionGenerator(root, train=False, input_size=128)
    predictor = runtime.load_predictor(str(weights), score_threshold=0.0)
    predictions, _, _ = evaluator.predict_reader(predictor, reader, 128, reader.translation_scale, progress=False)
    scores = np.sort(np.concatenate([p["scores"][p["scores"] >= 0] for p in predictions]))[::-1]
    count, gap = benchmarking.widest_gap_count(scores, 40)
    assert gap > 1e-4
    extra, lower_gap = benchmarking.widest_gap_count(scores[count:], 40)
    assert lower_gap > 1e-5  # float noise between runtimes is ~1e-6 here
    thresholds = (benchmarking.threshold_for_count(scores, count + extra), benchmarking.threshold_for_count(scores, count))
    assert min(thresholds) > 0.02  # above the exports' NMS threshold (runtime.export.common.EXPORT_SCORE_THRESHOLD)
    return thresholds


@pytest.fixture(scope="module")
def stable_threshold(stable_thresholds):
    return stable_thresholds[0]


@pytest.fixture(scope="module")
def exports(calibrated, stable_threshold, tmp_path_factory):
    """``exports(format)``: the model exported as export.py does by default, with a low NMS threshold
    in its graph (runtime.export.common.EXPORT_SCORE_THRESHOLD; made once per format)."""
    import export
    from runtime.export.common import DEFAULT_EXTENSIONS

    _, weights = calibrated
    folder = tmp_path_factory.mktemp("exports")
    made = {}

    def get(export_format):
        if export_format not in made:
            path = str(folder / export_format / f"model{DEFAULT_EXTENSIONS[export_format]}")
            assert export.main(["--weights", str(weights), "--format", export_format, "--output", path,
                                "--no-verify"]) == 0  # fmt: skip
            made[export_format] = path
        return made[export_format]

    return get


@pytest.fixture(scope="module")
def keras_results(calibrated, stable_thresholds):
    """evaluate.py on the Keras weights at each threshold: the references every export is held to (run once)."""
    root, weights = calibrated
    return [_evaluate(weights, root, threshold) for threshold in stable_thresholds]


def _evaluate(weights, root, threshold, *extra):
    return evaluate.main(["--weights", str(weights), "--no-progress", "--score-threshold", str(threshold), *extra,
                          "occlusion", root])  # fmt: skip


# The accuracy metrics of the same detections (f32 parity: every pass/fail decision agrees); their
# mean errors differ by another runtime's float noise only.
SAME_TO_1E6 = (*evaluator.ACCURACY_KEYS, evaluator.AP_KEY)
SAME_TO_FLOAT_NOISE = (evaluator.TRANSLATION_MEAN_KEY, evaluator.ROTATION_MEAN_KEY)


def _assert_same_results(reference, candidate):
    assert reference["per_object"].keys() == candidate["per_object"].keys()
    for label, summary in reference["per_object"].items():
        other = candidate["per_object"][label]
        assert other["num_detected"] == summary["num_detected"]
        for key in SAME_TO_1E6:
            np.testing.assert_allclose(other[key], summary[key], atol=1e-6, err_msg=f"{label} {key}")
        for key in SAME_TO_FLOAT_NOISE:
            np.testing.assert_allclose(other[key], summary[key], rtol=1e-4, atol=1e-4, err_msg=f"{label} {key}")
        for kind in ("add", "adds", "mixed"):
            expected = np.asarray(reference["distances"][label][kind])
            actual = np.asarray(candidate["distances"][label][kind])
            np.testing.assert_array_equal(np.isinf(actual), np.isinf(expected))
            finite = np.isfinite(expected)
            np.testing.assert_allclose(actual[finite], expected[finite], rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("export_format", [
    "saved_model",
    "onnx",
    pytest.param("openvino", marks=pytest.mark.large),
    pytest.param("tflite", marks=pytest.mark.large),
])  # fmt: skip
def test_evaluate_scores_exports_like_the_keras_weights(calibrated, keras_results, exports, stable_thresholds,
                                                        export_format, capsys):  # fmt: skip
    """One evaluator over every runtime, and --score-threshold means the same on each: an export made
    once scores what the Keras weights do at two thresholds, neither of them the export's own."""
    import runtime

    root, _ = calibrated
    high = keras_results[1]
    # The two thresholds keep different detections by construction (stable_thresholds).
    assert any(summary["num_detected"] for summary in high["per_object"].values())
    predictor = runtime.load_predictor(exports(export_format))
    assert predictor.graph_score_threshold == pytest.approx(0.01)  # recorded in the export itself
    for reference, threshold in zip(keras_results, stable_thresholds):
        _assert_same_results(reference, _evaluate(exports(export_format), root, threshold))
    assert "ADD(-S) [%]" in capsys.readouterr().out


def test_a_threshold_below_the_exports_own_is_refused_before_the_evaluation(calibrated, exports, capsys):
    root, _ = calibrated
    with pytest.raises(SystemExit, match=r"score threshold 0.001 is below the export's own NMS score threshold 0.01"):
        _evaluate(exports("saved_model"), root, 0.001)
    assert "ADD(-S) [%]" not in capsys.readouterr().out


def test_evaluate_refuses_an_export_for_another_input_size(calibrated, exports, stable_threshold):
    root, _ = calibrated
    with pytest.raises(SystemExit, match="input is 128"):
        _evaluate(exports("saved_model"), root, stable_threshold, "--input-size", "256")
