"""runtime.loading, the one path from a file to a model: which backend reads which file, the settings it
takes from training_info.json, the errors that name the file, and the metadata an export gets."""
import json
import os
import zipfile

import h5py
import numpy as np
import pytest

from runtime.loading import (
    backend_for_path,
    copy_training_info,
    export_training_info,
    load_keras_model,
    load_predictor,
)
from runtime.metadata import record_onnx_threshold
from runtime.predictors import ModelLoadError
from tests.conftest import ORIGINAL_WEIGHTS
from tests.runtime_models import constant_image, tiny_onnx
from weights.formats import ModelFormatError

CAMERA = np.zeros((1, 6), np.float32)


def _info(folder, **changes):
    data = {"phi": 0, "input_size": 128, "num_classes": 1, "score_threshold": 0.5, **changes}
    (folder / "training_info.json").write_text(json.dumps(data))


@pytest.mark.parametrize(("name", "backend"), [
    ("m.keras", "keras"), ("m.weights.h5", "keras"), ("ORIGINAL.H5", "keras"), ("m.onnx", "onnx"),
    ("m.xml", "openvino"), ("m.tflite", "tflite"),
])  # fmt: skip
def test_backend_follows_the_extension(tmp_path, name, backend):
    (tmp_path / name).write_bytes(b"")
    assert backend_for_path(tmp_path / name) == backend


def test_backend_refusals_name_the_file(tmp_path):
    (tmp_path / "saved").mkdir()
    (tmp_path / "saved" / "saved_model.pb").write_bytes(b"")
    assert backend_for_path(tmp_path / "saved") == "saved_model"
    with pytest.raises(ModelLoadError, match="a directory but not a SavedModel"):
        backend_for_path(tmp_path)
    (tmp_path / "m.pt").write_bytes(b"")
    with pytest.raises(ModelLoadError, match=r"m.pt: unknown model format"):
        backend_for_path(tmp_path / "m.pt")
    with pytest.raises(FileNotFoundError, match="model not found"):
        backend_for_path(tmp_path / "absent.onnx")


def test_keras_files_that_cannot_be_read_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="weights not found"):
        load_keras_model(tmp_path / "absent.keras")
    (tmp_path / "cut.keras").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ModelLoadError, match=r"cut.keras: a truncated or damaged .keras archive \(14 bytes"):
        load_keras_model(tmp_path / "cut.keras")
    h5py.File(tmp_path / "m.weights.h5", "w").close()  # a complete HDF5 file, without a φ to build
    with pytest.raises(ModelLoadError, match=r"m.weights.h5: a weights file needs --phi and --num-classes"):
        load_keras_model(tmp_path / "m.weights.h5")
    _info(tmp_path)
    with pytest.raises(ModelLoadError, match="says num_classes = 1, but 4 was asked for"):
        load_keras_model(tmp_path / "m.weights.h5", num_classes=4)


def test_an_exports_threshold_comes_from_the_run_and_never_goes_below_its_own(tmp_path):
    """The tiny model scores every image with its mean, so a constant image is a detection of that score."""
    pytest.importorskip("onnxruntime")
    path = str(tiny_onnx(tmp_path / "model.onnx"))
    record_onnx_threshold(path, 0.3)
    assert load_predictor(path).effective_score_threshold == 0.3  # no training_info.json: the graph's
    _info(tmp_path, score_threshold=0.6)
    predictor = load_predictor(path)
    assert predictor.effective_score_threshold == 0.6  # the run's, as its Keras weights use it
    assert predictor.predict(constant_image(0.5), CAMERA)["labels"].tolist() == [[-1]]
    assert predictor.predict(constant_image(0.7), CAMERA)["labels"].tolist() == [[0]]
    assert load_predictor(path, score_threshold=0.4).predict(constant_image(0.5), CAMERA)["labels"].tolist() == [[0]]
    with pytest.raises(ModelLoadError, match="score threshold 0.1 is below the export's own NMS score threshold 0.3"):
        load_predictor(path, score_threshold=0.1)
    _info(tmp_path, score_threshold=0.2)
    assert load_predictor(path).effective_score_threshold == 0.3  # a run below the export's: the export's


