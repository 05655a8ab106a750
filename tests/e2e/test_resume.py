"""--resume after SIGKILL in the middle of an epoch (a real subprocess): the killed run's lock is stale
and taken over, and the log keeps one header."""
import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest

import synthesize
import train
import training
from training.lock import LOCK_FILENAME

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
STEPS = 4
EPOCHS = 3
LEARNING_RATE = 1e-3
WARMUP_STEPS = 10
KILL_TIMEOUT_S = 240


def _argv(run_dir, root):
    # The warm-up makes the learning rate depend on the step, so that resume must restore both.
    return [
        "--input-size", "128", "--epochs", str(EPOCHS), "--steps", str(STEPS), "--seed", "3",
        "--lr", str(LEARNING_RATE), "--warmup-steps", str(WARMUP_STEPS), "--run-eagerly", "--workers", "1",
        "--verbose", "2", "--max-eval-images", "1", "--snapshot-path", str(run_dir), "--tensorboard-dir", "",
        "linemod", root, "--object-id", "1",
    ]  # fmt: skip


def _state(run_dir):
    path = os.path.join(run_dir, training.TRAINING_STATE_FILENAME)
    if not os.path.isfile(path):
        return None
    with open(path, encoding="utf-8") as file:
        return json.load(file)


def _kill_during_second_epoch(argv, run_dir, log_path):
    with open(log_path, "w", encoding="utf-8") as log:
        process = subprocess.Popen([sys.executable, "train.py", *argv], cwd=REPO_ROOT, stdout=log,
                                   stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        deadline = time.monotonic() + KILL_TIMEOUT_S
        while time.monotonic() < deadline:
            state = _state(run_dir)
            if state is not None and state["epoch"] >= 1:
                break
            if process.poll() is not None:
                raise AssertionError(f"training exited early:\n{log_path.read_text()[-3000:]}")
            time.sleep(0.2)
        else:
            raise AssertionError("the first epoch did not complete in time")
        # Let it get into the second epoch (eager steps take about a second each), then kill.
        time.sleep(2.0)
        assert process.poll() is None, "training finished before it could be killed"
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    return process.returncode


def test_resume_after_sigkill_continues_from_last_epoch(tmp_path, capsys):
    root = str(tmp_path / "linemod")
    synthesize.synthesize(root, layout="linemod", num_objects=1, num_images=4, seed=2, train_fraction=0.5,
                          width=320, height=240)
    run_dir = tmp_path / "run"
    argv = _argv(run_dir, root)
    returncode = _kill_during_second_epoch(argv, run_dir, tmp_path / "log.txt")
    assert returncode == -signal.SIGKILL

    state = _state(run_dir)
    assert state["epoch"] == 1 and state["iterations"] == STEPS
    # The warm-up set the rate of the last step taken, step STEPS (1-based).
    assert state["learning_rate"] == pytest.approx(LEARNING_RATE * STEPS / WARMUP_STEPS, rel=1e-6)
    best = run_dir / "phi_0_linemod_best_ADD.weights.h5"
    assert best.is_file()
    assert not list(run_dir.glob(".tmp_*"))  # or only a partial temporary file, never a partial checkpoint
    assert (run_dir / LOCK_FILENAME).is_file()  # the kill left the lock behind

    history = train.main(["--resume", str(run_dir), *argv])
    captured = capsys.readouterr()
    output = captured.out
    assert "taking over the stale lock of a training that no longer runs" in captured.err
    assert not (run_dir / LOCK_FILENAME).exists()
    assert f"Resuming after epoch 1: step {STEPS}, learning rate {LEARNING_RATE * STEPS / WARMUP_STEPS:.3g}" in output
    assert history.epoch == [1, 2]
    final = _state(run_dir)
    assert final["epoch"] == EPOCHS and final["iterations"] == EPOCHS * STEPS
    assert final["learning_rate"] == pytest.approx(LEARNING_RATE)  # warm-up finished at step 10
    assert best.is_file()
    with open(run_dir / "training_log.csv", newline="", encoding="utf-8") as file:
        lines = list(csv.reader(file))
    assert [int(line[0]) for line in lines[1:]] == [0, 1, 2]
    assert all(len(line) == len(lines[0]) for line in lines) and "ADD" in lines[0]
