"""train.py loses nothing and leaves nothing: no run overwritten, no second training in a run's folder,
no resume with another dataset or model, every number checked before TensorFlow loads, and no folder
left behind by a start that fails. Two tiny trainings in all (the finished run and one resume)."""
import contextlib
import csv
import hashlib
import io
import json
import os
import shutil
import socket
import subprocess
import sys

import pytest

import synthesize
import train
from tests.conftest import REPO_ROOT
from training.lock import LOCK_FILENAME, ResumeMismatchError

TINY = ["--steps", "1", "--epochs", "1", "--input-size", "128", "--batch-size", "1", "--no-evaluation",
        "--run-eagerly", "--workers", "1", "--verbose", "0", "--seed", "1"]  # fmt: skip
RUN_FILES = ["last.weights.h5", "train_state.json", "training_info.json", "training_log.csv"]


def _dataset(path, layout, num_objects=2):
    synthesize.synthesize(path, layout=layout, num_objects=num_objects, num_images=2, seed=0, train_fraction=0.5,
                          width=160, height=120)  # fmt: skip
    return str(path)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("train_errors")
    return {"occlusion": _dataset(root / "occlusion", "occlusion"), "bop": _dataset(root / "bop", "bop"),
            "three": _dataset(root / "three_objects", "occlusion", num_objects=3)}  # fmt: skip


def _dead_pid():
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid


@pytest.fixture(scope="module")
def finished_run(data, tmp_path_factory):
    """A finished run, started over the stale lock of a crashed training, with the default TensorBoard folder.

    Trained from a fresh working folder, to see what lands there.
    """
    base = tmp_path_factory.mktemp("finished")
    run = base / "run"
    run.mkdir()
    dead = _dead_pid()
    (run / LOCK_FILENAME).write_text(json.dumps({"pid": dead, "host": socket.gethostname(), "started": "earlier"}))
    stderr, working_folder = io.StringIO(), os.getcwd()
    os.chdir(base)
    try:
        with contextlib.redirect_stderr(stderr):
            train.main([*TINY, "--snapshot-path", "run", "occlusion", data["occlusion"]])
    finally:
        os.chdir(working_folder)
    return {"run": run, "base": base, "stderr": stderr.getvalue(), "dead_pid": dead}


def _tree(folder):
    """Every path under ``folder`` with the SHA-256 of its bytes (None for a folder)."""
    return {str(path.relative_to(folder)): hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None
            for path in sorted(folder.rglob("*"))}  # fmt: skip


def _train(arguments, cwd=REPO_ROOT):
    return subprocess.run([sys.executable, os.path.join(REPO_ROOT, "train.py"), *arguments], cwd=cwd,
                          capture_output=True, text=True, timeout=300, check=False)  # fmt: skip


def _fails_with(result, *expected):
    assert result.returncode == 1, (result.returncode, result.stderr[-3000:])
    assert "Traceback" not in result.stderr and "unexpected error" not in result.stderr, result.stderr[-3000:]
    for text in expected:
        assert text in result.stderr, (text, result.stderr[-3000:])


def test_a_stale_lock_is_taken_over_and_tensorboard_goes_under_the_run(finished_run):
    run, stderr = finished_run["run"], finished_run["stderr"]
    warnings = [line for line in stderr.splitlines() if "stale lock" in line]
    assert len(warnings) == 1 and f"pid {finished_run['dead_pid']} on {socket.gethostname()}" in warnings[0], stderr
    assert not (run / LOCK_FILENAME).exists()  # released at the end
    assert [path.name for path in finished_run["base"].iterdir()] == ["run"]  # no ./logs/<date>, no ./checkpoints
    assert sorted(path.name for path in run.iterdir()) == sorted([*RUN_FILES, "tensorboard"])
    assert list((run / "tensorboard" / "train").glob("events.out.tfevents.*"))
    info = json.loads((run / "training_info.json").read_text())
    assert info["best_checkpoint"] is None  # --no-evaluation: no best checkpoint, so none is named


def test_a_finished_run_is_not_overwritten(finished_run, data):
    run = finished_run["run"]
    before = _tree(run)
    result = _train([*TINY, "--snapshot-path", str(run), "occlusion", data["occlusion"]])
    _fails_with(result, f"--snapshot-path {run} holds another run ({', '.join(RUN_FILES)}); pass --resume {run} to "
                        "continue it, or --overwrite to replace it")  # fmt: skip
    assert _tree(run) == before


