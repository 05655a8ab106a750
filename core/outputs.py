"""Safe writing of command outputs: never delete or overwrite what the command did not create.

Every command that writes a file or folder goes through :func:`atomic_output`:

- an existing output is replaced only when it is a previous output of the same kind (the
  ``is_replaceable`` test of the caller), or when the user said ``--overwrite``; anything else is
  refused with :class:`OutputError` *before* any work is done (:func:`check_output`);
- the new output is written to a temporary folder beside the target and renamed into place only
  once it is complete, so a run that fails midway leaves the previous output whole.

Example:
    >>> with atomic_output("model.onnx", is_replaceable=looks_like_onnx) as staged:
    ...     write_onnx(staged)          # staged is a path inside a temporary folder
"""
import contextlib
import os
import shutil
import tempfile


class OutputError(ValueError):
    """An output path that cannot be written safely: it exists and is not ours, or is unwritable."""


def _nothing_is_replaceable(path):
    return False


def check_output(path, is_replaceable=_nothing_is_replaceable, overwrite=False, option="--output"):
    """Checks, before any work, that ``path`` can be written without losing anything.

    Args:
        path (str): the file or folder the command will write.
        is_replaceable (callable): ``is_replaceable(path) -> bool``, True when the existing ``path``
            is a previous output of the same kind, which a rerun may replace. An empty folder is
            always replaceable: it holds nothing to lose.
        overwrite (bool): the user's ``--overwrite``: replace whatever is there.
        option (str): the option's name, for the message.

    Returns:
        str: the absolute path.

    Raises:
        OutputError: ``path`` exists and may not be replaced, or its folder cannot be written.
    """
    path = os.path.abspath(os.fspath(path))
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
def atomic_output(path, is_replaceable=_nothing_is_replaceable, overwrite=False, option="--output"):
    """Yields a staging path; on success moves what was written there into place.

    Everything the body writes into the staging folder (the output and any siblings it makes, such
    as OpenVINO's ``.bin`` beside the ``.xml``) is moved beside ``path`` together. Existing entries
    of the same names are moved aside first and deleted only after the new ones are in place; if a
    rename fails, they are put back.

    Args:
        path (str): the final file or folder.
        is_replaceable, overwrite, option: see :func:`check_output`.

    Yields:
        str: where to write (same base name as ``path``, in a temporary folder beside it).

    Raises:
        OutputError: see :func:`check_output`.
    """
    path = check_output(path, is_replaceable, overwrite, option)
    parent, name = os.path.split(path)
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=f".{name}.partial-", dir=parent)
    try:
        yield os.path.join(staging, name)
        _move_into_place(staging, parent)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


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
        try:
            with open(path, encoding="utf-8") as file:
                data = json.load(file)
        except (OSError, ValueError):
            return False
        return isinstance(data, dict) and set(keys) <= set(data)

    return test


def is_matplotlib_png(path):
    """An ``is_replaceable`` test: a PNG that matplotlib wrote (its ``Software`` text chunk says so)."""
    try:
        with open(path, "rb") as file:
            head = file.read(512)
    except OSError:
        return False
    return head.startswith(b"\x89PNG\r\n\x1a\n") and b"Matplotlib" in head


def starts_with_line(first_line):
    """An ``is_replaceable`` test: a text file whose first line is ``first_line`` (e.g. a CSV header)."""

    def test(path):
        try:
            with open(path, encoding="utf-8") as file:
                return file.readline().rstrip("\r\n") == first_line
        except (OSError, UnicodeDecodeError):
            return False

    return test


def write_text(path, text, is_replaceable=_nothing_is_replaceable, overwrite=False, option="--output"):
    """Writes ``text`` to ``path`` atomically (see :func:`atomic_output`)."""
    with atomic_output(path, is_replaceable, overwrite, option) as staged, open(staged, "w", encoding="utf-8") as file:
        file.write(text)
    return path