def test_export_training_info_copies_the_runs_with_the_exports_changes(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "m.weights.h5").write_bytes(b"")
    _info(tmp_path / "run", score_threshold=0.4)
    written = export_training_info(tmp_path / "run" / "m.weights.h5", tmp_path / "m.onnx", 128, precision="f32",
                                   score_threshold=0.45)  # fmt: skip
    data = json.loads((tmp_path / "training_info.json").read_text())
    assert written == str(tmp_path / "training_info.json")
    assert (data["phi"], data["num_classes"], data["score_threshold"], data["precision"]) == (0, 1, 0.45, "f32")
    assert export_training_info(tmp_path / "run" / "m.weights.h5", tmp_path / "m.onnx", 128) is None  # never replaced
    (tmp_path / "bare").mkdir()
    (tmp_path / "bare" / "m.weights.h5").write_bytes(b"")
    assert copy_training_info(tmp_path / "bare" / "m.weights.h5", tmp_path / "bare" / "m.onnx") is None  # none to copy


def test_export_training_info_of_the_originals_file_is_the_converted_one(tmp_path):
    original = ORIGINAL_WEIGHTS / "original_phi0_1class.h5"
    if not original.is_file():
        pytest.skip(f"original weights fixture not found at {ORIGINAL_WEIGHTS}")
    (tmp_path / "saved_model").mkdir()
    written = export_training_info(str(original), str(tmp_path / "saved_model"), 512, score_threshold=0.01)
    data = json.loads((tmp_path / "saved_model" / "training_info.json").read_text())
    assert written.endswith("training_info.json")
    assert (data["phi"], data["num_classes"], data["input_size"]) == (0, 1, 512)
    assert data["original_bifpn_outputs"] is True and data["converted_from"] == os.path.abspath(original)
    assert data["score_threshold"] == 0.01


def _hdf5(path):
    with h5py.File(path, "w") as file:
        file.create_dataset("weights", data=np.arange(500, dtype=np.float32))
    return path


def test_a_misnamed_keras_file_says_what_it_is_before_anything_is_built(tmp_path):
    _hdf5(tmp_path / "m.keras")
    with pytest.raises(ModelFormatError) as raised:
        load_keras_model(tmp_path / "m.keras")
    assert str(raised.value) == f"{tmp_path / 'm.keras'} is an HDF5 weights file, not a .keras archive: rename it m.weights.h5"
    with zipfile.ZipFile(tmp_path / "model.h5", "w") as archive:
        archive.writestr("config.json", "{}")
    with pytest.raises(ModelFormatError, match="model.h5 is a .keras archive, not an HDF5 weights file: rename it model.keras"):
        load_keras_model(tmp_path / "model.h5", phi=0, num_classes=1)
    data = _hdf5(tmp_path / "original.h5").read_bytes()
    (tmp_path / "original.h5").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFormatError, match=rf"original.h5: a truncated HDF5 file \({len(data) // 2} bytes of the "
                                               rf"{len(data)} its header records\)"):  # fmt: skip
        load_keras_model(tmp_path / "original.h5", phi=0, num_classes=1)


def _one_line(error):
    message = str(error.value)
    assert "\n" not in message and "Traceback" not in message
    return message


