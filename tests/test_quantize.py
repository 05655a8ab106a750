"""runtime.export.quantize and export.py --precision: int8 calibration through the training
preprocessing, the float scopes, NNCF's plain and accuracy-aware quantisation, and an int8 OpenVINO
export that keeps Keras' detections. (Which format takes which precision: test_runtime_export_common.py;
the low-precision parity check: test_runtime_detections.py.)"""
import re

import numpy as np
import pytest

import export
import synthesize
from runtime.detections import detection_drift
from runtime.export import quantize
from runtime.export.common import QuantizationError
from runtime.keras_predictors import KerasPredictor, set_score_threshold
from runtime.loading import load_predictor
from runtime.predictors import OpenVinoPredictor

INPUT_SIZE = 128
NUM_CLASSES = 2


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A tiny synthetic Occlusion-layout dataset: 2 objects, 6 images (3 for training)."""
    root = str(tmp_path_factory.mktemp("quantize") / "occlusion")
    synthesize.synthesize(root, layout="occlusion", num_objects=NUM_CLASSES, num_images=6, seed=3, train_fraction=0.5,
                          width=320, height=240)  # fmt: skip
    return root


@pytest.mark.parametrize(("arguments", "message"), [
    (["--format", "onnx", "--precision", "int8", "occlusion", "data"], "--format onnx exports f32 only"),
    (["--format", "openvino", "--precision", "int8"], "needs a dataset subcommand"),
    (["--format", "openvino", "--precision", "bf16", "occlusion", "data"], "does not use it"),
    (["--format", "openvino", "--precision", "int8", "--calibration-size", "0", "occlusion", "data"],
     "at least 1"),
    (["--format", "openvino", "--precision", "bf16", "--max-accuracy-drop", "2"], "is for --precision int8"),
    (["--format", "openvino", "--precision", "int8", "--max-accuracy-drop", "-1", "occlusion", "data"],
     "--max-accuracy-drop: -1 must be 0 or a positive number"),
    (["--format", "openvino", "--precision", "int8", "--max-accuracy-drop", "2", "--validation-size", "0",
      "occlusion", "data"], "--validation-size: 0 must be at least 1"),
])  # fmt: skip
def test_export_cli_refuses_precision_mistakes_before_loading_the_model(tmp_path, capsys, arguments, message):
    # The weights do not exist: the refusal must come first (from the parser or from main).
    argv = ["--weights", str(tmp_path / "absent.weights.h5"), "--output", str(tmp_path / "out"), *arguments]
    with pytest.raises(SystemExit) as stop:
        export.main(argv)
    assert re.search(message, f"{stop.value.code} {capsys.readouterr().err}")
    assert not (tmp_path / "out").exists()


def test_calibration_images_spread_over_the_split():
    assert quantize.calibration_indices(10, 3) == [0, 4, 9]
    assert quantize.calibration_indices(4, 300) == [0, 1, 2, 3]
    with pytest.raises(QuantizationError, match="no images"):
        quantize.calibration_indices(0, 3)


def test_calibration_inputs_are_the_training_preprocessing(dataset):
    """Against the training generator's own sample (no augmentation): the same network input."""
    from generators.occlusion import OcclusionGenerator

    reader = OcclusionGenerator(dataset, train=True, input_size=INPUT_SIZE, six_dof_augmentation=False,
                                color_augmentation=False, shuffle=False)  # fmt: skip
    inputs = quantize.calibration_inputs(reader, 2)
    indices = quantize.calibration_indices(reader.size(), 2)
    assert len(inputs) == 2
    for calibration, index in zip(inputs, indices):
        sample = reader.load_sample(index)
        np.testing.assert_array_equal(calibration["image"][0], sample["image"])
        np.testing.assert_allclose(calibration["camera_parameters"][0], sample["camera_parameters"], rtol=1e-6)


# --------------------------------------------------------------------------- a small IR with the
# structure runtime/export/quantize.py looks for: four heads whose raw outputs meet in named Concat nodes.

