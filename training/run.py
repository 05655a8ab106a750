"""What a training run is besides its model: output folders, seed, names, ``training_info.json``.

:class:`RunFolders` claims the folders a run writes: created and checked before any data is read,
the snapshot folder locked (``training.lock``) and refused when it holds another run, and
everything it created removed again when the start fails.

Example:
    >>> best_checkpoint_name(argparse.Namespace(phi=0, dataset_type="linemod"), "ADD")  # doctest: +SKIP
    'phi_0_linemod_best_ADD.weights.h5'
"""
import importlib.util
import os
import shutil
import signal
import sys
import tempfile

import keras

from core import run_config
from training import lock
from training.checkpoints import LAST_WEIGHTS_FILENAME, TRAINING_LOG_FILENAME, TRAINING_STATE_FILENAME

# The files that make a folder a run's: one of them, and the folder is not a new run's to write.
RUN_FILES = (run_config.FILENAME, TRAINING_STATE_FILENAME, TRAINING_LOG_FILENAME)
WEIGHTS_SUFFIX = ".weights.h5"


class SnapshotPathError(OSError):
    """The snapshot (or log) folder cannot be created or written, or holds another run."""


def check_writable_dir(path, what="--snapshot-path"):
    """Creates ``path`` if needed and proves that a file can be written there.

    Args:
        path (str): the folder.
        what (str): the option name, for the message.

    Raises:
        SnapshotPathError: naming the folder and the reason.
    """
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write_test_"):
            pass
    except OSError as error:
        raise SnapshotPathError(f"{what} {path!r} is not writable: {error.strerror or error}") from error


def run_files(folder):
    """The files of :data:`RUN_FILES` and the ``*.weights.h5`` checkpoints in ``folder``, sorted."""
    try:
        names = os.listdir(folder)
    except (FileNotFoundError, NotADirectoryError):
        return []
    return sorted(name for name in names if name in RUN_FILES or name.endswith(WEIGHTS_SUFFIX))


def _missing_folders(path):
    """The folders that creating ``path`` makes, deepest first (empty when it exists)."""
    missing, path = [], os.path.abspath(path)
    while not os.path.exists(path):
        missing.append(path)
        parent = os.path.dirname(path)
        if parent == path:
            break
        path = parent
    return missing


class RunFolders(keras.callbacks.Callback):
    """The folders one run writes, claimed for the run; a start that fails leaves nothing behind.

    Used as a context manager around the run. On entry it creates ``--snapshot-path``, takes its
    lock (:class:`training.lock.RunLock`), refuses it when it holds another run (:func:`run_files`)
    unless ``--resume`` continues that very run or ``--overwrite`` was given, then creates and
    checks the TensorBoard and validation-image folders. On exit it releases the lock; when the run
    failed (an error, Ctrl-C) before its first epoch ended, it first removes what the run added: the
    folders it created, and in a snapshot folder that existed, the entries that were not there (the
    lock kept other trainings out meanwhile). Passed as the last callback, its first epoch end marks
    the run as started: from then on everything stays, to be resumed.

    A process that is not the chief (multi-worker) writes nothing, so it claims and creates nothing.

    Args:
        args (argparse.Namespace): train.py's options (``snapshot_path``, ``tensorboard_dir``,
            ``validation_image_save_path``, ``resume``, ``overwrite``).
        chief (bool): this process writes the files.
    """

    def __init__(self, args, chief=True):
        super().__init__()
        self.args = args
        self.chief = chief
        self.started = False
        self._lock = None
        self._created = []  # (folder, the folders its creation made, deepest first)
        self._snapshot_entries = None  # the snapshot folder's entries before the run, when it existed

    def __enter__(self):
        if not self.chief:
            return self
        args = self.args
        try:
            self._claim(args.snapshot_path, "--snapshot-path")
            self._snapshot_entries = set() if self._created else set(os.listdir(args.snapshot_path))
            self._lock = lock.RunLock(args.snapshot_path).acquire()
            self._refuse_another_run()
            if args.tensorboard_dir and importlib.util.find_spec("tensorboard") is None:
                print("warning: the tensorboard package is not installed (pip install tensorboard); "
                      "no TensorBoard logs will be written", file=sys.stderr)  # fmt: skip
                args.tensorboard_dir = ""
            if args.tensorboard_dir:
                self._claim(args.tensorboard_dir, "--tensorboard-dir")
            if args.validation_image_save_path:
                self._claim(args.validation_image_save_path, "--validation-image-save-path")
        except BaseException:
            self._undo()
            raise
        self._previous_handler = _set_sigint(self._on_interrupt)
        return self

    def __exit__(self, kind, error, traceback):
        if getattr(self, "_previous_handler", None) is not None:
            _set_sigint(self._previous_handler)
            self._previous_handler = None
        if error is not None and not self.started:
            self._undo()
        else:
            self._release()
        return False

    def _on_interrupt(self, signum, frame):
        """Ctrl-C: the same clean-up as any error (a run not yet started leaves nothing, the lock is
        released), then exit 130 at once. No KeyboardInterrupt is raised through TensorFlow: one
        raised while it traces the graph can crash the interpreter (a segfault, 1 in 10 tries)."""
        sys.stdout.flush()
        print("\ntrain.py: interrupted", file=sys.stderr, flush=True)
        self.__exit__(KeyboardInterrupt, KeyboardInterrupt(), None)
        os._exit(130)

    def on_epoch_end(self, epoch, logs=None):
        self.started = True

    def clear_previous_run(self):
        """``--overwrite``: deletes the previous run's files of :func:`run_files` (nothing else)."""
        removed = run_files(self.args.snapshot_path)
        for name in removed:
            path = os.path.join(self.args.snapshot_path, name)
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path)
            else:
                os.remove(path)
        if self._snapshot_entries is not None:
            self._snapshot_entries -= set(removed)
        if removed:
            print(f"--overwrite: removed the previous run's {', '.join(removed)} from {self.args.snapshot_path}")

    def _claim(self, path, option):
        missing = _missing_folders(path)
        if missing:
            self._created.append((path, missing))  # before creating: a half-made path is removed too
        check_writable_dir(path, option)

    def _refuse_another_run(self):
        args = self.args
        found = run_files(args.snapshot_path)
        continues = bool(args.resume) and os.path.realpath(args.resume) == os.path.realpath(args.snapshot_path)
        if found and not continues and not args.overwrite:
            raise SnapshotPathError(
                f"--snapshot-path {args.snapshot_path} holds another run ({', '.join(found)}); pass --resume "
                f"{args.snapshot_path} to continue it, or --overwrite to replace it, or choose another --snapshot-path"
            )

    def _release(self):
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def _undo(self):
        """Removes what this run added (in the snapshot folder only while it holds the lock), releases the lock."""
        snapshot = os.path.abspath(self.args.snapshot_path)
        try:
            if self._lock is not None and self._snapshot_entries is not None:
                for name in set(os.listdir(snapshot)) - self._snapshot_entries - {lock.LOCK_FILENAME}:
                    _remove(os.path.join(snapshot, name))
        finally:
            self._release()
        for path, missing in reversed(self._created):
            if os.path.abspath(path) != snapshot:
                _remove(path)  # a TensorBoard or image folder this run created
            for folder in missing:
                try:
                    os.rmdir(folder)  # only when empty: never what another process wrote beside us
                except FileNotFoundError:
                    continue
                except OSError:
                    break
        self._created = []