@pytest.mark.parametrize(("name", "runtime_module", "message"), [
    ("cut.onnx", "onnxruntime", r"cut.onnx: an ONNX model, truncated \(9 bytes; field 7 declares 64 bytes at byte 4"),
    ("lone.xml", "openvino", r"lone.xml: its weights file lone.bin is missing"),
    ("cut.tflite", "tensorflow", r"cut.tflite: a truncated or damaged TFLite model \(16 bytes; "),
    ("saved", "tensorflow", r"saved: a SavedModel without its variables/ folder"),
])  # fmt: skip
def test_every_export_format_names_a_truncated_or_incomplete_file(tmp_path, name, runtime_module, message):
    """Each backend's loader runs the same checks, so a bad file never reaches its runtime."""
    pytest.importorskip(runtime_module)
    (tmp_path / "cut.onnx").write_bytes(b"\x08\x07\x3a\x40graph")
    (tmp_path / "lone.xml").write_text('<?xml version="1.0"?>\n<net name="n" version="11"><layers><layer id="0" '
                                       'type="Const"><data offset="0" size="8"/></layer></layers></net>')  # fmt: skip
    (tmp_path / "cut.tflite").write_bytes(b"\x1c\x00\x00\x00TFL3" + b"\x00" * 8)
    (tmp_path / "saved").mkdir()
    (tmp_path / "saved" / "saved_model.pb").write_bytes(b"\x08\x01\x12\x02ab")
    with pytest.raises(ModelFormatError, match=message) as raised:
        load_predictor(tmp_path / name)
    assert _one_line(raised).startswith(str(tmp_path / name))


def test_a_runtimes_own_refusal_is_one_line_that_names_the_file(tmp_path):
    """Files that pass the cheap checks but that the runtime refuses: its message, on one line."""
    pytest.importorskip("onnxruntime")
    (tmp_path / "bad.onnx").write_bytes(b"\x08\x07\x3a\x03abc")  # a graph field holding no graph
    with pytest.raises(ModelLoadError, match=r"bad.onnx: ONNX Runtime cannot load it: .*INVALID_PROTOBUF") as raised:
        load_predictor(tmp_path / "bad.onnx")
    _one_line(raised)
    pytest.importorskip("openvino")
    (tmp_path / "bad.xml").write_text(
        '<?xml version="1.0"?>\n<net name="n" version="11"><layers><layer id="0" name="c" type="Bogus" version="opset1">'
        '<data element_type="f32" shape="2" offset="0" size="8"/><output><port id="0" precision="FP32"><dim>2</dim>'
        '</port></output></layer><layer id="1" name="r" type="Result" version="opset1"><input><port id="0"><dim>2</dim>'
        '</port></input></layer></layers><edges><edge from-layer="0" from-port="0" to-layer="1" to-port="0"/></edges></net>'
    )  # fmt: skip
    (tmp_path / "bad.bin").write_bytes(b"\x00" * 8)
    with pytest.raises(ModelLoadError, match=r"bad.xml: OpenVINO cannot load it: .*Bogus") as raised:
        load_predictor(tmp_path / "bad.xml")
    _one_line(raised)


def test_another_input_size_loads_the_same_weights_with_a_warning_about_depth(tmp_path, capsys):
    """Fully convolutional: weights trained at 128 run at 256 (the custom-objects demo evaluates its
    320x240-trained model on 640x480 photos so). The warning gives the factor the depths assume."""
    import model as model_lib

    trained, _ = model_lib.build_EfficientPose(0, 1, input_size=128)
    trained.save_weights(tmp_path / "m.weights.h5")  # as train.py writes them: the training model's
    _info(tmp_path, input_size=128)
    loaded = load_keras_model(tmp_path / "m.weights.h5", input_size=256)
    assert tuple(loaded.inputs[0].shape[1:3]) == (256, 256)
    trained_values = {w.path: w.numpy() for w in trained.weights}
    shared = [w for w in loaded.weights if w.path in trained_values]
    assert len(shared) > 300
    for weight in shared:
        np.testing.assert_array_equal(weight.numpy(), trained_values[weight.path])
    warning = capsys.readouterr().err
    assert "trained at input 128 and runs at 256" in warning and "images 2x larger" in warning
    load_keras_model(tmp_path / "m.weights.h5")  # the recorded size: no warning
    assert "warning" not in capsys.readouterr().err
