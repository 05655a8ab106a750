"""weights.formats: every model-file format has a named error for truncated, misnamed and incomplete
files, read from a few fabricated bytes (no TensorFlow: each check only reads headers)."""
import os
import subprocess
import sys
import zipfile

import h5py
import numpy as np
import pytest

from tests.conftest import REPO_ROOT
from weights.formats import (
    ModelFormatError,
    ModelLoadError,
    check_model_file,
    hdf5_end_of_file,
    protobuf_fields,
    renamed,
)

# ModelProto: ir_version = 7 (field 1, varint), graph (field 7, 3 bytes).
ONNX_BYTES = b"\x08\x07" + b"\x3a\x03abc"
# SavedModel: saved_model_schema_version = 1 (field 1), meta_graphs (field 2, 2 bytes).
SAVED_MODEL_BYTES = b"\x08\x01" + b"\x12\x02ab"
OPENVINO_XML = ('<?xml version="1.0"?>\n<net name="tiny" version="11"><layers><layer id="0" name="c" type="Const" '
                'version="opset1"><data element_type="f32" shape="2" offset="0" size="8"/></layer></layers></net>\n')  # fmt: skip


def _keras_archive(path):
    with zipfile.ZipFile(path, "w") as archive:
        for name in ("metadata.json", "config.json"):
            archive.writestr(name, "{}")
        archive.writestr("model.weights.h5", b"\0" * 2000)
    return path


def _hdf5(path, libver="earliest"):
    with h5py.File(path, "w", libver=libver) as file:
        file.create_dataset("weights", data=np.arange(2000, dtype=np.float32))
    return path


def _tflite(buffer_bytes=200):
    """A TFLite flatbuffer (Model{version 3, buffers [Buffer{data}]}, identifier TFL3) written by the
    flatbuffers library itself; it writes back to front, so the weights buffer ends the file."""
    flatbuffers = pytest.importorskip("flatbuffers")
    builder = flatbuffers.Builder(0)
    data = builder.CreateByteVector(bytes(range(256))[:buffer_bytes])
    builder.StartObject(3)
    builder.PrependUOffsetTRelativeSlot(0, data, 0)
    buffer = builder.EndObject()
    builder.StartVector(4, 1, 4)
    builder.PrependUOffsetTRelative(buffer)
    buffers = builder.EndVector()
    builder.StartObject(8)
    builder.PrependUint32Slot(0, 3, 0)
    builder.PrependUOffsetTRelativeSlot(4, buffers, 0)
    builder.Finish(builder.EndObject(), file_identifier=b"TFL3")
    return bytes(builder.Output())


def _cut(path, keep):
    """Keeps the first ``keep`` bytes of the file (negative: drops the last ones); returns the old size."""
    data = path.read_bytes()
    path.write_bytes(data[:keep])
    return len(data)


def test_complete_files_of_every_kind_pass(tmp_path):
    (tmp_path / "m.onnx").write_bytes(ONNX_BYTES)
    (tmp_path / "m.tflite").write_bytes(_tflite())
    (tmp_path / "m.xml").write_text(OPENVINO_XML)
    (tmp_path / "m.bin").write_bytes(b"\0" * 8)
    saved = tmp_path / "saved"
    (saved / "variables").mkdir(parents=True)
    (saved / "saved_model.pb").write_bytes(SAVED_MODEL_BYTES)
    (saved / "variables" / "variables.index").write_bytes(b"index")
    (saved / "variables" / "variables.data-00000-of-00001").write_bytes(b"data")
    expected = {"m.keras": "keras", "m.weights.h5": "hdf5", "m.onnx": "onnx", "m.tflite": "tflite", "m.xml": "openvino",
                "saved": "saved_model"}  # fmt: skip
    _keras_archive(tmp_path / "m.keras")
    _hdf5(tmp_path / "m.weights.h5")
    assert {name: check_model_file(tmp_path / name) for name in expected} == expected


def test_the_error_is_a_model_load_error_and_a_value_error():
    assert issubclass(ModelFormatError, ModelLoadError) and issubclass(ModelFormatError, ValueError)
    import runtime.predictors

    assert runtime.predictors.ModelLoadError is ModelLoadError  # one class, re-exported


