"""Every command fails early and clearly on bad input: exit code 1, one message naming the file or
option, no traceback; and no command deletes or overwrites what it did not write."""
import subprocess
import sys

import pytest

import synthesize
from tests.conftest import REPO_ROOT


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad_input")
    dataset = root / "occlusion"
    synthesize.synthesize(dataset, layout="occlusion", num_objects=2, num_images=2, seed=0, train_fraction=0.5,
                          width=160, height=120)  # fmt: skip
    text = root / "notes.weights.h5"
    text.write_text("not an HDF5 file")
    keras_file = root / "truncated.keras"
    keras_file.write_bytes(b"PK\x03\x04 truncated")
    video = root / "clip.mp4"
    video.write_text("not a video")
    precious = root / "my_work"
    precious.mkdir()
    (precious / "thesis.tex").write_text("precious")
    return {"root": root, "dataset": dataset, "text": text, "keras": keras_file, "video": video, "precious": precious}


def _fails_cleanly(arguments, expected):
    result = subprocess.run([sys.executable, *arguments], cwd=REPO_ROOT, capture_output=True, text=True,
                            timeout=300, check=False)  # fmt: skip
    assert result.returncode == 1, (result.returncode, result.stderr[-2000:])
    assert "Traceback" not in result.stderr, result.stderr[-2000:]
    assert expected in result.stderr, result.stderr[-2000:]
    return result


def _untouched(files):
    assert [path.name for path in files["precious"].iterdir()] == ["thesis.tex"]
    assert (files["precious"] / "thesis.tex").read_text() == "precious"


CASES = {
    "train": [
        (["occlusion", "{root}/absent"], "{root}/absent"),
        (["--weights", "{root}/absent.h5", "occlusion", "{dataset}"], "--weights {root}/absent.h5"),
        (["--resume", "{root}/absent", "occlusion", "{dataset}"], "--resume {root}/absent"),
        (["--weights", "{text}", "--steps", "1", "--epochs", "1", "occlusion", "{dataset}"], "notes.weights.h5"),
        (["--phi", "9", "occlusion", "{dataset}"], "--phi"),
    ],
    "evaluate": [
        (["--weights", "{root}/absent.weights.h5", "occlusion", "{dataset}"], "{root}/absent.weights.h5"),
        (["--weights", "{text}", "--phi", "0", "occlusion", "{dataset}"], "notes.weights.h5"),
        (["--weights", "{text}", "--output", "{precious}", "occlusion", "{dataset}"], "--output {precious}"),
        (["--weights", "{text}", "--output", "{text}/x.json", "occlusion", "{dataset}"], "is a file, not a folder"),
    ],
    "inference": [
        (["--weights", "{root}/absent.keras", "--input", "{dataset}/data/02/rgb", "--camera", "1,1,1,1", "--output", "{root}/o1"],
         "--weights {root}/absent.keras"),
        (["--weights", "{keras}", "--input", "{video}", "--camera", "1,1,1,1", "--models-info",
          "{dataset}/models/models_info.yml", "--output", "{root}/o2"], "truncated.keras"),
        (["--weights", "{keras}", "--input", "{video}", "--camera", "1,1,1,1", "--output", "{precious}"], "{precious}"),
    ],
    "export": [
        (["--weights", "{keras}", "--format", "saved_model", "--output", "{precious}"], "{precious}"),
        (["--weights", "{keras}", "--format", "onnx", "--verify-image", "{root}/absent.png"], "--verify-image"),
        (["--weights", "{keras}", "--format", "onnx", "--output", "{root}/model.onnx"], "truncated.keras"),
        (["--weights", "{keras}", "--format", "pdf"], "--format"),
        (["--weights", "{keras}", "--format", "onnx", "--output", "{text}/model.onnx"], "is a file, not a folder"),
    ],
    "debug": [
        (["--out", "{precious}", "occlusion", "{dataset}"], "--out {precious}"),
        (["--out", "{root}/d1", "occlusion", "{root}/absent"], "{root}/absent"),
        (["--phi", "9", "occlusion", "{dataset}"], "--phi"),
    ],
    "benchmark": [
        (["--output", "{precious}"], "--output {precious}"),
        (["--objects", "0", "--output", "{root}/b1"], "--objects"),
        (["--weights", "{text}", "--output", "{root}/b2"], "notes.weights.h5"),
    ],
    "synthesize": [
        (["--out", "{precious}", "--num-images", "2"], "{precious}"),
        (["--out", "{root}/s1", "--models", "{root}/absent_models"], "{root}/absent_models"),
        (["--out", "{root}/s2", "--camera", "1,2,3"], "--camera"),
        (["--out", "{text}/s3", "--num-images", "2"], "is a file, not a folder"),
    ],
    "convert_weights": [
        (["{text}", "--phi", "0", "--num-classes", "1", "--output", "{root}/c.weights.h5"], "notes.weights.h5: not an HDF5"),
        (["{text}", "--phi", "0", "--num-classes", "1", "--output", "{root}/c.h5"], "must end with .weights.h5"),
        (["{text}", "--phi", "0", "--num-classes", "1", "--output", "{precious}/../my_work"], "my_work"),
    ],
}


