"""runtime.export and export.py: every format loads back and matches the Keras model; exported models run
inference. (The exporters of runtime/export/ share the expensive calibrated φ=0 model of this file.)"""
import json
import pathlib
import shutil

import cv2
import keras
import numpy as np
import pytest

import export
import inference
import model as model_lib
import runtime.export.saved_model as saved_model_module
from core import outputs
from runtime import benchmarking
from runtime.detections import PARITY_RTOL, ParityError, compare_outputs
from runtime.export.common import ExportError, is_previous_export
from runtime.export.dispatch import export as export_model
from runtime.export.verify import parity_inputs, verify
from runtime.keras_predictors import KerasPredictor, set_score_threshold
from runtime.loading import load_predictor
from runtime.prediction import prepare_inputs
from runtime.predictors import OUTPUT_NAMES
from runtime.timing import LINEMOD_CAMERA, benchmark_image

INPUT_SIZE = 128
NUM_CLASSES = 3
CAMERA_ARGUMENT = "572.4114,573.57043,325.2611,242.04899"
TYPICAL_DEPTH = 500.0  # mm, the fixture's t_z


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """A φ=0 model from a fixed seed, batch norm calibrated on a noise image, with its threshold in the
    widest score gap among the first 8 kept detections (so float noise between runtimes cannot
    change which detections pass); its Keras outputs on that image, and the image as a PNG.

    The depth head's bias puts t_z near 500 mm, as in a trained Linemod model. Freshly initialised,
    the heads give translations within 1 mm of zero, the residue of sums that cancel: the parity,
    relative to the largest translation, then compared float noise with noise (CI once saw 1.0%
    between TFLite and Keras on translations of 0.5 mm, an absolute 5e-3 mm)."""
    folder = tmp_path_factory.mktemp("export")
    keras.utils.set_random_seed(0)
    training_model, prediction_model = model_lib.build_EfficientPose(
        0, NUM_CLASSES, input_size=INPUT_SIZE, score_threshold=0.0
    )
    depth_head = training_model.get_layer("translation_net_init_z")  # shared with the prediction model
    *kernels, bias = depth_head.get_weights()
    depth_head.set_weights([*kernels, bias + TYPICAL_DEPTH / 1000.0])  # raw t_z times the scale 1000
    image_rgb = benchmark_image(seed=3)
    image, camera = prepare_inputs(image_rgb, LINEMOD_CAMERA, INPUT_SIZE, 1000.0)
    controlled = benchmarking.CountControlledModel(training_model, prediction_model, image, camera)
    count, gap = benchmarking.widest_gap_count(controlled.kept_scores, 8)
    threshold = benchmarking.threshold_for_count(controlled.kept_scores, count)
    set_score_threshold(prediction_model, threshold)
    reference = KerasPredictor(prediction_model).predict(image, camera)
    assert int((reference["labels"][0] >= 0).sum()) == count
    depths = reference["translations"][0][:count, 2]
    assert np.all((depths > 0.2 * TYPICAL_DEPTH) & (depths < 4 * TYPICAL_DEPTH)), depths  # a real scene's scale
    images = folder / "images"
    images.mkdir()
    cv2.imwrite(str(images / "0001.png"), cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR))  # lossless
    return {
        "model": prediction_model, "training_model": training_model, "image": image, "camera": camera,
        "count": count, "gap": gap, "threshold": threshold, "reference": reference, "folder": folder,
        "images": images,
    }  # fmt: skip


@pytest.fixture(scope="module")
def batch_one_saved_model(calibrated):
    """One batch-1 SavedModel that the TFLite, ONNX and OpenVINO converters share."""
    return saved_model_module.export_saved_model(calibrated["model"], str(calibrated["folder"] / "batch1_saved_model"),
                                                 batch_size=1)


def _check_parity(calibrated, path, backend):
    outputs = load_predictor(path, backend=backend).predict(calibrated["image"], calibrated["camera"])
    report = compare_outputs(calibrated["reference"], outputs, score_threshold=calibrated["threshold"])
    assert report["detections"] == calibrated["count"] >= 1
    for name, error in report["max_relative_error"].items():
        assert error <= PARITY_RTOL, name
    return outputs


@pytest.fixture(scope="module")
def saved_model_export(calibrated):
    """export.py's command line on a .weights.h5 with its training_info.json. ``--no-verify``: the
    parity is checked by the tests below (export.py's own check runs in the custom-objects walk-through)."""
    snapshots = calibrated["folder"] / "snapshots"
    snapshots.mkdir()
    weights = snapshots / "phi_0_test_best.weights.h5"
    calibrated["training_model"].save_weights(weights)
    (snapshots / "training_info.json").write_text(json.dumps({
        "phi": 0, "input_size": INPUT_SIZE, "num_classes": NUM_CLASSES, "class_names": ["a", "b", "c"],
        "object_ids": [1, 5, 6], "symmetric": [False, False, True], "score_threshold": calibrated["threshold"],
        "models_info_path": None, "translation_scale": 1000.0,
    }))  # fmt: skip
    output = calibrated["folder"] / "exported" / "saved_model"
    code = export.main(["--weights", str(weights), "--format", "saved_model", "--output", str(output), "--no-verify"])
    assert code == 0
    return str(output)


