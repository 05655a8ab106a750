"""The training's callbacks, and the order they run in (:func:`create_callbacks`).

Besides the checkpoint and schedule callbacks of ``training.checkpoints``:

- :class:`TimeBudget`: stops at the first epoch end after a wall-time budget, so that the run
  still ends with an evaluation and its checkpoints;
- :class:`FillMissingLogs`: puts NaN for metrics of epochs without an evaluation, so that the CSV
  log keeps a fixed set of columns;
- :class:`TrainingLog`: ``training_log.csv``, whose rows always match its header, resumed or not.

Example:
    >>> callbacks, guard = create_callbacks(args, training_model, prediction_model, evaluation_generator,
    ...                                     "ADD", chief=True, resume_state=None)  # doctest: +SKIP
"""
import csv
import io
import os
import tempfile
import time

import keras

from core import run_config
from eval.callback import Evaluate
from eval.evaluator import LOG_KEYS
from training.checkpoints import (
    TRAINING_LOG_FILENAME,
    BestCheckpoint,
    LastCheckpoint,
    LinearWarmup,
    NaNGuard,
    PlateauScheduler,
)
from training.distribute import any_worker
from training.recipes import PLATEAU_FACTOR, PLATEAU_MIN_DELTA, PLATEAU_MIN_LR, PLATEAU_MONITOR, PLATEAU_PATIENCE
from training.run import best_checkpoint_name, input_size_of


class TimeBudget(keras.callbacks.Callback):
    """Stops training at the first epoch end after ``minutes`` of wall time.

    Placed before the evaluation callback, it lets that callback know (``exhausted``) that this
    epoch is the last, so the run still ends with an evaluation and its checkpoints.

    Under a multi-worker strategy the workers stop together, after the epoch where the first of
    them ran out of time (see :func:`any_worker`).

    Args:
        minutes (float | None): the budget; None or 0 disables it.
    """

    def __init__(self, minutes):
        super().__init__()
        self.seconds = None if not minutes else float(minutes) * 60.0
        self.exhausted = False
        self._start = None

    def on_train_begin(self, logs=None):
        self._start = time.monotonic()

    def on_epoch_end(self, epoch, logs=None):
        if self.seconds is None or self._start is None:
            return
        elapsed = time.monotonic() - self._start
        if any_worker(self.model, elapsed >= self.seconds):
            self.exhausted = True
            self.model.stop_training = True
            print(f"\ntime budget of {self.seconds / 60:.1f} min used up after epoch {epoch + 1} "
                  f"({elapsed / 60:.1f} min): stopping", flush=True)


class FillMissingLogs(keras.callbacks.Callback):
    """Adds NaN for every expected key missing from an epoch's logs (CSVLogger fixes its columns
    at the first epoch, and evaluations may run only every N epochs)."""

    def __init__(self, keys):
        super().__init__()
        self.keys = tuple(keys)

    def on_epoch_end(self, epoch, logs=None):
        if logs is None:
            return
        for key in self.keys:
            logs.setdefault(key, float("nan"))


class TrainingLog(keras.callbacks.Callback):
    """``training_log.csv``: one row per epoch, rewritten atomically at each epoch end.

    A new log's columns are ``epoch`` and the first epoch's log keys, sorted. A resumed run keeps
    the file's header: a column it does not log (``--no-evaluation`` after evaluated epochs) is
    written as ``nan``, as :class:`FillMissingLogs` fills it, and a key the file has no column for
    widens the header (``nan`` in the earlier rows), so that no row is ever appended under a header
    that does not name its values. The rows of epochs the resumed run repeats (after its last
    checkpoint) are dropped.

    Args:
        path (str): the CSV file.
        initial_epoch (int | None): the epoch a resumed run starts at (None: a new log, replacing
            any file there).

    Raises:
        ValueError: the existing file has no ``epoch`` column or a row whose epoch is not a number.
    """

    def __init__(self, path, initial_epoch=None):
        super().__init__()
        self.path = path
        self.columns, self.rows = None, []
        if initial_epoch is not None and os.path.isfile(path):
            self.columns, rows = _read_log(path)
            self.rows = [row for row in rows if row["epoch"] < initial_epoch]

    def on_epoch_end(self, epoch, logs=None):
        values = {key: _csv_value(value) for key, value in (logs or {}).items()}
        if self.columns is None:
            self.columns = ["epoch", *sorted(values)]
        self.columns += sorted(set(values) - set(self.columns))
        self.rows.append({**values, "epoch": int(epoch)})
        text = io.StringIO()
        writer = csv.writer(text)  # the excel dialect, as keras' CSVLogger wrote earlier logs
        writer.writerow(self.columns)
        writer.writerows([row.get(column, "nan") for column in self.columns] for row in self.rows)
        _replace_file(self.path, text.getvalue())


