"""--strategy mirrored on 2 logical CPU devices and multi-worker with 2 local processes.

Each runs in fresh subprocesses: logical devices and TF_CONFIG must be set before TensorFlow
initialises.
"""
import json
import os
import socket
import subprocess
import sys

import pytest

import synthesize
import training

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TIMEOUT_S = 300

# Splits the host CPU into two logical devices, then runs train.main with the given argv.
MIRRORED_DRIVER = """
import json, sys
import tensorflow as tf
cpu = tf.config.list_physical_devices("CPU")[0]
tf.config.set_logical_device_configuration(cpu, [tf.config.LogicalDeviceConfiguration()] * 2)
import train
strategy = train.make_strategy("mirrored")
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


def _argv(run_dir, root, strategy):
    return [
        "--strategy", strategy, "--input-size", "128", "--epochs", "1", "--steps", "2", "--batch-size", "2",
        "--seed", "0", "--workers", "1", "--verbose", "2", "--max-eval-images", "1", "--run-eagerly",
        "--snapshot-path", str(run_dir), "--tensorboard-dir", "", "occlusion", root,
    ]  # fmt: skip


def _run(command, env=None):
    result = subprocess.run(command, check=False, cwd=REPO_ROOT, capture_output=True, text=True, timeout=TIMEOUT_S,
                            env=dict(os.environ, **(env or {})))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result.stdout


def _state(run_dir):
    with open(os.path.join(run_dir, training.TRAINING_STATE_FILENAME), encoding="utf-8") as file:
        return json.load(file)


def test_mirrored_strategy_trains_two_steps_on_two_logical_cpus(dataset, tmp_path):
    output = _run([sys.executable, "-c", MIRRORED_DRIVER, json.dumps(_argv(tmp_path, dataset, "mirrored"))])
    assert "REPLICAS 2" in output
    assert _state(tmp_path)["iterations"] == 2
    assert (tmp_path / "phi_0_occlusion_best_ADD(-S).weights.h5").is_file()


def _free_ports(count):
    sockets = [socket.socket() for _ in range(count)]
    for sock in sockets:
        sock.bind(("127.0.0.1", 0))
    ports = [sock.getsockname()[1] for sock in sockets]
    for sock in sockets:
        sock.close()
    return ports


@pytest.mark.large  # graph mode only: each worker traces the train step (about 2 minutes in all)
def test_multi_worker_strategy_trains_two_steps_with_two_processes(dataset, tmp_path):
    ports = _free_ports(2)
    cluster = {"worker": [f"127.0.0.1:{port}" for port in ports]}
    processes = []
    for index in range(2):
        run_dir = tmp_path / f"worker_{index}"
        env = dict(os.environ, TF_CONFIG=json.dumps({"cluster": cluster, "task": {"type": "worker", "index": index}}))
        log = open(tmp_path / f"worker_{index}.log", "w", encoding="utf-8")  # noqa: SIM115 (closed below)
        processes.append((subprocess.Popen(
            [sys.executable, "train.py", *_argv(run_dir, dataset, "multi-worker")],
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
    for index, (process, _) in enumerate(processes):
        assert process.returncode == 0, (tmp_path / f"worker_{index}.log").read_text()[-4000:]
    # Worker 0 is the chief: it alone writes checkpoints and state.
    assert _state(tmp_path / "worker_0")["iterations"] == 2
    assert (tmp_path / "worker_0" / training.LAST_WEIGHTS_FILENAME).is_file()
    assert not (tmp_path / "worker_1" / training.LAST_WEIGHTS_FILENAME).exists()