def test_saved_model_signature_names_and_parity(calibrated, saved_model_export):
    import tensorflow as tf

    path = pathlib.Path(saved_model_export)
    assert (path / "training_info.json").is_file()  # the metadata travels with the export
    signature = tf.saved_model.load(str(path)).signatures["serving_default"]
    assert set(signature.structured_input_signature[1]) == {"image", "camera_parameters"}
    assert set(signature.structured_outputs) == set(OUTPUT_NAMES)
    _check_parity(calibrated, str(path), "saved_model")
    # The batch size is free: two copies of the image give two copies of the detections.
    predictor = load_predictor(str(path))
    pair = predictor.predict(np.repeat(calibrated["image"], 2, axis=0), np.repeat(calibrated["camera"], 2, axis=0))
    # Float32 noise between batch positions is absolute (1.6e-3 mm seen, on translations up to 300 mm):
    # the tolerance is 1e-5 of the largest translation, as the export check measures error.
    scale = float(np.abs(pair["translations"]).max())
    np.testing.assert_allclose(pair["translations"][0], pair["translations"][1], rtol=1e-4, atol=1e-5 * scale)


@pytest.fixture(scope="module")
def onnx_export(calibrated, batch_one_saved_model):
    pytest.importorskip("tf2onnx", reason="tf2onnx not installed (pip install -e '.[deploy]')")
    pytest.importorskip("onnxruntime", reason="onnxruntime not installed (pip install -e '.[deploy]')")
    return export_model(calibrated["model"], "onnx", str(calibrated["folder"] / "model.onnx"),
                        saved_model=batch_one_saved_model)


@pytest.fixture(scope="module")
def openvino_export(calibrated, batch_one_saved_model):
    pytest.importorskip("openvino", reason="openvino not installed (pip install -e '.[deploy]')")
    return export_model(calibrated["model"], "openvino", str(calibrated["folder"] / "model.xml"),
                        saved_model=batch_one_saved_model)


@pytest.mark.large  # ~60 s: tf2onnx's graph optimisation of the frozen φ=0 graph
def test_onnx_parity_with_nms_in_the_graph(calibrated, onnx_export):
    onnx = pytest.importorskip("onnx", reason="onnx not installed (pip install -e '.[deploy]')")
    path = onnx_export
    graph = onnx.load(path).graph
    assert {node.name for node in graph.input} == {"image", "camera_parameters"}
    assert {node.name for node in graph.output} == set(OUTPUT_NAMES)
    # The NMS is ONNX's own NonMaxSuppression inside the graph (not a Loop, not left to the caller).
    op_types = {node.op_type for node in graph.node}
    assert "NonMaxSuppression" in op_types
    assert "Loop" not in op_types
    _check_parity(calibrated, path, "onnx")


@pytest.mark.large  # ~70 s: OpenVINO's TensorFlow frontend reading the SavedModel
def test_openvino_parity(calibrated, openvino_export):
    path = openvino_export
    assert pathlib.Path(path).with_suffix(".bin").is_file()
    import openvino

    operations = openvino.Core().read_model(path).get_ops()
    assert any(operation.get_type_name().startswith("NonMaxSuppression") for operation in operations)
    assert not any(operation.get_type_name() == "Loop" for operation in operations)
    top_k = [operation for operation in operations if operation.get_type_name() == "TopK"]
    assert top_k and not any(operation.get_attributes()["stable"] for operation in top_k)
    _check_parity(calibrated, path, "openvino")


@pytest.fixture(scope="module")
def tflite_export(calibrated, batch_one_saved_model):
    return export_model(calibrated["model"], "tflite", str(calibrated["folder"] / "model.tflite"),
                        saved_model=batch_one_saved_model)


def test_tflite_parity(calibrated, tflite_export):
    _check_parity(calibrated, tflite_export, "tflite")


def test_verify_loads_the_export_back_and_refuses_a_different_model(calibrated, tflite_export):
    """export.py's check: the export against its own Keras model passes with every detection compared;
    against the model with its box regression shifted it fails (the export still has the old boxes)."""
    image, camera = calibrated["image"][0], calibrated["camera"][0]
    report = verify(calibrated["model"], tflite_export, "tflite", image=image, camera=camera)
    assert report["detections"] == calibrated["count"]
    layer = calibrated["training_model"].get_layer("box_net_predict")  # shared with the prediction model
    weights = layer.get_weights()
    layer.set_weights([*weights[:-1], weights[-1] + 0.5])
    try:
        with pytest.raises(ExportError, match="parity"):
            verify(calibrated["model"], tflite_export, "tflite", image=image, camera=camera)
    finally:
        layer.set_weights(weights)
    assert not issubclass(ParityError, ExportError)  # verify turns the check's error into the export's