def _read_log(path):
    with open(path, newline="", encoding="utf-8") as file:
        lines = list(csv.reader(file))
    if not lines or not lines[0] or lines[0][0] != "epoch":
        raise ValueError(f"{path}: not a training log (its first column must be 'epoch'); move it away to resume")
    columns, rows = lines[0], []
    for number, line in enumerate(lines[1:], start=2):
        try:
            epoch = int(line[0])
        except (IndexError, ValueError):
            raise ValueError(f"{path}: line {number}: the epoch is not a whole number") from None
        rows.append({**dict(zip(columns, line)), "epoch": epoch})
    return columns, rows


def _csv_value(value):
    if isinstance(value, str):
        return value
    try:
        return repr(float(value))
    except (TypeError, ValueError):
        return str(value)


def _replace_file(path, text):
    """Writes ``text`` to a temporary file beside ``path`` and renames it over ``path``: a kill leaves the old file."""
    descriptor, temporary = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), prefix=".tmp_", suffix=".csv")
    try:
        with os.fdopen(descriptor, "w", newline="", encoding="utf-8") as file:
            file.write(text)
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.remove(temporary)
        raise


def create_callbacks(args, training_model, prediction_model, evaluation_generator, monitor, chief, resume_state,
                     initial_epoch=0):
    """The callbacks, in the order that makes each see the previous ones' log entries.

    Order: NaN guard, time budget, warm-up, evaluation (adds the metrics to the logs), best
    checkpoint, ReduceLROnPlateau, NaN fill-in, last checkpoint (saves the monitors' updated
    state), CSV log (:class:`TrainingLog`), TensorBoard.

    Args:
        args (argparse.Namespace): train.py's options.
        training_model (keras.Model): the compiled training model (unused: Keras sets it on each
            callback; kept so that callers name what the callbacks act on).
        prediction_model (keras.Model): evaluated by the evaluation callback.
        evaluation_generator: the evaluation reader/generator.
        monitor (str): the metric whose best value is checkpointed.
        chief (bool): this process writes the files (``training.distribute.is_chief``).
        resume_state (dict | None): the training state of a resumed run.
        initial_epoch (int): the epoch the run starts at (the CSV log drops rows from there on).

    Returns:
        tuple[list[keras.callbacks.Callback], NaNGuard]: the callbacks and their NaN guard.
    """
    resume_state = resume_state or {}
    monitors_state = resume_state.get("monitors", {})
    guard = NaNGuard()
    budget = TimeBudget(args.time_budget)
    decay_steps = args.epochs * args.steps if args.lr_schedule == "cosine" else None
    callbacks = [guard, budget, LinearWarmup(args.lr, args.warmup_steps, decay_steps)]
    if args.evaluation:
        callbacks.append(Evaluate(
            evaluation_generator,
            prediction_model,
            input_size=input_size_of(args),
            every=args.eval_every,
            last_epoch=args.epochs,
            max_images=args.max_eval_images,
            save_path=args.validation_image_save_path if chief else None,
            tensorboard_dir=os.path.join(args.tensorboard_dir, "evaluation") if (chief and args.tensorboard_dir) else None,
            guard=guard,
            budget=budget,
            verbose=args.verbose > 0,
        ))  # fmt: skip
    checkpoints = []
    if args.snapshots and args.evaluation and chief:
        checkpoints.append(BestCheckpoint(
            os.path.join(args.snapshot_path, best_checkpoint_name(args, monitor)),
            monitor=monitor, mode="max", guard=guard,
            initial_best=monitors_state.get(monitor, {}).get("best"),
            tie_breaker=PLATEAU_MONITOR,
            initial_tie_best=monitors_state.get(monitor, {}).get("tie_best"),
            verbose=args.verbose > 0,
            training_info_path=os.path.join(args.snapshot_path, run_config.FILENAME),
        ))  # fmt: skip
    plateau = PlateauScheduler(
        initial_state=monitors_state.get(PLATEAU_MONITOR),
        monitor=PLATEAU_MONITOR, factor=PLATEAU_FACTOR, patience=PLATEAU_PATIENCE, verbose=1,
        mode="min", min_delta=PLATEAU_MIN_DELTA, cooldown=0, min_lr=PLATEAU_MIN_LR,
    )  # fmt: skip
    schedulers = [plateau] if args.lr_schedule == "plateau" else []
    callbacks += checkpoints + schedulers + [FillMissingLogs(LOG_KEYS if args.evaluation else ())]
    if args.snapshots and chief:
        callbacks.append(LastCheckpoint(
            args.snapshot_path, args.steps, guard=guard, monitors=checkpoints + schedulers,
            extra_state={"argv": getattr(args, "argv", None), "recipe": args.recipe, "seed": args.seed},
        ))  # fmt: skip
    if chief:
        callbacks.append(TrainingLog(os.path.join(args.snapshot_path, TRAINING_LOG_FILENAME),
                                     initial_epoch=initial_epoch if args.resume else None))
        if args.tensorboard_dir:
            callbacks.append(keras.callbacks.TensorBoard(log_dir=args.tensorboard_dir, write_graph=False))
    return callbacks, guard