@pytest.mark.parametrize("command, index", [(command, index) for command, cases in CASES.items()
                                            for index in range(len(cases))])  # fmt: skip
def test_bad_input_fails_with_one_clear_line(files, command, index):
    arguments, expected = CASES[command][index]
    names = {key: str(value) for key, value in files.items()}
    _fails_cleanly([f"{command}.py", *[argument.format(**names) for argument in arguments]], expected.format(**names))
    _untouched(files)


def test_inference_names_a_video_it_cannot_open(files, tmp_path):
    """The video-opening error, with a model that loads (a fresh one, saved as .keras)."""
    import model as model_lib

    _, prediction_model = model_lib.build_EfficientPose(0, 2, input_size=128)
    weights = tmp_path / "fresh.keras"
    prediction_model.save(weights)
    _fails_cleanly(["inference.py", "--weights", str(weights), "--input", str(files["video"]), "--camera",
                    "572.4,573.6,325.3,242.0", "--models-info", str(files["dataset"] / "models" / "models_info.yml"),
                    "--output", str(tmp_path / "out")], "clip.mp4: cannot open video")  # fmt: skip
    assert not (tmp_path / "out").exists()


def test_debug_flag_shows_the_traceback(files):
    result = subprocess.run([sys.executable, "evaluate.py", "--debug", "--weights", str(files["text"]), "--phi", "0",
                             "occlusion", str(files["dataset"])], cwd=REPO_ROOT, capture_output=True, text=True,
                            timeout=300, check=False)  # fmt: skip
    assert result.returncode == 1 and "Traceback" in result.stderr


def test_synthesize_refuses_an_unrelated_folder_and_replaces_its_own(files, tmp_path):
    _fails_cleanly(["synthesize.py", "--out", str(files["precious"]), "--num-images", "2"], str(files["precious"]))
    _untouched(files)
    out = tmp_path / "dataset"
    for _ in range(2):  # the second run replaces the dataset the first one wrote
        result = subprocess.run([sys.executable, "synthesize.py", "--out", str(out), "--num-images", "2", "--quiet",
                                 "--width", "160", "--height", "120"], cwd=REPO_ROOT, capture_output=True, text=True,
                                timeout=300, check=False)  # fmt: skip
        assert result.returncode == 0, result.stderr
    assert (out / "models").is_dir() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("module", ["synthesize", "train", "evaluate", "inference", "export", "benchmark",
                                    "debug", "convert_weights"])  # fmt: skip
def test_help_states_each_default_once(module, capsys):
    """Every option's help says its default at most once (a hand-written and a formatter default
    would both show)."""
    import importlib
    import re

    command = importlib.import_module(module)
    with pytest.raises(SystemExit) as exit_info:
        command.main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    options = re.split(r"\n  (?=-)", text.split("options:", 1)[1])
    for option in options:
        flat = " ".join(option.split())
        assert len(re.findall(r"\bdefault\s*:", flat)) <= 1, flat
