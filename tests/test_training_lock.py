"""training.lock: the snapshot folder's lock (live holders refused, stale ones taken over) and the resume check."""
import json
import os
import socket
import subprocess

import pytest

from core.run_config import RunConfig
from training.lock import (
    LOCK_FILENAME,
    ResumeMismatchError,
    RunLock,
    SnapshotLockedError,
    check_resume,
    is_alive,
    process_start,
)


@pytest.fixture
def sleeper():
    """A live process that is not a training (its pid goes into hand-written locks)."""
    process = subprocess.Popen(["sleep", "60"])
    yield process
    process.kill()
    process.wait()


def _dead_pid():
    process = subprocess.Popen(["true"])
    process.wait()  # reaped: the pid names no process now
    return process.pid


def _write_lock(folder, **holder):
    path = folder / LOCK_FILENAME
    path.write_text(json.dumps(holder))
    return path


def test_a_lock_is_written_held_and_removed(tmp_path):
    with RunLock(str(tmp_path)) as run_lock:
        holder = json.loads((tmp_path / LOCK_FILENAME).read_text())
        assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
        assert holder["started"][:4].isdigit() and run_lock.path == str(tmp_path / LOCK_FILENAME)
        # A second training, even in this process, is refused while the first holds it (flock).
        with pytest.raises(SnapshotLockedError, match=rf"--snapshot-path {tmp_path} is in use by another training "
                                                      rf"\(pid {os.getpid()} on {socket.gethostname()}, started "):
            RunLock(str(tmp_path)).acquire()
    assert not (tmp_path / LOCK_FILENAME).exists()
    run_lock.release()  # twice is harmless


def test_a_live_holder_is_refused_and_its_lock_left_unchanged(tmp_path, sleeper):
    path = _write_lock(tmp_path, pid=sleeper.pid, host=socket.gethostname(), started="2026-01-02T03:04:05+00:00")
    before = path.read_bytes()
    with pytest.raises(SnapshotLockedError) as refused:
        RunLock(str(tmp_path)).acquire()
    message = str(refused.value)
    assert f"pid {sleeper.pid} on {socket.gethostname()}, started 2026-01-02T03:04:05+00:00" in message
    assert str(tmp_path) in message and f"delete {path}" in message
    assert path.read_bytes() == before and os.listdir(tmp_path) == [LOCK_FILENAME]


def test_a_lock_of_another_host_is_refused_as_it_cannot_be_checked(tmp_path):
    _write_lock(tmp_path, pid=_dead_pid(), host="some-other-machine", started="yesterday")
    with pytest.raises(SnapshotLockedError, match="on some-other-machine, started yesterday.*this machine cannot tell"):
        RunLock(str(tmp_path)).acquire()


def test_a_stale_lock_is_taken_over_with_one_warning(tmp_path, capsys):
    dead = _dead_pid()
    _write_lock(tmp_path, pid=dead, host=socket.gethostname(), started="2026-01-02T03:04:05+00:00")
    with RunLock(str(tmp_path)):
        assert json.loads((tmp_path / LOCK_FILENAME).read_text())["pid"] == os.getpid()
    warning = capsys.readouterr().err
    assert warning.count("\n") == 1 and "taking over the stale lock" in warning and f"pid {dead} " in warning
    assert not (tmp_path / LOCK_FILENAME).exists()


def test_a_recycled_pid_is_told_apart_by_its_start_time(tmp_path, sleeper, capsys):
    """The pid lives, but it is not the process that wrote the lock: stale."""
    assert is_alive(sleeper.pid) and is_alive(sleeper.pid, process_start(sleeper.pid))
    assert not is_alive(sleeper.pid, "1")
    _write_lock(tmp_path, pid=sleeper.pid, host=socket.gethostname(), started="then", process_start="1")
    with RunLock(str(tmp_path)):
        pass
    assert "taking over the stale lock" in capsys.readouterr().err


def test_unreadable_lock_content_is_stale(tmp_path, capsys):
    (tmp_path / LOCK_FILENAME).write_text("{half a json")
    with RunLock(str(tmp_path)):
        pass
    assert "unreadable content" in capsys.readouterr().err


def test_dead_and_odd_pids_are_not_alive():
    assert is_alive(os.getpid())
    for pid in (_dead_pid(), 0, -1, None, "12", True, 2**80):
        assert not is_alive(pid), pid


def _config(**changes):
    values = {"phi": 0, "input_size": 128, "num_classes": 2, "class_names": ["ape", "can"], "object_ids": [1, 5],
              "dataset_type": "occlusion", **changes}  # fmt: skip
    return RunConfig(**values, path="run/training_info.json")


def test_resume_is_refused_for_another_dataset_type_phi_input_size_or_classes():
    config = _config()
    check_resume("run", config, dataset_type="occlusion", phi=0, input_size=128, class_names=["ape", "can"],
                 object_ids=[1, 5], num_classes=2, object_id=None)  # fmt: skip
    for values, message in [
        ({"dataset_type": "bop"}, (r"the run was trained with dataset type 'occlusion' \(run/training_info.json\), "
                                   r"this command gives 'bop'; resume with the run's dataset and options")),
        ({"phi": 1}, "the run was trained with phi 0 .*, this command gives 1"),
        ({"input_size": 256}, "the run was trained with input size 128 .*, this command gives 256"),
        ({"class_names": ["ape", "cat"]}, r"the run was trained with class names \['ape', 'can'\] .*gives \['ape', 'cat'\]"),
        ({"object_ids": [1, 6]}, r"the run was trained with object ids \[1, 5\] .*gives \[1, 6\]"),
    ]:
        with pytest.raises(ResumeMismatchError, match="^--resume run: " + message):
            check_resume("run", config, **values)


def test_resume_checks_only_what_the_run_recorded():
    old = RunConfig(phi=0, input_size=512, num_classes=1)  # a version 1 file: no dataset fields
    check_resume("run", old, dataset_type="bop", class_names=["x"], object_ids=[3])
    with pytest.raises(ResumeMismatchError, match="phi"):
        check_resume("run", old, phi=2)
