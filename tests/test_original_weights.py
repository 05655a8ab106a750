"""Parity with the original EfficientPose network, against the fixture its own code wrote.

``../shared/data/original_weights`` holds a φ=0, 1-class weights file in the original's format
(seeded random values, BN statistics calibrated so that every mapping error shows), the inputs as
the original preprocessed them, and the outputs of its training and prediction models. Every test
here skips when the folder is absent.
"""
import json
import subprocess
import sys

import numpy as np
import pytest

import runtime
from core.preprocessing import preprocess_image
from tests.conftest import REPO_ROOT
from weights.convert import build_converted_model

# The fixture's prediction model threshold (its README).
FIXTURE_SCORE_THRESHOLD = 0.5697677
RELATIVE_TOLERANCE = 1e-4
ABSOLUTE_TOLERANCE = 1e-5


def assert_close(actual, expected, absolute=ABSOLUTE_TOLERANCE, name=""):
    """Within 1e-4 relative error, or ``absolute`` for values near 0 (the issue's bound)."""
    actual, expected = np.asarray(actual, np.float64), np.asarray(expected, np.float64)
    assert actual.shape == expected.shape, name
    error = np.abs(actual - expected)
    bad = error > np.maximum(RELATIVE_TOLERANCE * np.abs(expected), absolute)
    assert not bad.any(), f"{name}: {bad.sum()} values off, worst {error.max():.3g}"


@pytest.fixture(scope="module")
def fixture(original_weights_fixture):
    folder = original_weights_fixture
    return {
        "folder": folder,
        "weights": folder / "original_phi0_1class.h5",
        "inputs": dict(np.load(folder / "inputs.npz")),
        "outputs": dict(np.load(folder / "outputs.npz")),
        "intermediates": dict(np.load(folder / "intermediates.npz")),
    }


@pytest.fixture(scope="module")
def converted(fixture):
    return build_converted_model(str(fixture["weights"]), 0, 1, score_threshold=FIXTURE_SCORE_THRESHOLD)


def _training_outputs(training_model, image, camera):
    return training_model.predict_on_batch({"image": image, "camera_parameters": camera})


def _check_training_parity(fixture, outputs):
    reference = fixture["outputs"]
    translation_scale = fixture["inputs"]["camera_parameters"][0, 4]
    assert_close(outputs["classification"], reference["classification"], name="classification")
    assert_close(outputs["regression"], reference["regression"], name="regression")
    # The original's network predicts r / π and multiplies outside; ours multiplies in the graph.
    assert_close(outputs["transformation"][..., :3], reference["transformation"][..., :3] * np.pi, name="rotation")
    # Translations are in mm = network metres x translation_scale: "near 0" is 1e-5 of the network's
    # unit. The fixture's own float32 t_x differs from its float64 formula by 1.4e-5 mm.
    assert_close(outputs["transformation"][..., 3:], reference["transformation"][..., 3:],
                 absolute=ABSOLUTE_TOLERANCE * translation_scale, name="translation")  # fmt: skip


def test_training_outputs_match_fed_the_originals_network_input(fixture, converted):
    """(a) The original's preprocessed inputs, mapped back to 0-255 (the padding is the mean pixel)."""
    training_model, _ = converted
    inputs = fixture["inputs"]
    outputs = _training_outputs(training_model, inputs["image_pixels_equivalent"], inputs["camera_parameters"])
    _check_training_parity(fixture, outputs)


def test_training_outputs_match_through_our_preprocessing(fixture, converted):
    """(b) The raw images through our own preprocessing give the original's network input."""
    training_model, _ = converted
    inputs = fixture["inputs"]
    ours = [preprocess_image(image, 512) for image in inputs["raw_image"]]
    np.testing.assert_allclose([scale for _, scale in ours], inputs["image_scale"])
    images = np.stack([image for image, _ in ours])
    # Same pixels up to the float rounding of (x / 255 - mean) / std and back.
    np.testing.assert_allclose(images, inputs["image_pixels_equivalent"], atol=1e-4)
    _check_training_parity(fixture, _training_outputs(training_model, images, inputs["camera_parameters"]))


def test_intermediate_maps_match(fixture, converted):
    """Bisection aid: the raw translation head outputs and the clipped boxes."""
    import keras

    _, prediction_model = converted
    inputs = {"image": fixture["inputs"]["image_pixels_equivalent"],
              "camera_parameters": fixture["inputs"]["camera_parameters"]}  # fmt: skip
    probe = keras.Model(prediction_model.inputs, [prediction_model.get_layer("translation_raw").output,
                                                  prediction_model.get_layer("clipped_boxes").output])  # fmt: skip
    raw, boxes = probe.predict_on_batch(inputs)
    assert_close(raw, fixture["intermediates"]["translation_raw_outputs"], name="translation_raw")
    # Boxes in input pixels (512): "near 0" scales with the image side.
    assert_close(boxes, fixture["intermediates"]["clipped_boxes"], absolute=ABSOLUTE_TOLERANCE * 512, name="boxes")


def _check_detections(fixture, detections, tolerance=RELATIVE_TOLERANCE):
    reference = fixture["outputs"]
    image_scale = fixture["inputs"]["camera_parameters"][:, 5]
    for index in range(2):
        count = int(reference["pred_num_detections"][index])
        kept = np.asarray(detections["labels"][index]) >= 0
        assert int(kept.sum()) == count >= 2
        np.testing.assert_array_equal(np.asarray(detections["labels"][index])[:count], reference["pred_labels"][index, :count])
        # Ours are in original-image pixels; the original's in network-input pixels.
        boxes = np.asarray(detections["boxes"][index])[:count] * image_scale[index]
        np.testing.assert_allclose(boxes, reference["pred_boxes"][index, :count], rtol=tolerance, atol=tolerance * 512)
        np.testing.assert_allclose(np.asarray(detections["scores"][index])[:count], reference["pred_scores"][index, :count],
                                   rtol=tolerance, atol=1e-5)  # fmt: skip
        np.testing.assert_allclose(np.asarray(detections["rotations"][index])[:count] / np.pi,
                                   reference["pred_rotations"][index, :count], rtol=tolerance, atol=1e-5)  # fmt: skip
        np.testing.assert_allclose(np.asarray(detections["translations"][index])[:count],
                                   reference["pred_translations"][index, :count], rtol=tolerance, atol=1e-2)  # fmt: skip


