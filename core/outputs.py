"""Safe writing of command outputs: never delete or overwrite what the command did not create.

Every command that writes a file or folder goes through :func:`atomic_output`:

- an existing output is replaced only when it is a previous output of the same kind (the
  ``is_replaceable`` test of the caller), or when the user said ``--overwrite``; anything else is
  refused with :class:`OutputError` *before* any work is done (:func:`check_output`);
- the new output is written to a temporary folder beside the target and renamed into place only
  once it is complete, so a run that fails midway leaves the previous output whole; a file the
  writer adds beside it (OpenVINO's ``.bin``) may replace an existing one only when the output
  itself replaces a previous output (or ``--overwrite``), never a file of the user's;
- the path checked is the path written: a command that adds an extension (``--plot curve`` is
  saved as ``curve.png``) passes ``extension=".png"`` (or resolves :func:`final_path` once), so the
  check, the file written and the message are all about ``curve.png``;
- only regular files are read to recognise a previous output, and at most
  :data:`RECOGNITION_LIMIT` bytes of them; a device, pipe or socket given as an output
  (``--output /dev/full``) is refused: outputs are renamed into place, which would replace the
  device itself.

Example:
    >>> with atomic_output("model.onnx", is_replaceable=looks_like_onnx) as staged:
    ...     write_onnx(staged)          # staged is a path inside a temporary folder
"""
import contextlib
import os
import shutil
import stat
import tempfile

# The most bytes read from an existing file to recognise it as a previous output (a bigger one is
# not ours: every file the recognisers below look for is far smaller).
RECOGNITION_LIMIT = 16 * 1024 * 1024
_SPECIAL_FILES = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                  (stat.S_ISFIFO, "a named pipe (fifo)"), (stat.S_ISSOCK, "a socket"))  # fmt: skip


class OutputError(ValueError):
    """An output path that cannot be written safely: it exists and is not ours, or is unwritable."""


def _nothing_is_replaceable(path):
    return False


def final_path(path, extension=None):
    """The path a command writes for ``path`` when it adds ``extension``: ``curve`` -> ``curve.png``.

    The extension is added unless the name already ends with it (in any case): ``curve.png`` and
    ``curve.PNG`` stay, ``curve.v2`` becomes ``curve.v2.png``, ``plots/`` becomes ``plots.png``
    (a folder's own name, ``.`` or ``..``, stays as it is, for :func:`check_output` to judge).
    Check, write and report this path.

    Args:
        path (str | os.PathLike): the path the user gave.
        extension (str | None): e.g. ``".png"``; None returns ``path`` unchanged.

    Returns:
        str: the path that will be written.
    """
    path = os.fspath(path)
    if not extension or path.lower().endswith(extension.lower()):
        return path
    stripped = path.rstrip("/" + os.sep)
    if os.path.basename(stripped) in ("", ".", ".."):
        return path
    return stripped + extension