@pytest.mark.parametrize(("name", "content", "message"), [
    ("m.onnx", ONNX_BYTES[:6], r"m.onnx: an ONNX model, truncated \(6 bytes; field 7 declares 3 bytes at byte 4"),
    ("m.onnx", b"my thesis, chapter 1", r"m.onnx: not an ONNX model \(not a protobuf message"),
    ("m.onnx", b"", r"m.onnx: an empty file \(0 bytes\), not an ONNX model"),
    ("m.keras", b"PK\x03\x04 cut", r"m.keras: a truncated or damaged .keras archive \(8 bytes"),
    ("m.keras", b"PK\x03", r"m.keras: a .keras archive, truncated \(3 bytes\)"),
    ("m.keras", b"my thesis", r"m.keras: not a .keras archive \(a .keras archive is a zip file"),
    ("m.weights.h5", b"\x89HDF\r", r"m.weights.h5: an HDF5 weights file, truncated \(5 bytes\)"),
    ("m.weights.h5", b"my thesis", r"m.weights.h5: not an HDF5 file"),
    ("m.tflite", b"\x1c\x00\x00\x00TF", r"m.tflite: not a TFLite model \(a TFLite model carries 'TFL3' at byte 4"),
    ("m.xml", b'<?xml version="1.0"?>\n<net name="tiny"><layers>',
     r"m.xml: a truncated or damaged OpenVINO .xml \(no element found: line 2"),
    ("m.xml", b'<?xml version="1.0"?>\n<html></html>', r"m.xml: an XML file but not an OpenVINO IR \(its root element is <html>"),
    ("m.pt", b"PK\x03\x04", r"m.pt: unknown model format .*; it is a .keras archive: rename it m.keras$"),
])  # fmt: skip
def test_truncated_and_foreign_files_are_named_with_what_is_wrong(tmp_path, name, content, message):
    (tmp_path / name).write_bytes(content)
    with pytest.raises(ModelFormatError, match=message):
        check_model_file(tmp_path / name)


@pytest.mark.parametrize(("name", "make", "message"), [
    ("m.keras", _hdf5, "m.keras is an HDF5 weights file, not a .keras archive: rename it m.weights.h5"),
    ("m.h5", _keras_archive, "m.h5 is a .keras archive, not an HDF5 weights file: rename it m.keras"),
    ("phi_0_best.weights.h5", _keras_archive,
     "phi_0_best.weights.h5 is a .keras archive, not an HDF5 weights file: rename it phi_0_best.keras"),
    ("m.onnx", _hdf5, "m.onnx is an HDF5 weights file, not an ONNX model: rename it m.weights.h5"),
    ("m.tflite", _keras_archive, "m.tflite is a .keras archive, not a TFLite model: rename it m.keras"),
])  # fmt: skip
def test_a_misnamed_file_says_what_it_is_and_what_to_rename_it_to(tmp_path, name, make, message):
    make(tmp_path / name)
    with pytest.raises(ModelFormatError) as raised:
        check_model_file(tmp_path / name)
    assert str(raised.value) == f"{tmp_path / name} {message.split(' ', 1)[1]}"


def test_renamed_keeps_the_stem():
    assert renamed("run/m.keras", "hdf5") == "run/m.weights.h5"
    assert renamed("run/M.WEIGHTS.H5", "keras") == "run/M.keras"
    assert renamed("m.v2.pt", "tflite") == "m.v2.tflite"


def test_a_truncated_keras_archive_or_one_without_config_is_named(tmp_path):
    path = _keras_archive(tmp_path / "m.keras")
    size = _cut(path, -100)
    with pytest.raises(ModelFormatError, match=rf"m.keras: a truncated or damaged .keras archive \({size - 100} bytes"):
        check_model_file(path)
    with zipfile.ZipFile(tmp_path / "other.keras", "w") as archive:
        archive.writestr("notes.txt", "x")
    with pytest.raises(ModelFormatError, match=r"other.keras: a zip file but not a .keras archive \(no config.json or "
                                               r"model.weights.h5 inside\)"):  # fmt: skip
        check_model_file(tmp_path / "other.keras")


