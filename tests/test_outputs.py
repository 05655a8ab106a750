"""outputs.atomic_output and export.py never delete or overwrite what they did not write."""
import os
import pathlib
import stat
import zipfile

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
    weights = tmp_path / "model.keras"  # a complete archive by its headers, with no model inside
    with zipfile.ZipFile(weights, "w") as archive:
        archive.writestr("config.json", "{}")
        archive.writestr("model.weights.h5", "")
    with pytest.raises(SystemExit, match="my_work.*did not write"):
        export.main(["--weights", str(weights), "--format", "saved_model", "--output", str(folder)])
    assert os.listdir(folder) == ["notes.txt"]


def test_export_cli_writes_file_formats_into_an_existing_folder(tmp_path):
    folder = tmp_path / "exports"
    folder.mkdir()
    resolved = export.resolve_output(str(folder), "openvino", str(tmp_path / "phi_0_best.keras"))
    assert resolved == str(folder / "phi_0_best.xml")
    assert export.resolve_output(str(folder), "saved_model") == str(folder)


def test_write_json_atomic_replaces_the_whole_file_or_nothing(tmp_path):
    import numpy as np

    path = tmp_path / "train_state.json"
    path.write_text('{"epoch": 1}')
    outputs.write_json_atomic(str(path), {"epoch": np.int64(2), "b": np.array([0.5, 1.5]), "a": np.float32(0.25)})
    # Sorted keys, two-space indent, NumPy values as plain numbers (written out by hand).
    assert path.read_text() == '{\n  "a": 0.25,\n  "b": [\n    0.5,\n    1.5\n  ],\n  "epoch": 2\n}'
    before = path.read_bytes()
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        outputs.write_json_atomic(str(path), {"a": 1, "b": object()})
    # The failed write left the old file as it was, and no temporary file beside it.
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["train_state.json"]


# --------------------------------------------------------------------------- only regular files are read

USERS_PNG = b"\x89PNG\r\n\x1a\n" + b"the user's own picture, not matplotlib's"


def _refuse_opening(monkeypatch, forbidden):
    """Makes opening ``forbidden`` fail the test: a recogniser must not read it (a pipe would block)."""
    real_open = open

    def guarded(file, *args, **kwargs):
        assert os.path.abspath(os.fspath(file)) != os.path.abspath(forbidden), f"opened {file}"
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr("builtins.open", guarded)


def test_a_pipe_is_never_opened_to_recognise_it_and_is_refused_as_an_output(tmp_path, monkeypatch):
    pipe = tmp_path / "metrics.json"
    os.mkfifo(pipe)
    _refuse_opening(monkeypatch, pipe)
    for recognise in (outputs.is_json_with_keys(("settings",)), outputs.is_matplotlib_png, outputs.starts_with_line("a")):
        assert recognise(str(pipe)) is False
    assert outputs.read_head(str(pipe)) is None
    for overwrite in (False, True):
        with pytest.raises(outputs.OutputError, match=r"--output .*metrics.json: a named pipe \(fifo\), not a file or folder"):
            outputs.write_text(str(pipe), "{}", outputs.is_json_with_keys(("settings",)), overwrite=overwrite)
    assert stat.S_ISFIFO(os.stat(pipe).st_mode) and os.listdir(tmp_path) == ["metrics.json"]


@pytest.mark.parametrize("device", ["/dev/full", "/dev/null"])
def test_a_device_is_refused_as_an_output_even_with_overwrite(device, monkeypatch):
    """Renaming a file into place would replace the device itself, so it is refused before any reading."""
    _refuse_opening(monkeypatch, device)
    for overwrite in (False, True):
        with pytest.raises(outputs.OutputError, match=rf"--output {device}: a character device, not a file or folder"):
            outputs.check_output(device, outputs.is_json_with_keys(("settings",)), overwrite=overwrite)
    assert outputs.special_file_kind(device) == "a character device"
    assert outputs.special_file_kind("/") is None and outputs.is_json_with_keys(("a",))("/dev/zero") is False


def test_recognition_reads_at_most_the_limit(tmp_path, monkeypatch):
    monkeypatch.setattr(outputs, "RECOGNITION_LIMIT", 64)
    small, large = tmp_path / "small.json", tmp_path / "large.json"
    small.write_text('{"settings": 1, "per_object": 2}')  # 33 bytes
    large.write_text('{"settings": 1, "per_object": 2' + " " * 40 + "}")  # 73 bytes: over the limit, not ours
    recognise = outputs.is_json_with_keys(("settings", "per_object"))
    assert recognise(str(small)) is True and recognise(str(large)) is False
    assert outputs.read_head(str(large), limit=100) == large.read_bytes()