HEAD_CHANNELS = {"class_net_logits": NUM_CLASSES, "regression": 4, "rotation_raw": 3, "translation_raw": 3}
SMALL_SIZE, SMALL_LEVELS, FEATURES = 32, (8, 4), 16
# Relative RMS error of the int8 small IR against its f32 self (measured: boxes 0.28, rotations 0.07,
# translations 0.016; random weights amplify the int8 noise far more than trained ones). Zeroed or
# garbage outputs give 1 or more.
SMALL_INT8_TOLERANCE = {"boxes": 0.4, "rotations": 0.15, "translations": 0.05}


def _convolution(ops, value, channels, rng, name, kernel=3):
    port = value if hasattr(value, "get_partial_shape") else value.output(0)
    inputs = port.get_partial_shape()[1].get_length()
    weights = rng.normal(0.0, (2.0 / (kernel * kernel * inputs)) ** 0.5, (channels, inputs, kernel, kernel))
    weights = weights.astype(np.float32)
    output = ops.convolution(value, ops.constant(weights), [1, 1], [kernel // 2] * 2, [kernel // 2] * 2, [1, 1])
    output.set_friendly_name(name)  # OpenVINO's own conversion leaves convolutions such names
    return output


def _small_model():
    """image (1, 32, 32, 3) and camera_parameters (1, 6) in, the five prediction outputs out, no NMS."""
    import openvino
    import openvino.opset13 as ops

    rng = np.random.default_rng(0)
    image = ops.parameter([1, SMALL_SIZE, SMALL_SIZE, 3], np.float32, name="image")
    camera = ops.parameter([1, 6], np.float32, name="camera_parameters")
    feature = ops.transpose(ops.multiply(image, ops.constant(np.float32(1.0 / 255.0))), ops.constant([0, 3, 1, 2]))
    feature = ops.swish(_convolution(ops, feature, FEATURES, rng, "Convolution_1"))
    levels = [ops.swish(_convolution(ops, ops.max_pool(feature, [s, s], [1, 1], [0, 0], [0, 0], [s, s]).output(0), FEATURES,
                                     rng, f"Convolution_l{s}")) for s in SMALL_LEVELS]  # fmt: skip
    raw = {}
    for head, channels in HEAD_CHANNELS.items():
        flat = []
        for index, level in enumerate(levels):
            hidden = ops.swish(_convolution(ops, level, FEATURES, rng, f"Convolution_{head}_{index}"))
            output = _convolution(ops, hidden, channels, rng, f"Convolution_{head}_head_{index}", kernel=1)
            flat.append(ops.reshape(ops.transpose(output, ops.constant([0, 2, 3, 1])), ops.constant([1, -1, channels]),
                                    special_zero=False))  # fmt: skip
        raw[head] = ops.concat(flat, axis=1)
        raw[head].set_friendly_name(f"efficientpose_prediction/{head}/concat")
    scores = ops.sigmoid(raw["class_net_logits"])
    outputs = {
        "boxes": ops.multiply(raw["regression"], ops.constant(np.float32(SMALL_SIZE))),
        "scores": ops.reduce_max(scores, ops.constant([2]), keep_dims=False),
        "labels": ops.convert(ops.topk(scores, ops.constant(np.int64(1)), 2, "max", "none").output(1), np.int32),
        "rotations": ops.multiply(raw["rotation_raw"], ops.constant(np.float32(np.pi))),
        "translations": ops.multiply(ops.add(raw["translation_raw"], ops.constant(np.float32(2.0))),
                                     ops.unsqueeze(ops.gather(camera, ops.constant([4]), 1), ops.constant([0]))),
    }  # fmt: skip
    results = []
    for name, value in outputs.items():
        result = ops.result(value)
        result.output(0).get_tensor().set_names({name})
        results.append(result)
    return openvino.Model(results, [image, camera], "small_efficientpose")


def _small_inputs(count, seed=1):
    rng = np.random.default_rng(seed)
    camera = np.array([[572.4, 573.6, 325.3, 242.0, 1000.0, 0.05]], np.float32)
    return [{"image": rng.uniform(0, 255, (1, SMALL_SIZE, SMALL_SIZE, 3)).astype(np.float32), "camera_parameters": camera}
            for _ in range(count)]  # fmt: skip


def _quantized_inputs(openvino_model):
    """Names of the nodes with a FakeQuantize on an input: the ones that run in int8."""
    return {operation.get_friendly_name() for operation in openvino_model.get_ops()
            if any(value.get_node().get_type_name() == "FakeQuantize" for value in operation.input_values())}


def test_float_scopes_find_the_heads_and_the_decoding():
    model = _small_model()
    heads = set(quantize.float_node_names(model, ["pose_heads"]))
    expected_heads = {f"Convolution_{head}_head_{index}" for head in ("rotation_raw", "translation_raw")
                      for index in range(len(SMALL_LEVELS))}  # fmt: skip
    convolutions = {name for name in heads if name.startswith("Convolution")}
    assert convolutions == expected_heads  # the head convolutions, not the hidden ones before them
    subnets = set(quantize.float_node_names(model, ["pose_subnets"]))
    assert {f"Convolution_rotation_raw_{index}" for index in range(len(SMALL_LEVELS))} <= subnets
    assert not any(name.startswith(("Convolution_l", "Convolution_1", "Convolution_class", "Convolution_regression"))
                   for name in subnets)  # fmt: skip
    decoding = set(quantize.float_node_names(model, ["decoding"]))
    assert not any(name.startswith("Convolution") for name in decoding)
    assert {"efficientpose_prediction/rotation_raw/concat"} <= decoding
    with pytest.raises(QuantizationError, match="unknown float scope"):
        quantize.float_node_names(model, ["backbone"])


def test_int8_keeps_the_float_scopes_out_and_stays_close_to_f32(tmp_path):
    """The quantised IR runs through load_predictor; against the f32 IR on images it was not
    calibrated on, its outputs stay close; the pose heads have no FakeQuantize unless asked."""
    import openvino

    calibration = _small_inputs(8)
    plain = quantize.quantize_openvino(_small_model(), calibration, scopes=())
    kept = quantize.quantize_openvino(_small_model(), calibration, scopes=("decoding", "pose_heads"))
    head = "Convolution_rotation_raw_head_0"
    assert head in _quantized_inputs(plain)
    assert head not in _quantized_inputs(kept)
    assert "Convolution_class_net_logits_head_0" in _quantized_inputs(kept)
    paths = {}
    for name, model in (("f32", _small_model()), ("int8", kept)):
        paths[name] = str(tmp_path / f"{name}.xml")
        openvino.save_model(model, paths[name], compress_to_fp16=False)
    reference = load_predictor(paths["f32"], threads=1)
    quantized = load_predictor(paths["int8"], threads=1)
    for inputs in _small_inputs(3, seed=7):
        expected = reference.predict(inputs["image"], inputs["camera_parameters"])
        actual = quantized.predict(inputs["image"], inputs["camera_parameters"])
        for name, tolerance in SMALL_INT8_TOLERANCE.items():
            error = np.linalg.norm(actual[name] - expected[name]) / np.linalg.norm(expected[name])
            assert 0.0 < error <= tolerance, name  # 0 would mean nothing was quantised


def test_accuracy_aware_int8_returns_quantisers_to_float_until_the_metric_holds():
    """nncf.quantize_with_accuracy_control over candidates run through OpenVinoPredictor.from_compiled:
    the metric (minus the translation error against f32, computed here with NumPy) may drop by at
    most max_drop, so some quantisers go back to float, and the result holds that bound (NNCF also
    divides by the f32 metric, so the metric is 1 minus the error)."""
    import openvino

    core = openvino.Core()
    f32 = OpenVinoPredictor.from_compiled(core.compile_model(_small_model(), "CPU"), "f32")
    items = [{"index": index, "inputs": inputs} for index, inputs in enumerate(_small_inputs(4, seed=5))]
    expected = [f32.predict(item["inputs"]["image"], item["inputs"]["camera_parameters"])["translations"] for item in items]
    calls = []

    def validate(compiled_model, validation):
        predictor = OpenVinoPredictor.from_compiled(compiled_model, "candidate")
        errors = [np.abs(predictor.predict(item["inputs"]["image"], item["inputs"]["camera_parameters"])["translations"]
                         - expected[item["index"]]).mean() / np.abs(expected[item["index"]]).mean()
                  for item in validation]  # fmt: skip
        calls.append(float(np.mean(errors)))
        return 1.0 - calls[-1], None

    plain = quantize.quantize_openvino(_small_model(), _small_inputs(8), scopes=())
    max_drop = 0.002
    restored = quantize.quantize_openvino_accuracy_aware(_small_model(), _small_inputs(8), items, validate,
                                                             max_drop=max_drop, scopes=())  # fmt: skip
    assert calls[0] == pytest.approx(0.0, abs=1e-6)  # NNCF scores the f32 model first
    assert max(calls) > max_drop  # the plain int8 model breaks the bound ...
    final = validate(core.compile_model(restored, "CPU"), items)[0]
    assert 1.0 - final <= max_drop  # ... the returned one holds it
    assert 0 < len(_quantized_inputs(restored)) < len(_quantized_inputs(plain))


# --------------------------------------------------------------------------- φ=0 through export.py

TOY_SCORE_GAP = 0.1  # twice runtime.detections.LOW_PRECISION_SCORE_MARGIN: int8 score drift cannot cross it


def _toy_model(folder):
    """φ=0 at 128 whose detections depend on the image: random class-head weights (an untrained head
    scores every anchor alike), boxes exactly the anchors; saved as train.py would."""
    import json

    import model as model_lib

    training_model, prediction_model = model_lib.build_EfficientPose(0, NUM_CLASSES, input_size=INPUT_SIZE)
    rng = np.random.default_rng(0)
    head = training_model.get_layer("class_net_predict")
    depthwise, pointwise, bias = head.get_weights()
    head.set_weights([depthwise, rng.normal(0.0, 0.5, pointwise.shape).astype(np.float32), bias])
    box = training_model.get_layer("box_net_predict")
    box.set_weights([np.zeros_like(weight) for weight in box.get_weights()])
    weights = folder / "toy.weights.h5"
    training_model.save_weights(weights)
    (folder / "training_info.json").write_text(json.dumps({
        "phi": 0, "input_size": INPUT_SIZE, "num_classes": NUM_CLASSES, "class_names": ["a", "b"], "object_ids": [1, 5],
        "symmetric": [False, False], "score_threshold": 0.5, "models_info_path": None, "translation_scale": 1000.0,
    }))  # fmt: skip
    return prediction_model, weights


def _threshold_in_a_wide_gap(scores, gap=TOY_SCORE_GAP):
    """A threshold with at least ``gap`` between the kept and the dropped scores, or None."""
    ordered = np.sort(scores[scores >= 0])[::-1]
    for index in range(1, min(len(ordered), 20)):
        if ordered[index - 1] - ordered[index] >= gap:
            return float((ordered[index - 1] + ordered[index]) / 2.0)
    return None


@pytest.mark.large  # ~2-3 min on 2 cores: the SavedModel, OpenVINO's conversion, NNCF, Keras for the check
def test_int8_export_cli_keeps_the_detections_of_a_toy_model(dataset, tmp_path):
    from generators.occlusion import OcclusionGenerator

    prediction_model, weights = _toy_model(tmp_path)
    reader = OcclusionGenerator(dataset, train=True, input_size=INPUT_SIZE)
    check = quantize.calibration_inputs(reader, 3)[0]  # export.py's check image: the first calibration image
    set_score_threshold(prediction_model, 0.0)
    keras = KerasPredictor(prediction_model).predict(check["image"], check["camera_parameters"])
    threshold = _threshold_in_a_wide_gap(keras["scores"][0])
    assert threshold is not None, "the toy model has no clear detections on the check image"
    output = tmp_path / "exports" / "int8"  # a folder that does not exist yet, without .xml
    code = export.main(["--weights", str(weights), "--format", "openvino", "--precision", "int8", "--output", str(output),
                        "--score-threshold", str(threshold), "--calibration-size", "3", "--threads", "2",
                        "occlusion", dataset])  # fmt: skip
    assert code == 0  # export.py's own check: the same confident detections
    path = output / "toy.xml"
    assert path.is_file() and (output / "training_info.json").is_file()
    import openvino

    assert any(op.get_type_name() == "FakeQuantize" for op in openvino.Core().read_model(str(path)).get_ops())
    set_score_threshold(prediction_model, threshold)
    reference = KerasPredictor(prediction_model).predict(check["image"], check["camera_parameters"])
    exported = load_predictor(str(path), threads=2).predict(check["image"], check["camera_parameters"])
    report = detection_drift(reference, exported, score_threshold=threshold)
    assert report["detections"] >= 1
    assert report["max_relative_error"]["boxes"] < 0.05