@pytest.mark.parametrize("libver", ["earliest", "latest"])  # superblock version 0, and 2 or 3
def test_a_truncated_hdf5_file_gives_both_sizes(tmp_path, libver):
    path = _hdf5(tmp_path / "m.weights.h5", libver)
    size = path.stat().st_size
    assert hdf5_end_of_file(path) == size  # h5py writes no user block and nothing after the end
    _cut(path, size - 1000)
    with pytest.raises(ModelFormatError, match=rf"m.weights.h5: a truncated HDF5 file \({size - 1000} bytes of the "
                                               rf"{size} its header records\)"):  # fmt: skip
        check_model_file(path)


def test_a_truncated_tflite_model_is_named(tmp_path):
    data = _tflite(200)
    path = tmp_path / "m.tflite"
    for keep in (len(data) - 1, len(data) - 150, 40):
        path.write_bytes(data[:keep])
        with pytest.raises(ModelFormatError, match=rf"m.tflite: a truncated or damaged TFLite model \({keep} bytes; "):
            check_model_file(path)


def test_the_protobuf_walk_reads_top_level_fields():
    assert protobuf_fields(ONNX_BYTES + b"\x72\x00") == {1, 7, 14}  # metadata_props (14), empty
    assert protobuf_fields(b"\x09" + b"\0" * 8 + b"\x15" + b"\0" * 4) == {1, 2}  # fixed64, fixed32


def test_an_openvino_xml_needs_its_bin_of_the_size_it_reads(tmp_path):
    xml = tmp_path / "model.xml"
    xml.write_text(OPENVINO_XML)
    with pytest.raises(ModelFormatError, match=r"model.xml: its weights file model.bin is missing"):
        check_model_file(xml)
    (tmp_path / "model.bin").write_bytes(b"\0" * 5)
    with pytest.raises(ModelFormatError, match=r"model.bin: truncated \(5 bytes; model.xml reads weights up to byte 8\)"):
        check_model_file(xml)


def test_a_saved_model_folder_needs_its_graph_and_every_variables_shard(tmp_path):
    saved = tmp_path / "saved"
    saved.mkdir()
    with pytest.raises(ModelFormatError, match="saved: a folder but not a SavedModel"):
        check_model_file(saved)
    (saved / "saved_model.pb").write_bytes(SAVED_MODEL_BYTES[:5])
    with pytest.raises(ModelFormatError, match=r"saved_model.pb: a SavedModel graph, truncated \(5 bytes"):
        check_model_file(saved)
    (saved / "saved_model.pb").write_bytes(SAVED_MODEL_BYTES)
    with pytest.raises(ModelFormatError, match="saved: a SavedModel without its variables/ folder"):
        check_model_file(saved)
    (saved / "variables").mkdir()
    with pytest.raises(ModelFormatError, match="saved: a SavedModel without variables/variables.index"):
        check_model_file(saved)
    (saved / "variables" / "variables.index").write_bytes(b"index")
    with pytest.raises(ModelFormatError, match="saved: a SavedModel without its weights"):
        check_model_file(saved)
    (saved / "variables" / "variables.data-00000-of-00002").write_bytes(b"data")
    with pytest.raises(ModelFormatError, match="saved: a SavedModel missing variables/variables.data-00001-of-00002"):
        check_model_file(saved)
    (saved / "variables" / "variables.data-00001-of-00002").write_bytes(b"data")
    assert check_model_file(saved) == "saved_model"
    with pytest.raises(ModelFormatError, match="saved: a folder, not an ONNX model"):
        check_model_file(saved, "onnx")


def test_absent_files_and_pipes_are_refused_without_reading(tmp_path):
    with pytest.raises(FileNotFoundError, match="model not found"):
        check_model_file(tmp_path / "absent.onnx")
    os.mkfifo(tmp_path / "pipe.onnx")  # opening it for reading would wait for a writer forever
    with pytest.raises(ModelFormatError, match="pipe.onnx: not a regular file"):
        check_model_file(tmp_path / "pipe.onnx")


def test_the_checks_import_no_tensorflow():
    code = ("import sys, weights.formats\n"
            "print(sorted(m for m in ('tensorflow', 'keras', 'h5py') if m in sys.modules))")  # fmt: skip
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, check=True,
                            timeout=120)  # fmt: skip
    assert result.stdout.strip() == "[]"