def _remove(path):
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path, ignore_errors=True)
    elif os.path.lexists(path):
        os.remove(path)


def seed_everything(args):
    """Seeds weights, shuffling and augmentation with ``args.seed`` (drawn and printed when None)."""
    if args.seed is None:
        args.seed = int.from_bytes(os.urandom(4), "little") % (2**31)
        print(f"seed: {args.seed} (pass --seed {args.seed} to repeat this run)")
    keras.utils.set_random_seed(args.seed)


def input_size_of(args):
    """The network input size this run uses (``run_config.resolve_input_size``)."""
    return run_config.resolve_input_size(args.phi, args.input_size)


def monitored_metric(args, generator):
    """The metric whose best value is checkpointed, as the original chose it."""
    if args.dataset_type == "linemod":
        label = generator.object_id_to_label(args.object_id)
        return "ADD-S" if generator.is_symmetric(label) else "ADD"
    return "ADD(-S)"


def best_checkpoint_name(args, monitor):
    """File name of the best checkpoint, the original's pattern with Keras 3's weights suffix."""
    return f"phi_{args.phi}_{args.dataset_type}_best_{monitor}.weights.h5"


def write_training_info(args, generator, snapshot_path, monitor):
    """The run configuration (``training_info.json``) every command reads next to the checkpoints.

    ``best_checkpoint`` names the best checkpoint only once that file exists (``BestCheckpoint``
    fills it in when it first saves one); ``last_checkpoint`` is None with ``--no-snapshots``.

    Returns:
        core.run_config.RunConfig: what was written.
    """
    best = best_checkpoint_name(args, monitor)
    config = run_config.RunConfig(
        phi=args.phi,
        input_size=input_size_of(args),
        num_classes=generator.num_classes(),
        class_names=list(generator.class_names),
        object_ids=[int(i) for i in generator.object_ids],
        symmetric=[bool(flag) for flag in generator.symmetric_flags()],
        diameters=[float(generator.diameters[label]) for label in range(generator.num_classes())],
        models_info_path=_models_info_path(args, generator),
        translation_scale=float(generator.translation_scale),
        score_threshold=float(args.score_threshold),
        dataset_type=args.dataset_type,
        dataset_path=os.path.abspath(dataset_path(args)),
        object_id=getattr(args, "object_id", None),
        monitor=monitor,
        best_checkpoint=best if os.path.isfile(os.path.join(snapshot_path, best)) else None,
        last_checkpoint=LAST_WEIGHTS_FILENAME if getattr(args, "snapshots", True) else None,
        recipe=args.recipe,
        original_bifpn_outputs=bool(getattr(args, "original_bifpn_outputs", False)),
    )
    config.write(os.path.join(snapshot_path, run_config.FILENAME))
    return config


def _models_info_path(args, generator):
    """The dataset's models_info file (the readers do not expose it; the layouts fix its place)."""
    path = getattr(generator, "models_info_path", None)
    if path is None:
        name = "models_info.json" if args.dataset_type == "bop" else "models_info.yml"
        path = os.path.join(dataset_path(args), "models", name)
    return os.path.abspath(path) if os.path.isfile(path) else None


def dataset_path(args):
    """The dataset root the dataset subcommand was given ('' when none)."""
    for name in ("linemod_path", "occlusion_path", "bop_path", "dataset_path", "path"):
        if getattr(args, name, None):
            return getattr(args, name)
    return ""


def _set_sigint(handler):
    """Installs ``handler`` for SIGINT and returns the previous one (None outside the main thread, or
    where SIGINT is ignored, as for a shell script's background job: that stays so)."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        return None
    try:
        return signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread: Python lets only the main thread set handlers
        return None
