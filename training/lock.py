"""What keeps a run's folder its own: the lock of the training writing it, and the resume check.

- :class:`RunLock`: ``train.lock`` in the snapshot folder names the training that writes there
  (its pid, host and start time, as JSON). A second training on the folder is refused while that
  process lives. A lock survives a crash or a kill; one whose process no longer runs on this host
  is stale, and the next training takes it over with a one-line warning. Where ``fcntl`` exists the
  file is also ``flock``-ed while held, so two trainings that find the same stale lock cannot both
  take it, and a recycled pid is told apart by the process' start time (``/proc``).
- :func:`check_resume`: ``--resume`` continues a run only with the dataset, classes, φ and input
  size it was trained with (its ``training_info.json``); a difference is refused, naming the field.

Only the standard library and ``core``: train.py checks what it can before TensorFlow loads.

Example:
    >>> with RunLock("checkpoints/run"):  # doctest: +SKIP
    ...     train()
"""
import datetime
import json
import os
import socket
import sys

from core import run_config

try:
    import fcntl
except ImportError:  # Windows: the pid check alone
    fcntl = None

LOCK_FILENAME = "train.lock"


class SnapshotLockedError(OSError):
    """Another live training holds the snapshot folder's lock."""


class ResumeMismatchError(ValueError):
    """``--resume`` was given a dataset or model that differs from the run's."""


def process_start(pid):
    """The start time of process ``pid`` (clock ticks since boot, from ``/proc``), or None where unknown.

    Together with the pid it names one process: a pid that the system gave to a new process after
    the lock holder ended has another start time.
    """
    fields = _proc_stat(pid)
    return None if fields is None else fields[19]


def _proc_stat(pid):
    """The fields of ``/proc/<pid>/stat`` after the command name (state first), or None."""
    try:
        with open(f"/proc/{int(pid)}/stat", encoding="ascii", errors="replace") as file:
            fields = file.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError, ValueError):
        return None
    return fields if len(fields) > 19 else None


def is_alive(pid, start=None):
    """Whether process ``pid`` runs on this host (and, with ``start``, is the process that started then).

    Args:
        pid (int): the process id.
        start (str | None): its :func:`process_start`, when the lock recorded one.
    """
    if not isinstance(pid, int) or isinstance(pid, bool) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # it exists, under another user
    except (OSError, OverflowError):
        return False
    fields = _proc_stat(pid)
    if fields is None:
        return True
    if fields[0] in ("Z", "X"):  # ended, not yet reaped by its parent
        return False
    return start is None or fields[19] == str(start)


def _describe(holder):
    if not isinstance(holder, dict):
        return "a process whose details are not written yet"
    return f"pid {holder.get('pid')} on {holder.get('host')}, started {holder.get('started')}"


