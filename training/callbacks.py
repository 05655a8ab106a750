"""The training's callbacks, and the order they run in (:func:`create_callbacks`).

Besides the checkpoint and schedule callbacks of ``training.checkpoints``:

- :class:`TimeBudget`: stops at the first epoch end after a wall-time budget, so that the run
  still ends with an evaluation and its checkpoints;
- :class:`FillMissingLogs`: puts NaN for metrics of epochs without an evaluation, so that the CSV
  log keeps a fixed set of columns.

Example:
    >>> callbacks, guard = create_callbacks(args, training_model, prediction_model, evaluation_generator,
    ...                                     "ADD", chief=True, resume_state=None)  # doctest: +SKIP
"""
import os
import time

import keras

from eval.callback import Evaluate
from eval.evaluator import LOG_KEYS
from training.checkpoints import BestCheckpoint, LastCheckpoint, LinearWarmup, NaNGuard, PlateauScheduler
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


def create_callbacks(args, training_model, prediction_model, evaluation_generator, monitor, chief, resume_state):
    """The callbacks, in the order that makes each see the previous ones' log entries.

    Order: NaN guard, time budget, warm-up, evaluation (adds the metrics to the logs), best
    checkpoint, ReduceLROnPlateau, NaN fill-in, last checkpoint (saves the monitors' updated
    state), CSV log, TensorBoard.

    Args:
        args (argparse.Namespace): train.py's options.
        training_model (keras.Model): the compiled training model (unused: Keras sets it on each
            callback; kept so that callers name what the callbacks act on).
        prediction_model (keras.Model): evaluated by the evaluation callback.
        evaluation_generator: the evaluation reader/generator.
        monitor (str): the metric whose best value is checkpointed.
        chief (bool): this process writes the files (``training.distribute.is_chief``).
        resume_state (dict | None): the training state of a resumed run.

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
        callbacks.append(keras.callbacks.CSVLogger(os.path.join(args.snapshot_path, "training_log.csv"),
                                                   append=bool(args.resume)))
        if args.tensorboard_dir:
            callbacks.append(keras.callbacks.TensorBoard(log_dir=args.tensorboard_dir, write_graph=False))
    return callbacks, guard