def test_a_live_training_in_the_folder_refuses_a_second_one(finished_run, data, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(finished_run["run"], run)
    sleeper = subprocess.Popen(["sleep", "60"])
    try:
        holder = {"pid": sleeper.pid, "host": socket.gethostname(), "started": "2026-03-04T05:06:07+00:00"}
        (run / LOCK_FILENAME).write_text(json.dumps(holder))
        before = _tree(tmp_path)
        result = _train([*TINY, "--resume", str(run), "occlusion", data["occlusion"]])
        _fails_with(result, f"--snapshot-path {run} is in use by another training (pid {sleeper.pid} on "
                            f"{socket.gethostname()}, started 2026-03-04T05:06:07+00:00")  # fmt: skip
        assert _tree(tmp_path) == before
    finally:
        sleeper.kill()
        sleeper.wait()


def test_resume_refuses_another_dataset_type_phi_input_size_or_classes(finished_run, data):
    run = finished_run["run"]
    before = _tree(run)
    result = _train([*TINY, "--resume", str(run), "bop", data["bop"]])
    _fails_with(result, f"--resume {run}: the run was trained with dataset type 'occlusion' ({run}/training_info.json), "
                        "this command gives 'bop'")  # fmt: skip
    for options, dataset, message in [
        (["--phi", "1"], data["occlusion"], "the run was trained with phi 0 "),
        (["--input-size", "256"], data["occlusion"], "the run was trained with input size 128 "),
        ([], data["three"], "the run was trained with number of classes 2 "),  # checked once the data is read
    ]:
        with pytest.raises(ResumeMismatchError, match=message):
            train.main([*TINY, *options, "--resume", str(run), "occlusion", dataset])
        assert _tree(run) == before


def test_resume_keeps_the_log_and_training_info_consistent(finished_run, data, tmp_path):
    """The run had no evaluation; the resumed epoch evaluates: the log's header widens, and
    training_info.json names the best checkpoint once it exists."""
    run = tmp_path / "run"
    shutil.copytree(finished_run["run"], run)
    argv = [option for option in TINY if option != "--no-evaluation"]
    argv[argv.index("--epochs") + 1] = "2"
    train.main([*argv, "--max-eval-images", "1", "--score-threshold", "0", "--resume", str(run), "occlusion",
                data["occlusion"]])  # fmt: skip
    with open(run / "training_log.csv", newline="", encoding="utf-8") as file:
        lines = list(csv.reader(file))
    header, rows = lines[0], lines[1:]
    assert [row[0] for row in rows] == ["0", "1"] and all(len(row) == len(header) for row in rows)
    add = header.index("ADD(-S)")
    assert rows[0][add] == "nan" and 0.0 <= float(rows[1][add]) <= 1.0  # epoch 0 had no evaluation
    old_columns = next(csv.reader(io.StringIO((finished_run["run"] / "training_log.csv").read_text())))
    assert header[:len(old_columns)] == old_columns
    info = json.loads((run / "training_info.json").read_text())
    assert info["best_checkpoint"] == "phi_0_occlusion_best_ADD(-S).weights.h5"
    assert (run / info["best_checkpoint"]).is_file() and not (run / LOCK_FILENAME).exists()


# Each: the arguments before the dataset, and what the message says.
RANGE_CASES = [
    (["--score-threshold", "1.5"], "argument --score-threshold: 1.5 is not in [0, 1]"),
    (["--score-threshold", "-0.2"], "argument --score-threshold: -0.2 is not in [0, 1]"),
    (["--time-budget", "-1"], "argument --time-budget: -1 must be a positive number"),
    (["--time-budget", "0"], "argument --time-budget: 0 must be a positive number"),
    (["--max-eval-images", "0"], "argument --max-eval-images: 0 must be at least 1"),
    (["--bn-momentum", "2"], "argument --bn-momentum: 2 is not in [0, 1)"),
    (["--lr", "-1e-4"], "argument --lr: -1e-4 starts with '-' and reads as an option: write --lr=-1e-4"),
    (["--bn-momentum", "1"], "argument --bn-momentum: 1 is not in [0, 1)"),
    (["--lr", "0"], "argument --lr: 0 must be a positive number"),
    (["--lr", "-0.001"], "argument --lr: -0.001 must be a positive number"),
    (["--epochs", "0"], "argument --epochs: 0 must be at least 1"),
    (["--steps", "-3"], "argument --steps: -3 must be at least 1"),
    (["--batch-size", "0"], "argument --batch-size: 0 must be at least 1"),
    (["--eval-every", "0"], "argument --eval-every: 0 must be at least 1"),
    (["--max-queue-size", "0"], "argument --max-queue-size: 0 must be at least 1"),
    (["--workers", "0"], "argument --workers: 0 must be at least 1"),
    (["--warmup-steps", "-1"], "argument --warmup-steps: -1 must be 0 or more"),
    (["--input-size", "200"], "argument --input-size: 200 is not a positive multiple of 128"),
    (["--input-size", "100"], "argument --input-size: 100 is not a positive multiple of 128"),
    (["--input-size", "0"], "argument --input-size: 0 is not a positive multiple of 128"),
    (["--loss-weights", "classification=abc"], "argument --loss-weights: classification: 'abc' is not a number"),
    (["--seed", "-1"], "argument --seed: -1 is not in [0, 4294967295]"),
    (["--phi", "9"], "argument --phi: invalid choice: 9"),
    (["--resume", "{absent}"], "--resume {absent}: no such folder"),
    (["--weights", "{absent}.h5"], "--weights {absent}.h5: file not found"),
]

_IN_PROCESS = """
import contextlib, io, json, sys
sys.path.insert(0, {repo!r})
import train
cases, sys.argv = json.loads(sys.argv[1]), ["train.py"]
results = []
for argv in cases:
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        try:
            train.main(argv)
            code = 0
        except SystemExit as stop:
            code = stop.code
    results.append([code, stderr.getvalue()])
print(json.dumps({{"results": results, "heavy": sorted(set(sys.modules) & {{"tensorflow", "keras"}})}}))
"""


def test_every_number_and_path_is_checked_before_tensorflow_loads(data, tmp_path):
    """In one process, every bad value fails in the parser, and neither TensorFlow nor Keras was imported."""
    absent = str(tmp_path / "absent")
    cases = [([argument.format(absent=absent) for argument in arguments] + ["occlusion", data["occlusion"]],
              message.format(absent=absent)) for arguments, message in RANGE_CASES]  # fmt: skip
    cases.append((["occlusion", absent], f"{absent}: no such dataset folder"))
    working_folder = tmp_path / "working_folder"
    working_folder.mkdir()
    script = _IN_PROCESS.format(repo=str(REPO_ROOT))
    result = subprocess.run([sys.executable, "-c", script, json.dumps([argv for argv, _ in cases])],
                            cwd=working_folder, capture_output=True, text=True, timeout=300, check=False)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    for (argv, message), (code, stderr) in zip(cases, report["results"]):
        assert code == 2 and message in stderr, (argv, code, stderr)
        assert stderr.strip().splitlines()[-1].startswith("train.py: error: "), stderr
    assert report["heavy"] == []
    assert list(working_folder.iterdir()) == []  # no checkpoints/<date>, no logs/<date>


def test_a_start_that_fails_later_leaves_no_folder(tmp_path):
    """A dataset folder that is not a dataset fails once TensorFlow is loaded and the folders are claimed."""
    not_a_dataset = tmp_path / "not_a_dataset"
    not_a_dataset.mkdir()
    working_folder = tmp_path / "working_folder"
    working_folder.mkdir()
    result = _train([*TINY, "occlusion", str(not_a_dataset)], cwd=working_folder)  # default snapshot + TensorBoard
    _fails_with(result, str(not_a_dataset))
    assert list(working_folder.iterdir()) == []
    # An existing (empty) snapshot folder stays, empty; a TensorBoard folder the run created goes.
    snapshot = tmp_path / "snapshot"
    snapshot.mkdir()
    with pytest.raises(Exception, match="not_a_dataset") as failed:
        train.main([*TINY, "--snapshot-path", str(snapshot), "--tensorboard-dir", str(tmp_path / "logs" / "run"),
                    "occlusion", str(not_a_dataset)])  # fmt: skip
    assert not isinstance(failed.value, (AssertionError, SystemExit))
    assert sorted(path.name for path in tmp_path.iterdir()) == ["not_a_dataset", "snapshot", "working_folder"]
    assert list(snapshot.iterdir()) == []


def test_help_explains_overwrite_and_the_tensorboard_folder(capsys):
    with pytest.raises(SystemExit):
        train.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--overwrite replace the run in --snapshot-path" in text
    assert "TensorBoard log folder; '' disables it (default: <snapshot-path>/tensorboard)" in text


_WITH_DEFAULT_SIGINT = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
                        "sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')")


def test_ctrl_c_while_the_graph_is_traced_exits_130_and_leaves_nothing(data, tmp_path):
    """SIGINT during the first step's tracing: exit 130 with one line, no traceback, no folder left."""
    import signal
    import time

    snapshot = tmp_path / "run"
    process = subprocess.Popen(
        # A test suite started as a shell's background job (`make test &`, nohup) inherits SIGINT
        # ignored, and train.py rightly keeps it so: the run gets Python's default handler first.
        [sys.executable, "-c", _WITH_DEFAULT_SIGINT, "train.py", "--steps", "1", "--epochs", "1", "--input-size", "128",
         "--batch-size", "1", "--no-evaluation", "--workers", "1", "--snapshot-path", str(snapshot),
         "occlusion", data["occlusion"]],
        cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3", "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        for line in process.stdout:  # the model is built: fit traces the graph next (tens of seconds)
            if line.startswith("Building the model"):
                break
        time.sleep(8)
        assert process.poll() is None, "the run ended before it could be interrupted"
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, (process.returncode, stderr[-2000:])
    assert "interrupted" in stderr and "Traceback" not in stderr, stderr[-2000:]
    assert not snapshot.exists()
