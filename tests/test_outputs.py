"""outputs.atomic_output and export.py never delete or overwrite what they did not write."""
import os
import pathlib

import pytest

import export
from core import outputs


def _unrelated_folder(tmp_path):
    folder = tmp_path / "my_work"
    folder.mkdir()
    (folder / "notes.txt").write_text("precious")
    return folder


def test_existing_unrelated_output_is_refused_and_left_untouched(tmp_path):
    folder = _unrelated_folder(tmp_path)
    with pytest.raises(outputs.OutputError, match="my_work.*--overwrite"), outputs.atomic_output(folder) as staged:
        os.mkdir(staged)
    assert (folder / "notes.txt").read_text() == "precious"
    assert sorted(os.listdir(tmp_path)) == ["my_work"]  # no staging folder left behind


def test_overwrite_replaces_and_failure_midway_keeps_the_old_output(tmp_path):
    folder = _unrelated_folder(tmp_path)
    with pytest.raises(RuntimeError), outputs.atomic_output(folder, overwrite=True) as staged:
        os.mkdir(staged)
        raise RuntimeError("converter crashed")
    assert (folder / "notes.txt").read_text() == "precious"
    with outputs.atomic_output(folder, overwrite=True) as staged:
        os.mkdir(staged)
        open(os.path.join(staged, "new.txt"), "w").close()
    assert os.listdir(folder) == ["new.txt"]


def test_siblings_move_together_and_replaceable_outputs_are_replaced(tmp_path):
    target = tmp_path / "model.xml"
    for generation in ("old", "new"):
        with outputs.atomic_output(target, is_replaceable=lambda path: True) as staged:
            pathlib.Path(staged).write_text(generation)
            pathlib.Path(staged[:-4] + ".bin").write_text(generation)
        assert target.read_text() == (tmp_path / "model.bin").read_text() == generation
    assert sorted(os.listdir(tmp_path)) == ["model.bin", "model.xml"]


@pytest.mark.parametrize("path", [".", "~"])
def test_current_and_home_folders_are_never_replaced(path):
    with pytest.raises(outputs.OutputError, match="refusing"):
        outputs.check_output(os.path.expanduser(path), overwrite=True)


def test_unwritable_or_file_parent_is_refused_before_work(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(outputs.OutputError, match="is a file, not a folder"):
        outputs.check_output(blocker / "sub" / "model.onnx")


def test_previous_exports_are_recognised_by_their_signature(tmp_path):
    tflite = tmp_path / "model.tflite"
    tflite.write_bytes(b"\x1c\x00\x00\x00TFL3rest")
    assert export.is_previous_export(str(tflite), "tflite")
    fake = tmp_path / "notes.tflite"
    fake.write_text("my thesis")
    assert not export.is_previous_export(str(fake), "tflite")
    saved = tmp_path / "saved"
    (saved / "variables").mkdir(parents=True)
    (saved / "saved_model.pb").write_bytes(b"")
    assert export.is_previous_export(str(saved), "saved_model")
    (saved / "thesis.tex").write_text("")
    assert not export.is_previous_export(str(saved), "saved_model")


def test_export_cli_refuses_an_unrelated_folder_before_loading_the_model(tmp_path):
    folder = _unrelated_folder(tmp_path)
    with pytest.raises(SystemExit, match="my_work.*did not write"):
        export.main(["--weights", str(tmp_path / "absent.keras"), "--format", "saved_model",
                     "--output", str(folder)])
    assert os.listdir(folder) == ["notes.txt"]


def test_export_cli_writes_file_formats_into_an_existing_folder(tmp_path):
    folder = tmp_path / "exports"
    folder.mkdir()
    resolved = export.resolve_output(str(folder), "openvino", str(tmp_path / "phi_0_best.keras"))
    assert resolved == str(folder / "phi_0_best.xml")
    assert export.resolve_output(str(folder), "saved_model") == str(folder)
