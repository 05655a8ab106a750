"""runtime.export.common: which format takes which precision, where an export goes, what counts as a
previous export, and the NMS threshold an export keeps."""
import pytest

from runtime.export.common import (
    EXPORT_SCORE_THRESHOLD,
    FORMATS,
    INT8_FORMATS,
    PRECISIONS,
    QuantizationError,
    check_precision,
    default_output,
    graph_score_threshold,
    is_previous_export,
    resolve_output,
)


@pytest.mark.parametrize("export_format", ["saved_model", "tflite", "onnx"])
@pytest.mark.parametrize("precision", ["bf16", "int8"])
def test_only_openvino_takes_bf16_and_int8(export_format, precision):
    with pytest.raises(QuantizationError, match=f"--format {export_format} exports f32 only"):
        check_precision(export_format, precision)
    for supported in PRECISIONS:
        check_precision("openvino", supported)
    assert INT8_FORMATS == ("openvino",)


@pytest.mark.parametrize("export_format", ["openvino", "onnx", "tflite"])
def test_output_without_the_format_extension_is_a_folder(tmp_path, export_format):
    """``--output DIR`` for a DIR that does not exist yet: OpenVINO would refuse an .xml path without .xml."""
    extension = {"openvino": ".xml", "onnx": ".onnx", "tflite": ".tflite"}[export_format]
    weights = str(tmp_path / "phi_0_best.weights.h5")
    target = tmp_path / "exports" / "int8"
    assert resolve_output(str(target), export_format, weights) == str(target / f"phi_0_best{extension}")
    named = str(tmp_path / f"model{extension}")
    assert resolve_output(named, export_format, weights) == named
    assert resolve_output(str(target), export_format) == str(target / f"model{extension}")


def test_default_output_sits_beside_the_weights():
    assert default_output("runs/phi_0_best.weights.h5", "saved_model") == "runs/phi_0_best_saved_model"
    assert default_output("runs/phi_0_best.keras", "onnx") == "runs/phi_0_best.onnx"
    assert default_output("original.h5", "openvino") == "original.xml"
    assert set(FORMATS) == {"saved_model", "tflite", "onnx", "openvino"}


def test_a_previous_export_is_recognised_by_its_contents(tmp_path):
    tflite = tmp_path / "m.tflite"
    tflite.write_bytes(b"\x1c\x00\x00\x00TFL3" + bytes(8))
    assert is_previous_export(str(tflite), "tflite")
    assert not is_previous_export(str(tflite), "onnx")  # the wrong extension
    onnx = tmp_path / "m.onnx"
    onnx.write_bytes(b"\x08\x08\x12\x07tf2onnx")  # field 1 (ir_version) first
    assert is_previous_export(str(onnx), "onnx")
    saved = tmp_path / "saved"
    saved.mkdir()
    (saved / "saved_model.pb").write_bytes(b"")
    (saved / "training_info.json").write_text("{}")
    assert is_previous_export(str(saved), "saved_model")
    (saved / "notes.txt").write_text("someone else's")
    assert not is_previous_export(str(saved), "saved_model")


def test_the_graph_threshold_is_low_unless_asked():
    assert graph_score_threshold(0.5) == EXPORT_SCORE_THRESHOLD == 0.01
    assert graph_score_threshold(0.005) == 0.005  # a run below the default keeps its own
    assert graph_score_threshold(0.5, requested=0.3) == 0.3
