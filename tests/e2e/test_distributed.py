"""--strategy mirrored on 2 logical CPU devices and multi-worker with 2 local processes.

Each runs in fresh subprocesses: logical devices and TF_CONFIG must be set before TensorFlow
initialises.
"""
import json
import os
import re
import socket
import subprocess
import sys

import pytest

import synthesize
import training

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TIMEOUT_S = 300

# Splits the host CPU into two logical devices, then runs train.main with the given argv.
MIRRORED_DRIVER = """
import json, sys
import tensorflow as tf
cpu = tf.config.list_physical_devices("CPU")[0]
tf.config.set_logical_device_configuration(cpu, [tf.config.LogicalDeviceConfiguration()] * 2)
import train, training
strategy = training.make_strategy("mirrored")
print("REPLICAS", strategy.num_replicas_in_sync, flush=True)
history = train.main(json.loads(sys.argv[1]))
print("LOSSES", json.dumps(history.history["loss"]), flush=True)
"""


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("distributed") / "occlusion")
    synthesize.synthesize(root, layout="occlusion", num_objects=2, num_images=6, seed=4, train_fraction=0.5,
                          width=320, height=240)
    return root


def _argv(run_dir, root, strategy, *options):
    return [
        "--strategy", strategy, "--input-size", "128", "--epochs", "1", "--steps", "2", "--batch-size", "2",
        "--seed", "0", "--workers", "1", "--verbose", "2", "--max-eval-images", "1",
        "--snapshot-path", str(run_dir), "--tensorboard-dir", "", *options, "occlusion", root,
    ]  # fmt: skip


def _run(command, env=None):
    result = subprocess.run(command, check=False, cwd=REPO_ROOT, capture_output=True, text=True, timeout=TIMEOUT_S,
                            env=dict(os.environ, **(env or {})))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result.stdout


def _state(run_dir):
    with open(os.path.join(run_dir, training.TRAINING_STATE_FILENAME), encoding="utf-8") as file:
        return json.load(file)


@pytest.mark.large  # ~2 min on 2 cores (a MirroredStrategy over two logical CPUs in a subprocess)
def test_mirrored_strategy_trains_two_steps_on_two_logical_cpus(dataset, tmp_path):
    output = _run([sys.executable, "-c", MIRRORED_DRIVER, json.dumps(_argv(tmp_path, dataset, "mirrored", "--run-eagerly"))])
    assert "REPLICAS 2" in output
    assert _state(tmp_path)["iterations"] == 2
    assert (tmp_path / "phi_0_occlusion_best_ADD(-S).weights.h5").is_file()


def test_batch_size_must_split_over_the_replicas(dataset, tmp_path):
    argv = _argv(tmp_path, dataset, "mirrored")
    argv[argv.index("--batch-size") + 1] = "3"
    result = subprocess.run([sys.executable, "-c", MIRRORED_DRIVER, json.dumps(argv)], check=False, cwd=REPO_ROOT,
                            capture_output=True, text=True, timeout=TIMEOUT_S)
    assert result.returncode == 1
    assert "--batch-size 3 is the global batch of --strategy mirrored" in result.stderr
    assert not (tmp_path / training.TRAINING_INFO_FILENAME).exists()


def _free_ports(count):
    sockets = [socket.socket() for _ in range(count)]
    for sock in sockets:
        sock.bind(("127.0.0.1", 0))
    ports = [sock.getsockname()[1] for sock in sockets]
    for sock in sockets:
        sock.close()
    return ports


def _files_under(folder):
    return sorted(os.path.relpath(os.path.join(root, name), folder)
                  for root, _, names in os.walk(folder) for name in names)


@pytest.mark.parametrize("mode", [pytest.param("eager", marks=pytest.mark.large), pytest.param("graph", marks=pytest.mark.large)])
def test_multi_worker_strategy_trains_two_steps_with_two_processes(dataset, tmp_path, mode):
    # Eager steps take about 45 s in all on 2 cores; graph mode traces the train and predict steps
    # in each worker (about 2 minutes).
    ports = _free_ports(2)
    cluster = {"worker": [f"127.0.0.1:{port}" for port in ports]}
    processes = []
    for index in range(2):
        run_dir = tmp_path / f"worker_{index}"
        options = [
            "--tensorboard-dir", str(run_dir / "logs"), "--validation-image-save-path", str(run_dir / "images"),
            "--time-budget", "60",  # the workers agree at each epoch end whether the budget is spent
        ]  # fmt: skip
        if mode == "eager":
            options.append("--run-eagerly")
        env = dict(os.environ, TF_CONFIG=json.dumps({"cluster": cluster, "task": {"type": "worker", "index": index}}))
        log = open(tmp_path / f"worker_{index}.log", "w", encoding="utf-8")  # noqa: SIM115 (closed below)
        processes.append((subprocess.Popen(
            [sys.executable, "train.py", *_argv(run_dir / "snapshots", dataset, "multi-worker", *options)],
            cwd=REPO_ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
        ), log))  # fmt: skip
    try:
        for process, log in processes:
            process.wait(timeout=TIMEOUT_S)
            log.close()
    finally:
        for process, _ in processes:
            if process.poll() is None:
                process.kill()
    logs = [(tmp_path / f"worker_{index}.log").read_text() for index in range(2)]
    for process, log in zip((process for process, _ in processes), logs):
        assert process.returncode == 0, log[-4000:]
    # Both workers ran the two steps and log the same loss: the metrics are averaged over the workers.
    losses = [re.findall(r"^2/2 .* - loss: ([0-9.e+-]+)", log, flags=re.MULTILINE) for log in logs]
    assert len(losses[0]) == 1 and losses[0] == losses[1], losses
    # Both evaluated (prediction is a collective), on the same predictions.
    summaries = [re.findall(r"^  average .*$", log, flags=re.MULTILINE) for log in logs]
    assert len(summaries[0]) == 1 and summaries[0] == summaries[1], summaries
    # Worker 0 is the chief: it alone writes checkpoints, state, logs and images.
    chief = tmp_path / "worker_0"
    assert _state(chief / "snapshots")["iterations"] == 2
    for name in (training.LAST_WEIGHTS_FILENAME, "phi_0_occlusion_best_ADD(-S).weights.h5",
                 training.TRAINING_INFO_FILENAME, "training_log.csv"):
        assert (chief / "snapshots" / name).is_file(), name
    assert not [name for name in _files_under(chief / "snapshots") if name.startswith(".tmp")]
    assert [name for name in _files_under(chief / "logs") if ".tfevents." in name]
    assert _files_under(chief / "images")
    assert _files_under(tmp_path / "worker_1") == []