def special_file_kind(path):
    """What a device, fifo or socket at ``path`` is ("a character device"...), or None for a regular
    file, a folder or nothing (a symbolic link is followed)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    return next((name for test, name in _SPECIAL_FILES if test(mode)), None)


def is_regular_file(path):
    """True for a regular file (a symbolic link is followed): the only kind of file a recogniser reads."""
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except OSError:
        return False


def read_head(path, limit=None):
    """The bytes of a regular file of at most ``limit`` bytes (default :data:`RECOGNITION_LIMIT`), or
    None (not a regular file, unreadable or longer): what an ``is_replaceable`` test reads, so that
    it never reads a device or a pipe, nor more than the limit."""
    limit = RECOGNITION_LIMIT if limit is None else limit
    if not is_regular_file(path):
        return None
    try:
        with open(path, "rb") as file:
            data = file.read(limit + 1)
    except OSError:
        return None
    return data if len(data) <= limit else None


def check_output(path, is_replaceable=_nothing_is_replaceable, overwrite=False, option="--output", extension=None):
    """Checks, before any work, that ``path`` can be written without losing anything.

    Args:
        path (str): the file or folder the command will write.
        is_replaceable (callable): ``is_replaceable(path) -> bool``, True when the existing ``path``
            is a previous output of the same kind, which a rerun may replace. An empty folder is
            always replaceable: it holds nothing to lose.
        overwrite (bool): the user's ``--overwrite``: replace whatever is there.
        option (str): the option's name, for the message.
        extension (str | None): the extension the command adds (:func:`final_path`); the path
            checked, and returned, carries it.

    Returns:
        str: the absolute path that will be written.

    Raises:
        OutputError: ``path`` exists and may not be replaced, is a device, pipe or socket (even with
            ``overwrite``), or its folder cannot be written.
    """
    path = os.path.abspath(final_path(path, extension))
    special = special_file_kind(path)
    if special:
        raise OutputError(
            f"{option} {path}: {special}, not a file or folder; an output is written beside its path and renamed "
            "into place, which would replace it. Give the path of a file or folder to write"
        )
    empty_folder = os.path.isdir(path) and not os.path.islink(path) and not os.listdir(path)
    if os.path.lexists(path) and not (overwrite or empty_folder or is_replaceable(path)):
        kind = "folder" if os.path.isdir(path) else "file"
        raise OutputError(
            f"{option} {path}: an existing {kind} that this command did not write; it is left untouched. "
            "Choose another path, or pass --overwrite to replace it"
        )
    if os.path.realpath(path) in (os.path.realpath(os.getcwd()), os.path.realpath(os.path.expanduser("~")), "/"):
        raise OutputError(f"{option} {path}: refusing to replace the current, home or root folder")
    parent = os.path.dirname(path)
    existing = parent
    while not os.path.isdir(existing):
        if os.path.lexists(existing):
            raise OutputError(f"{option} {path}: {existing} is a file, not a folder")
        existing = os.path.dirname(existing)
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {path}: the folder {existing} is not writable")
    return path


@contextlib.contextmanager
def atomic_output(path, is_replaceable=_nothing_is_replaceable, overwrite=False, option="--output", extension=None):
    """Yields a staging path; on success moves what was written there into place.

    Everything the body writes into the staging folder (the output and any siblings it makes, such
    as OpenVINO's ``.bin`` beside the ``.xml``) is moved beside ``path`` together. Existing entries
    of the same names are moved aside first and deleted only after the new ones are in place; if a
    rename fails, they are put back. A sibling may replace an existing entry only when ``path``
    itself replaces a previous output (``is_replaceable``) or with ``overwrite``; otherwise nothing
    is moved and :class:`OutputError` names it (a writer that adds its own extension, say).

    Args:
        path (str): the final file or folder.
        is_replaceable, overwrite, option, extension: see :func:`check_output`.

    Yields:
        str: where to write (same base name as the checked path, in a temporary folder beside it).

    Raises:
        OutputError: see :func:`check_output`; or a sibling would replace an entry of the user's.
    """
    path = check_output(path, is_replaceable, overwrite, option, extension)
    parent, name = os.path.split(path)
    replaces_previous = overwrite or (os.path.lexists(path) and is_replaceable(path))
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=f".{name}.partial-", dir=parent)
    try:
        yield os.path.join(staging, name)
        if not replaces_previous:
            _refuse_clobbered_siblings(staging, parent, name, path, option)
        _move_into_place(staging, parent)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _refuse_clobbered_siblings(staging, parent, name, path, option):
    """Refuses entries written beside the output whose names are taken beside ``path`` already."""
    taken = sorted(entry for entry in os.listdir(staging)
                   if entry != name and os.path.lexists(os.path.join(parent, entry)))  # fmt: skip
    if taken:
        raise OutputError(
            f"{option} {path}: writing it also writes {os.path.join(parent, taken[0])}, an existing "
            f"{'folder' if os.path.isdir(os.path.join(parent, taken[0])) else 'file'} that this command did not "
            "write; nothing was written and it is left untouched. Choose another path, or pass --overwrite"
        )


def _move_into_place(staging, parent):
    backup = os.path.join(staging, ".previous")
    os.mkdir(backup)
    written = [entry for entry in os.listdir(staging) if entry != ".previous"]
    moved_aside, placed = [], []
    try:
        for entry in written:
            target = os.path.join(parent, entry)
            if os.path.lexists(target):
                os.replace(target, os.path.join(backup, entry))
                moved_aside.append(entry)
        for entry in written:
            os.replace(os.path.join(staging, entry), os.path.join(parent, entry))
            placed.append(entry)
    except OSError:
        for entry in placed:
            os.replace(os.path.join(parent, entry), os.path.join(staging, entry))
        for entry in moved_aside:
            os.replace(os.path.join(backup, entry), os.path.join(parent, entry))
        raise


def is_json_with_keys(keys):
    """An ``is_replaceable`` test: a JSON object file holding every one of ``keys`` (ours, from an earlier run)."""
    import json

    def test(path):
        text = read_head(path)
        try:
            data = json.loads(text) if text is not None else None
        except ValueError:  # UnicodeDecodeError included
            return False
        return isinstance(data, dict) and set(keys) <= set(data)

    return test


def is_matplotlib_png(path):
    """An ``is_replaceable`` test: a PNG that matplotlib wrote (its ``Software`` text chunk says so)."""
    if not is_regular_file(path):
        return False
    try:
        with open(path, "rb") as file:
            head = file.read(512)
    except OSError:
        return False
    return head.startswith(b"\x89PNG\r\n\x1a\n") and b"Matplotlib" in head


def starts_with_line(first_line):
    """An ``is_replaceable`` test: a text file whose first line is ``first_line`` (e.g. a CSV header)."""

    def test(path):
        if not is_regular_file(path):
            return False
        try:
            with open(path, encoding="utf-8") as file:
                return file.readline(len(first_line) + 2).rstrip("\r\n") == first_line
        except (OSError, UnicodeDecodeError):
            return False

    return test


def write_text(path, text, is_replaceable=_nothing_is_replaceable, overwrite=False, option="--output",
               extension=None):  # fmt: skip
    """Writes ``text`` to ``path`` (with ``extension`` added, :func:`final_path`) atomically (see
    :func:`atomic_output`); returns the path written."""
    with atomic_output(path, is_replaceable, overwrite, option, extension) as staged, \
            open(staged, "w", encoding="utf-8") as file:  # fmt: skip
        file.write(text)
    return final_path(path, extension)


def write_json_atomic(path, data):
    """Writes ``data`` as JSON to a temporary file beside ``path``, then renames it over ``path``.

    The one atomic JSON write, for files a run keeps up to date itself (``train_state.json`` after
    every epoch, ``training_info.json``): a kill at any moment leaves the old file or the new one,
    never half of one. It replaces ``path`` whatever is there; a path the user names goes through
    :func:`write_text` / :func:`atomic_output`, which refuse to replace what we did not write.

    Args:
        path (str): destination; its folder must exist.
        data: JSON-serialisable; NumPy scalars and arrays are written as numbers and lists.

    Returns:
        str: ``path``.
    """
    import json

    descriptor, temporary = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), prefix=".tmp_", suffix=".json")
    try:
        with os.fdopen(descriptor, "w", encoding="utf-8") as file:
            json.dump(data, file, indent=2, sort_keys=True, default=_numpy_to_json)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.remove(temporary)
        raise
    return path


def _numpy_to_json(value):
    """``json.dump``'s fallback: NumPy scalars and arrays as plain numbers and lists."""
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