# --------------------------------------------------------------------------- the extension a command adds


def test_final_path_adds_the_extension_unless_the_name_has_it():
    assert outputs.final_path("out/curve", ".png") == "out/curve.png"
    assert outputs.final_path("out/curve.png", ".png") == "out/curve.png"
    assert outputs.final_path("out/curve.PNG", ".png") == "out/curve.PNG"
    assert outputs.final_path("out/curve.v2", ".png") == "out/curve.v2.png"
    assert outputs.final_path("out/curve", None) == "out/curve"
    assert outputs.final_path("out/plots/", ".png") == "out/plots.png"
    assert outputs.final_path(".", ".png") == "." and outputs.final_path("out/..", ".png") == "out/.."


def test_the_path_checked_is_the_path_written_with_its_extension(tmp_path):
    """``--plot curve`` beside the user's curve.png: refused before any work, naming curve.png."""
    users = tmp_path / "curve.png"
    users.write_bytes(USERS_PNG)
    with pytest.raises(outputs.OutputError, match=r"--plot .*curve.png: an existing file that this command did not write"):
        outputs.check_output(str(tmp_path / "curve"), outputs.is_matplotlib_png, option="--plot", extension=".png")
    assert users.read_bytes() == USERS_PNG
    (tmp_path / "plots").mkdir()  # an empty folder NAME, with the user's NAME.png beside it
    (tmp_path / "plots.png").write_bytes(USERS_PNG)
    with pytest.raises(outputs.OutputError, match=r"--plot .*plots.png: an existing file"):
        outputs.check_output(str(tmp_path / "plots"), outputs.is_matplotlib_png, option="--plot", extension=".png")
    assert (tmp_path / "plots.png").read_bytes() == USERS_PNG
    assert sorted(os.listdir(tmp_path)) == ["curve.png", "plots", "plots.png"]


def test_a_writer_that_adds_its_own_extension_cannot_replace_the_users_file(tmp_path):
    """The staged name was ``curve`` and matplotlib wrote ``curve.png`` beside it: nothing is moved."""
    users = tmp_path / "curve.png"
    users.write_bytes(USERS_PNG)
    (tmp_path / "plots").mkdir()
    (tmp_path / "plots.png").write_bytes(USERS_PNG)
    for name in ("curve", "plots"):
        refused = pytest.raises(outputs.OutputError, match=rf"--plot .*{name}: writing it also writes .*{name}.png, an "
                                                           r"existing file that this command did not write; nothing was")  # fmt: skip
        with refused, outputs.atomic_output(str(tmp_path / name), outputs.is_matplotlib_png, option="--plot") as staged:
            pathlib.Path(staged + ".png").write_bytes(b"new plot")
    assert users.read_bytes() == USERS_PNG and (tmp_path / "plots.png").read_bytes() == USERS_PNG
    assert sorted(os.listdir(tmp_path)) == ["curve.png", "plots", "plots.png"]  # no staging folder left


def test_a_sibling_replaces_a_previous_one_only_with_its_output(tmp_path):
    (tmp_path / "model.bin").write_text("the user's")
    refused = pytest.raises(outputs.OutputError, match="model.bin, an existing file")
    with refused, outputs.atomic_output(tmp_path / "model.xml", is_replaceable=lambda path: True) as staged:
        pathlib.Path(staged).write_text("new")
        pathlib.Path(staged[:-4] + ".bin").write_text("new")
    assert (tmp_path / "model.bin").read_text() == "the user's" and not (tmp_path / "model.xml").exists()
    with outputs.atomic_output(tmp_path / "model.xml", overwrite=True) as staged:
        pathlib.Path(staged).write_text("new")
        pathlib.Path(staged[:-4] + ".bin").write_text("new")
    assert (tmp_path / "model.bin").read_text() == "new"


def test_matplotlib_writes_exactly_the_checked_path(tmp_path):
    """The real writer: given the final path, savefig adds nothing; a rerun replaces its own PNG."""
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for _ in range(2):
        with outputs.atomic_output(str(tmp_path / "curve"), outputs.is_matplotlib_png, option="--plot",
                                   extension=".png") as staged:  # fmt: skip
            figure = plt.figure(figsize=(1, 1))
            figure.savefig(staged)
            plt.close(figure)
        assert os.listdir(tmp_path) == ["curve.png"]
        assert outputs.is_matplotlib_png(str(tmp_path / "curve.png"))
    written = outputs.write_text(str(tmp_path / "notes"), "text", extension=".txt")
    assert written == str(tmp_path / "notes.txt") and (tmp_path / "notes.txt").read_text() == "text"