def test_prediction_model_returns_the_fixtures_detections(fixture, converted):
    _, prediction_model = converted
    images = np.stack([preprocess_image(image, 512)[0] for image in fixture["inputs"]["raw_image"]])
    detections = prediction_model.predict_on_batch({"image": images, "camera_parameters": fixture["inputs"]["camera_parameters"]})
    _check_detections(fixture, detections)


def test_readme_conversion_command_then_strict_loading(fixture, tmp_path):
    """weights/README.md's command, run as written (paths replaced), then evaluate's loader."""
    readme = (REPO_ROOT / "weights" / "README.md").read_text()
    command = next(line.strip() for line in readme.splitlines() if line.strip().startswith("python convert_weights.py"))
    arguments = command.split()[2:]
    arguments[0] = str(fixture["weights"])
    output = tmp_path / "converted" / "phi_0_linemod_driller.weights.h5"
    arguments[arguments.index("--output") + 1] = str(output)
    result = subprocess.run([sys.executable, "convert_weights.py", *arguments], cwd=REPO_ROOT, capture_output=True,
                            text=True, timeout=600, check=False)  # fmt: skip
    assert result.returncode == 0, result.stderr
    info = json.loads((output.parent / "training_info.json").read_text())
    assert info["original_bifpn_outputs"] is True and info["conventions"] == "original"
    assert info["translation_scale"] == 1000.0 and info["input_size"] == 512
    assert info["object_ids"] == [8] and info["class_names"] == ["driller"] and info["symmetric"] == [False]
    prediction_model = runtime.load_keras_model(str(output), score_threshold=FIXTURE_SCORE_THRESHOLD)
    images = np.stack([preprocess_image(image, 512)[0] for image in fixture["inputs"]["raw_image"]])
    detections = prediction_model.predict_on_batch({"image": images, "camera_parameters": fixture["inputs"]["camera_parameters"]})
    _check_detections(fixture, detections)
    # Another class count or φ than its training_info.json says fails, naming both sides; without the
    # training_info.json the strict loader itself says what the file looks like.
    with pytest.raises(runtime.ModelLoadError, match="says num_classes = 1, but 3 was asked for"):
        runtime.load_keras_model(str(output), phi=0, num_classes=3)
    with pytest.raises(runtime.ModelLoadError, match="says phi = 0, but 1 was asked for"):
        runtime.load_keras_model(str(output), phi=1, num_classes=1)
    (output.parent / "training_info.json").unlink()
    with pytest.raises(runtime.ModelLoadError, match="looks like φ=0 with 1 classes"):
        runtime.load_keras_model(str(output), phi=0, num_classes=3)
    with pytest.raises(runtime.ModelLoadError, match="looks like φ=0"):
        runtime.load_keras_model(str(output), phi=1, num_classes=1)


def test_original_file_is_accepted_directly(fixture, capsys):
    prediction_model = runtime.load_keras_model(str(fixture["weights"]), score_threshold=FIXTURE_SCORE_THRESHOLD)
    assert "converting them in memory" in capsys.readouterr().out
    images = fixture["inputs"]["image_pixels_equivalent"]
    _check_detections(fixture, prediction_model.predict_on_batch({"image": images, "camera_parameters": fixture["inputs"]["camera_parameters"]}))


def test_converter_cli_refuses_bad_input_with_one_line(fixture, tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_text("x")
    result = subprocess.run([sys.executable, "convert_weights.py", str(bad), "--phi", "0", "--num-classes", "1",
                             "--output", str(tmp_path / "out.weights.h5")], cwd=REPO_ROOT, capture_output=True,
                            text=True, timeout=120, check=False)  # fmt: skip
    assert result.returncode == 1 and "Traceback" not in result.stderr and "bad.h5: not an HDF5 file" in result.stderr


# Every format is large (a φ=0 export at 512 is ~100 s on 2 cores): CI keeps the Keras parity above,
# and tests/test_export.py checks each format's parity with Keras on a model of ours.
@pytest.mark.parametrize("export_format", [
    pytest.param("saved_model", marks=pytest.mark.large),
    pytest.param("onnx", marks=pytest.mark.large),
    pytest.param("openvino", marks=pytest.mark.large),
])  # fmt: skip
def test_exports_of_the_converted_fixture_keep_parity(fixture, converted, tmp_path, export_format):
    from runtime.detections import PARITY_RTOL
    from runtime.export.common import DEFAULT_EXTENSIONS
    from runtime.export.dispatch import export

    _, prediction_model = converted
    path = export(prediction_model, export_format, str(tmp_path / f"model{DEFAULT_EXTENSIONS[export_format]}"))
    predictor = runtime.load_predictor(path)
    images = np.stack([preprocess_image(image, 512)[0] for image in fixture["inputs"]["raw_image"]])
    camera = fixture["inputs"]["camera_parameters"]
    per_image = [predictor.predict(images[i : i + 1], camera[i : i + 1]) for i in range(2)]
    detections = {key: np.concatenate([np.asarray(output[key]) for output in per_image]) for key in per_image[0]}
    _check_detections(fixture, detections, tolerance=PARITY_RTOL)
