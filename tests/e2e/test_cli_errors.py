"""Every command fails early and clearly on bad input: exit code 1, one message naming the file or
option, no traceback; and no command deletes or overwrites what it did not write. Every number and
every cheap path check fails before TensorFlow is imported."""
import json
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
    onnx = root / "model.onnx"
    onnx.write_bytes(b"\x08\x07")  # refused by its name: export.py and benchmark.py take Keras weights
    return {"root": root, "dataset": dataset, "text": text, "keras": keras_file, "video": video, "precious": precious,
            "onnx": onnx, "images": dataset / "data" / "02" / "rgb"}  # fmt: skip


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
        (["--weights", "{keras}", "--input", "{images}", "--camera", "1,1,1,1", "--models-info",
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


# Refused in the parser, or by a cheap check of a path, before TensorFlow is imported. {w}: a weights
# path that is never opened (the refusal comes first).
EARLY_CASES = {
    "evaluate": [
        (["--weights", "{w}", "--score-threshold", "1.5", "occlusion", "{dataset}"],
         "argument --score-threshold: 1.5 is not in [0, 1]"),
        (["--weights", "{w}", "--score-threshold", "-0.2", "occlusion", "{dataset}"],
         "argument --score-threshold: -0.2 is not in [0, 1]"),
        (["--weights", "{w}", "--input-size", "100", "occlusion", "{dataset}"],
         "argument --input-size: 100 is not a positive multiple of 128"),
        (["--weights", "{w}", "--threads", "0", "occlusion", "{dataset}"], "argument --threads: 0 threads: give 1 or more"),
        (["--weights", "{w}", "--phi", "8", "occlusion", "{dataset}"], "argument --phi: invalid choice: 8"),
        (["--weights", "{w}", "--score-bop-results", "{root}/results.csv", "bop", "{dataset}"],
         "--score-bop-results scores a results file and runs no model: --weights would be ignored"),
        (["--weights", "{onnx}", "occlusion", "{root}/absent"], "occlusion {root}/absent: no such file or folder"),
        (["--weights", "{root}/absent.onnx", "occlusion", "{dataset}"], "--weights {root}/absent.onnx: no such file"),
        (["--weights", "{w}", "linemod", "{dataset}", "--object-id", "0"], "argument --object-id: 0 must be at least 1"),
        (["--weights", "{w}", "bop", "{dataset}", "--min-visible-fraction", "1.5"],
         "argument --min-visible-fraction: 1.5 is not in [0, 1]"),
        (["--weights", "{w}", "bop", "{dataset}", "--object-ids", "1,1"],
         "argument --object-ids: expected distinct BOP object ids >= 1, got '1,1'"),
    ],
    "inference": [
        (["--weights", "{w}", "--input", "{images}", "--score-threshold", "1.5"],
         "argument --score-threshold: 1.5 is not in [0, 1]"),
        (["--weights", "{w}", "--input", "{images}", "--max-frames", "-1"], "argument --max-frames: -1 must be at least 1"),
        (["--weights", "{w}", "--input", "{images}", "--translation-scale", "0"],
         "argument --translation-scale: 0 must be a positive number"),
        (["--weights", "{w}", "--input", "{images}", "--threads", "-2"], "argument --threads: -2 threads: give 1 or more"),
        (["--weights", "{w}", "--input", "{images}", "--camera", "-286,1,1,1"],
         "argument --camera: -286,1,1,1 starts with '-' and reads as an option: write --camera=-286,1,1,1"),
        (["--weights", "{w}", "--input", "{video}", "--camera", "1,1,1,1", "--output", "{root}/out_video"],
         "--input {video}: cannot open video"),
        (["--weights", "{w}", "--input", "97", "--camera", "1,1,1,1", "--output", "{root}/out_camera"],
         "--input 97: cannot open camera"),
        (["--weights", "{w}", "--input", "{root}/absent.mp4", "--camera", "1,1,1,1", "--output", "{root}/out_absent"],
         "--input {root}/absent.mp4: no such folder or file"),
        (["--weights", "{w}", "--input", "{images}", "--camera", "1,1,1,1", "--max-frames", "3", "--output",
          "{root}/out_frames"], "--max-frames is for a video or camera"),
    ],
    "export": [
        (["--weights", "{w}", "--format", "onnx", "--score-threshold", "1.5"], "argument --score-threshold: 1.5 is not in [0, 1]"),
        (["--weights", "{w}", "--format", "onnx", "--score-threshold", "-0.2"], "argument --score-threshold: -0.2 is not in [0, 1]"),
        (["--weights", "{w}", "--format", "openvino", "--precision", "int8", "--calibration-size", "0", "occlusion",
          "{dataset}"], "argument --calibration-size: 0 must be at least 1"),
        (["--weights", "{onnx}", "--format", "onnx", "--output", "{root}/out_export.onnx"],
         ("--weights {onnx}: export.py takes Keras weights (.weights.h5, .keras, or the original EfficientPose's "
          ".h5), not an ONNX model")),
    ],
    "benchmark": [
        (["--warmup", "-1", "--output", "{root}/out_bench"], "argument --warmup: -1 must be 0 or more"),
        (["--runs", "0", "--output", "{root}/out_bench"], "argument --runs: 0 must be at least 1"),
        (["--objects", "100", "--output", "{root}/out_bench"], "argument --objects: 100 is not in [1, 99]"),
        (["--throughput-batch", "-1", "--output", "{root}/out_bench"], "argument --throughput-batch: -1 must be 0 or more"),
        (["--weights", "{onnx}", "--output", "{root}/out_bench"], "benchmark.py takes Keras weights"),
        (["--image", "{root}/absent.png", "--output", "{root}/out_bench"], "--image {root}/absent.png: no such file"),
        (["--image", "{text}", "--output", "{root}/out_bench"], "--image {text}: unreadable image"),
    ],
    "debug": [
        (["--num-images", "0", "occlusion", "{dataset}"], "argument --num-images: 0 must be at least 1"),
        (["--num-images", "-5", "occlusion", "{dataset}"], "argument --num-images: -5 must be at least 1"),
        (["--input-size", "100", "occlusion", "{dataset}"], "argument --input-size: 100 is not a positive multiple of 128"),
        (["occlusion", "{dataset}", "--input-size", "100"], "argument --input-size: 100 is not a positive multiple of 128"),
        (["--seed", "-1", "occlusion", "{dataset}"], "argument --seed: -1 is not in [0, 4294967295]"),
        (["--training-step", "--weights", "{onnx}", "--images", "0000", "--out", "{root}/out_step", "occlusion",
          "{dataset}"], "debug.py --training-step takes Keras weights"),
    ],
    "synthesize": [
        (["--out", "{root}/out_synth", "--width", "0"], "argument --width: 0 must be at least 1"),
        (["--out", "{root}/out_synth", "--height", "-50"], "argument --height: -50 must be at least 1"),
        (["--out", "{root}/out_synth", "--num-images", "0"], "argument --num-images: 0 must be at least 1"),
        (["--out", "{root}/out_synth", "--train-fraction", "1.5"], "argument --train-fraction: 1.5 is not in [0, 1]"),
        (["--out", "{root}/out_synth", "--max-rotation-deg", "200"], "argument --max-rotation-deg: 200 is not in [0, 180]"),
        (["--out", "{root}/out_synth", "--min-depth", "900", "--max-depth", "600"], "--min-depth 900 is beyond --max-depth 600"),
        (["--out", "{root}/out_synth", "--blur", "-1"], "argument --blur: -1 must be 0 or a positive number"),
        (["--out", "{root}/out_synth", "--model-scale", "0"], "argument --model-scale: 0 must be a positive number"),
        (["--out", "{root}/out_synth", "--num-objects", "51"], "argument --num-objects: 51 is not in [1, 50]"),
        (["--out", "{root}/out_synth", "--camera=0,500,80,60"], "the focal lengths fx, fy must be positive"),
    ],
    "convert_weights": [
        (["{text}", "--phi", "0", "--num-classes", "0", "--output", "{root}/out.weights.h5"],
         "argument --num-classes: 0 must be at least 1"),
        (["{text}", "--phi", "0", "--num-classes", "2", "--object-ids", "1,x", "--output", "{root}/out.weights.h5"],
         "argument --object-ids: expected comma-separated positive integer ids, got '1,x'"),
    ],
}

# Runs a command's main through cli.run once per case in one process, then reports what was imported.
_IN_PROCESS = """
import contextlib, io, json, sys
from core import cli
import {module} as command
cases, sys.argv = json.loads(sys.argv[1]), ["{module}.py"]
results = []
for argv in cases:
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        try:
            cli.run(command.main, argv, "{module}.py")
        except SystemExit as stop:
            results.append([stop.code, stderr.getvalue()])
print(json.dumps({{"results": results, "heavy": sorted(set(sys.modules) & {{"tensorflow", "keras"}})}}))
"""


@pytest.mark.parametrize("command", sorted(EARLY_CASES))
def test_bad_numbers_and_paths_fail_before_tensorflow_loads(files, command):
    """Each case: exit 1, the option and its range (or the path) named, no traceback; and in all of one
    command's cases together neither TensorFlow nor Keras is imported, and no output is created."""
    names = {key: str(value) for key, value in files.items()} | {"w": str(files["root"] / "never_read.weights.h5")}
    cases = [([argument.format(**names) for argument in arguments], expected.format(**names))
             for arguments, expected in EARLY_CASES[command]]  # fmt: skip
    result = subprocess.run([sys.executable, "-c", _IN_PROCESS.format(module=command),
                             json.dumps([argv for argv, _ in cases])], cwd=REPO_ROOT, capture_output=True, text=True,
                            timeout=300, check=False)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    for (argv, expected), (code, stderr) in zip(cases, report["results"]):
        assert code == 1 and expected in stderr, (argv, code, stderr)
        assert "Traceback" not in stderr, (argv, stderr)
        assert any(line.startswith(f"{command}.py") for line in stderr.splitlines()), (argv, stderr)  # whose message
    assert len(report["results"]) == len(cases)
    assert report["heavy"] == [], f"{command}.py imported {report['heavy']} before refusing"
    assert not [path.name for path in files["root"].iterdir() if path.name.startswith("out")]
    _untouched(files)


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