def test_the_default_parity_image_is_smooth_noise_a_trained_model_does_not_saturate_on():
    """A trained demo model on per-pixel uniform noise gave dozens of detections at scores of exactly 1.0,
    kept in an arbitrary order, and failed a correct SavedModel's check ("boxes differ by 1"). The
    default image is noise on a 16-px grid, upsampled: neighbouring pixels differ by about 255 / 3 / 16
    on average (per-pixel uniform noise: 255 / 3 = 85), in [0, 255], the same for the same seed."""
    image, camera = parity_inputs(128)
    again, _ = parity_inputs(128)
    other, _ = parity_inputs(128, seed=1)
    assert image.shape == (1, 128, 128, 3) and image.dtype == np.float32
    assert image.min() >= 0.0 and image.max() <= 255.0 and image.std() > 20  # not a flat image
    neighbour = np.abs(np.diff(image[0], axis=1)).mean()
    assert 1.0 < neighbour < 12.0, neighbour
    np.testing.assert_array_equal(image, again)
    assert np.abs(image - other).mean() > 20
    np.testing.assert_allclose(camera[0, 5], 128 / 640)  # image scale of the Linemod-sized camera


def _inference_matches_keras(calibrated, path, output, extra=()):
    reference = calibrated["reference"]
    kept = reference["labels"][0] >= 0
    inference.main(["--weights", path, "--input", str(calibrated["images"]), "--camera", CAMERA_ARGUMENT,
                    "--output", str(output), "--no-progress", *extra])
    record = json.loads((output / inference.JSONL_NAME).read_text().splitlines()[0])
    assert sorted(record["labels"]) == sorted(reference["labels"][0][kept].tolist())
    np.testing.assert_allclose(
        np.sort(np.ravel(record["translations"])), np.sort(reference["translations"][0][kept].ravel()),
        rtol=0, atol=PARITY_RTOL * np.abs(reference["translations"][0][kept]).max(),
    )


def test_inference_runs_the_saved_model(calibrated, saved_model_export, tmp_path):
    """inference.py on the SavedModel (TensorFlow, no Keras; metadata from the copied
    training_info.json) gives the Keras model's detections and poses."""
    _inference_matches_keras(calibrated, saved_model_export, tmp_path / "out")


@pytest.mark.large
def test_inference_runs_onnx_and_openvino(calibrated, onnx_export, openvino_export, tmp_path):
    """inference.py on the ONNX file (ONNX Runtime) and the OpenVINO IR gives the Keras poses."""
    extra = ["--models-info", str(_models_info(tmp_path))]
    _inference_matches_keras(calibrated, onnx_export, tmp_path / "onnx", extra)
    _inference_matches_keras(calibrated, openvino_export, tmp_path / "openvino", extra)


def _models_info(folder):
    path = folder / "models_info.json"
    box = {"diameter": 100.0, "min_x": -40.0, "min_y": -40.0, "min_z": -40.0, "size_x": 80.0, "size_y": 80.0,
           "size_z": 80.0}
    path.write_text(json.dumps({"1": box, "5": box, "6": box}))
    return path


def test_export_replaces_only_with_overwrite_and_keeps_the_old_export_on_failure(calibrated, saved_model_export,
                                                                                  monkeypatch):  # fmt: skip
    folder = calibrated["folder"] / "users_folder"
    folder.mkdir()
    (folder / "notes.txt").write_text("precious")
    with pytest.raises(outputs.OutputError, match="users_folder"):
        export_model(calibrated["model"], "saved_model", str(folder))
    assert (folder / "notes.txt").read_text() == "precious"
    # The SavedModel writer itself is tested above; here a copy of its export stands in for it
    # (the dispatcher's staging and replacing are what is checked).
    monkeypatch.setattr(saved_model_module, "export_saved_model",
                        lambda model, path: shutil.copytree(saved_model_export, path))
    export_model(calibrated["model"], "saved_model", str(folder), overwrite=True)
    assert not (folder / "notes.txt").exists()
    assert is_previous_export(str(folder), "saved_model")
    before = sorted(p.name for p in folder.iterdir())

    def crash(*args, **kwargs):
        raise RuntimeError("converter crashed midway")

    monkeypatch.setattr(saved_model_module, "export_saved_model", crash)
    with pytest.raises(RuntimeError, match="midway"):
        export_model(calibrated["model"], "saved_model", str(folder))
    assert sorted(p.name for p in folder.iterdir()) == before
    _check_parity(calibrated, str(folder), None)