class RunLock:
    """The lock file of a snapshot folder, held while one training writes there.

    Args:
        folder (str): the snapshot folder (it must exist).
        option (str): the option that named the folder, for messages.
    """

    def __init__(self, folder, option="--snapshot-path"):
        self.folder = folder
        self.option = option
        self.path = os.path.join(folder, LOCK_FILENAME)
        self._descriptor = None

    def acquire(self):
        """Takes the lock, or takes over a stale one (with a warning on stderr).

        Returns:
            RunLock: self.

        Raises:
            SnapshotLockedError: a live training holds it; the message names the folder, the
                holder's pid, host and start time, and what to do.
        """
        while True:
            descriptor = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            if not _try_flock(descriptor):
                holder = _read(descriptor)
                os.close(descriptor)
                raise SnapshotLockedError(self._in_use(holder))
            if _is_file_at(descriptor, self.path):
                break
            os.close(descriptor)  # the holder removed the file while we opened it: lock the new one
        holder = _read(descriptor)
        if isinstance(holder, dict) and holder.get("pid") != os.getpid() and self._holder_lives(holder):
            os.close(descriptor)  # also drops the flock; the file is left as it was
            raise SnapshotLockedError(self._in_use(holder))
        if holder is not None:
            what = _describe(holder) if isinstance(holder, dict) else "unreadable content"
            print(f"warning: {self.path}: taking over the stale lock of a training that no longer runs ({what})",
                  file=sys.stderr)  # fmt: skip
        _write(descriptor, {
            "pid": os.getpid(), "host": socket.gethostname(), "process_start": process_start(os.getpid()),
            "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        })  # fmt: skip
        self._descriptor = descriptor
        return self

    def release(self):
        """Removes the lock file (if it is still ours) and lets go of it; safe to call twice."""
        if self._descriptor is None:
            return
        try:
            if _is_file_at(self._descriptor, self.path):
                os.remove(self.path)
        finally:
            os.close(self._descriptor)
            self._descriptor = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exception):
        self.release()
        return False

    @staticmethod
    def _holder_lives(holder):
        if holder.get("host") != socket.gethostname():
            return True  # this machine cannot tell: assume it runs
        return is_alive(holder.get("pid"), holder.get("process_start"))

    def _in_use(self, holder):
        elsewhere = isinstance(holder, dict) and holder.get("host") not in (None, socket.gethostname())
        advice = ("this machine cannot tell whether it still runs; if it does not, delete " if elsewhere
                  else "if that process is not a training of this folder, delete ")  # fmt: skip
        return (f"{self.option} {self.folder} is in use by another training ({_describe(holder)}; lock file "
                f"{self.path}): wait for it to end or choose another {self.option}; {advice}{self.path}")


def _try_flock(descriptor):
    if fcntl is None:
        return True
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError:
        return True  # a file system without flock (some network mounts): the pid check alone
    return True


def _is_file_at(descriptor, path):
    try:
        on_disk = os.stat(path)
    except FileNotFoundError:
        return False
    held = os.fstat(descriptor)
    return (held.st_dev, held.st_ino) == (on_disk.st_dev, on_disk.st_ino)


def _read(descriptor):
    """The lock's JSON object, None for an empty file, the raw text when it is not a JSON object."""
    os.lseek(descriptor, 0, os.SEEK_SET)
    data = b""
    while chunk := os.read(descriptor, 65536):
        data += chunk
    if not data.strip():
        return None
    try:
        holder = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return data.decode("utf-8", errors="replace")
    return holder if isinstance(holder, dict) else str(holder)


def _write(descriptor, holder):
    os.ftruncate(descriptor, 0)
    os.lseek(descriptor, 0, os.SEEK_SET)
    os.write(descriptor, (json.dumps(holder, sort_keys=True) + "\n").encode("utf-8"))
    os.fsync(descriptor)


# --------------------------------------------------------------------------- resume

# The run configuration fields a resumed run must share with the run, and how messages name them.
RESUME_FIELDS = {
    "dataset_type": "dataset type", "phi": "phi", "input_size": "input size", "object_id": "Linemod object id",
    "num_classes": "number of classes", "class_names": "class names", "object_ids": "object ids",
}  # fmt: skip


def read_resumed_run(folder):
    """The run configuration of the run ``--resume`` continues, or None when it has no training_info.json.

    Raises:
        core.run_config.RunConfigError: the file is unreadable (names it and the key).
    """
    path = os.path.join(folder, run_config.FILENAME)
    return run_config.RunConfig.read(path) if os.path.isfile(path) else None


def check_resume(folder, config, **values):
    """Refuses to resume when this command's dataset or model differs from the run's.

    Args:
        folder (str): the ``--resume`` folder, for the message.
        config (core.run_config.RunConfig): the run's configuration.
        **values: field of :data:`RESUME_FIELDS` -> this command's value (None: not known, not checked).

    Raises:
        ResumeMismatchError: naming the field, the run's value and this command's.
    """
    for field, value in values.items():
        recorded = getattr(config, field)
        if value is None or recorded is None:
            continue  # older files lack some fields
        if _comparable(recorded) != _comparable(value):
            raise ResumeMismatchError(
                f"--resume {folder}: the run was trained with {RESUME_FIELDS[field]} {_comparable(recorded)!r} "
                f"({config.path or run_config.FILENAME}), this command gives {_comparable(value)!r}; resume with "
                "the run's dataset and options, or start a new run in another --snapshot-path"
            )


def _comparable(value):
    if isinstance(value, (list, tuple)):
        return [_comparable(item) for item in value]
    if hasattr(value, "item"):  # NumPy scalars
        return value.item()
    return value
