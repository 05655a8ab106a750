"""Checkpoints that survive a kill, resumable schedules, and the NaN guard (``train.py --resume``).

- :class:`LastCheckpoint`: the "last" weights + optimiser state, written atomically each epoch,
  with a JSON of the training state beside it, so that ``train.py --resume`` can continue
  (:func:`restore_last_checkpoint`);
- :class:`NaNGuard`: stops at the first non-finite loss, naming the step, and keeps the last good
  checkpoint untouched;
- :class:`LinearWarmup`: a linear learning-rate ramp over the first steps (the CPU recipes need it;
  the paper's recipe does not use it), read from the optimiser's step so a resumed run continues it;
- :class:`PlateauScheduler`, :class:`BestCheckpoint`: Keras' ReduceLROnPlateau and ModelCheckpoint
  made NaN-safe (an evaluation without any detection has no mean point distance) and resumable.

Example:
    >>> callbacks = [NaNGuard(), LastCheckpoint("snapshots", steps_per_epoch=100)]  # doctest: +SKIP
"""
import json
import math
import os

import keras

from core import run_config
from core.outputs import write_json_atomic

LAST_WEIGHTS_FILENAME = "last.weights.h5"
TRAINING_STATE_FILENAME = "train_state.json"
TRAINING_LOG_FILENAME = "training_log.csv"


class TrainingDivergedError(RuntimeError):
    """The loss became NaN or infinite; the message names the step."""


def read_training_state(snapshot_path):
    """The training state JSON of a run, as :class:`LastCheckpoint` wrote it.

    Args:
        snapshot_path (str): the run's snapshot folder.

    Returns:
        dict: ``epoch`` (completed epochs), ``iterations``, ``learning_rate``, ``monitors`` ...

    Raises:
        FileNotFoundError: no state or no last checkpoint in the folder.
        ValueError: the state file is not valid JSON or lacks a field.
    """
    state_path = os.path.join(snapshot_path, TRAINING_STATE_FILENAME)
    weights_path = os.path.join(snapshot_path, LAST_WEIGHTS_FILENAME)
    for path in (state_path, weights_path):
        if not os.path.isfile(path):
            raise FileNotFoundError(f"--resume {snapshot_path}: {os.path.basename(path)} not found (no completed epoch?)")
    try:
        with open(state_path, encoding="utf-8") as file:
            state = json.load(file)
    except json.JSONDecodeError as error:
        raise ValueError(f"{state_path}: not valid JSON ({error})") from error
    for field in ("epoch", "iterations", "learning_rate"):
        if field not in state:
            raise ValueError(f"{state_path}: missing field '{field}'")
    return state


def _optimizer_iterations(model):
    return int(keras.ops.convert_to_numpy(model.optimizer.iterations))


def _learning_rate(model):
    return float(keras.ops.convert_to_numpy(model.optimizer.learning_rate))


class NaNGuard(keras.callbacks.Callback):
    """Stops training at the first non-finite loss and remembers where it happened.

    Other callbacks of this module check :attr:`diverged` and skip their work, so the last good
    checkpoint is never overwritten with NaN weights.
    """

    def __init__(self):
        super().__init__()
        self.diverged = False
        self.message = None
        self._epoch = 0

    def on_epoch_begin(self, epoch, logs=None):
        self._epoch = epoch

    def on_train_batch_end(self, batch, logs=None):
        loss = (logs or {}).get("loss")
        if loss is None or self.diverged:
            return
        if not math.isfinite(float(loss)):
            step = _optimizer_iterations(self.model)
            self.diverged = True
            self.message = (
                f"loss became {float(loss)} at step {step} (epoch {self._epoch + 1}, batch {batch + 1}); "
                "training stopped, the last good checkpoint was kept"
            )
            print(f"\n{self.message}", flush=True)
            self.model.stop_training = True


class LinearWarmup(keras.callbacks.Callback):
    """Linear learning-rate warm-up, optionally followed by a cosine decay.

    The rate ramps from ``target / warmup_steps`` to ``target`` over the first ``warmup_steps``
    steps; with ``decay_steps`` it then follows a half cosine down to ``final_fraction · target``
    at step ``decay_steps`` and stays there. It reads the optimiser's step counter, so a resumed run
    continues the schedule where it was. Without ``decay_steps`` the rate is left alone after the
    warm-up (ReduceLROnPlateau may change it).

    Args:
        target_learning_rate (float): the rate reached at the end of the ramp.
        steps (int): warm-up length in optimiser steps; 0 disables the ramp.
        decay_steps (int | None): the step where the cosine reaches its floor.
        final_fraction (float): the floor as a fraction of the target.
    """

    def __init__(self, target_learning_rate, steps, decay_steps=None, final_fraction=0.01):
        super().__init__()
        self.target_learning_rate = float(target_learning_rate)
        self.steps = int(steps)
        self.decay_steps = None if not decay_steps else int(decay_steps)
        self.final_fraction = float(final_fraction)

    def learning_rate(self, step):
        """The scheduled rate before optimiser step ``step`` (0-based), or None to leave it."""
        if step < self.steps:
            return self.target_learning_rate * (step + 1) / self.steps
        if self.decay_steps is None:
            return self.target_learning_rate if step == self.steps else None
        progress = min(1.0, (step - self.steps) / max(1, self.decay_steps - self.steps))
        cosine = 0.5 * (1.0 + math.cos(math.pi * progress))
        return self.target_learning_rate * (self.final_fraction + (1.0 - self.final_fraction) * cosine)

    def on_train_batch_begin(self, batch, logs=None):
        rate = self.learning_rate(_optimizer_iterations(self.model))
        if rate is not None:
            self.model.optimizer.learning_rate = rate

    def on_epoch_end(self, epoch, logs=None):
        if logs is not None:
            logs.setdefault("learning_rate", _learning_rate(self.model))


def _nan_safe_improvement(callback, monitor_value, reference_value):
    """An evaluation without detections gives NaN; it never improves, and never becomes the best."""
    if monitor_value is None or not math.isfinite(float(monitor_value)):
        return False
    if reference_value is None or not math.isfinite(float(reference_value)):
        return True
    return bool(callback.monitor_op(monitor_value - callback.min_delta, reference_value))


class PlateauScheduler(keras.callbacks.ReduceLROnPlateau):
    """ReduceLROnPlateau that ignores NaN evaluations' values and can start from a saved state.

    Epochs without an evaluation do not carry the monitored key, so ``patience`` counts
    evaluations, not epochs.

    Args:
        initial_state (dict | None): ``best``, ``wait``, ``cooldown_counter`` of a resumed run.
        **kwargs: ReduceLROnPlateau arguments.
    """

    def __init__(self, initial_state=None, **kwargs):
        super().__init__(**kwargs)
        self.initial_state = initial_state or {}

    def on_train_begin(self, logs=None):
        super().on_train_begin(logs)
        for key in ("best", "wait", "cooldown_counter"):
            if self.initial_state.get(key) is not None:
                setattr(self, key, self.initial_state[key])

    def _is_improvement(self, monitor_value, reference_value):
        return _nan_safe_improvement(self, monitor_value, reference_value)

    def on_epoch_end(self, epoch, logs=None):
        if logs is not None and logs.get(self.monitor) is None:
            # An epoch without evaluation: nothing to compare, and no warning for it.
            logs["learning_rate"] = _learning_rate(self.model)
            return
        super().on_epoch_end(epoch, logs)

    def state(self):
        """The values to restore on resume."""
        best = None if self.best is None else float(self.best)
        return {"best": best, "wait": int(self.wait), "cooldown_counter": int(self.cooldown_counter)}


class BestCheckpoint(keras.callbacks.Callback):
    """Keeps the weights of the best evaluation so far, written atomically (temporary file, rename).

    Keras' ModelCheckpoint writes in place, so a kill during the write would lose the best
    checkpoint; this one never leaves a partial file. NaN values never count as the best.

    Args:
        filepath (str): destination, ending in ``.weights.h5``.
        monitor (str): the metric key in the logs.
        mode (str): ``max`` or ``min``.
        guard (NaNGuard | None): skip saving once training diverged.
        initial_best (float | None): best value of a resumed run.
        min_delta (float): the margin an improvement needs.
        verbose (int): print a line when saving.
        tie_breaker (str | None): a log key, lower is better, that decides between equal values of
            ``monitor`` (e.g. the mean point distance while ADD is still 0).
        initial_tie_best (float | None): its best value of a resumed run.
        training_info_path (str | None): a ``training_info.json`` whose ``best_checkpoint`` is set to
            this file once it exists (train.py writes it as null until then).
    """

    def __init__(self, filepath, monitor, mode="max", guard=None, initial_best=None, min_delta=0.0, verbose=1,
                 tie_breaker=None, initial_tie_best=None, training_info_path=None):
        super().__init__()
        if mode not in ("max", "min"):
            raise ValueError(f"BestCheckpoint: mode must be 'max' or 'min', got {mode!r}")
        if not filepath.endswith(".weights.h5"):
            raise ValueError(f"BestCheckpoint: {filepath!r} must end in .weights.h5")
        self.filepath = filepath
        self.monitor = monitor
        self.mode = mode
        self.guard = guard
        self.best = initial_best
        # Signed as in Keras' MonitorCallback: an improvement is op(value - min_delta, best).
        self.min_delta = abs(min_delta) if mode == "max" else -abs(min_delta)
        self.verbose = verbose
        self.tie_breaker = tie_breaker
        self.tie_best = initial_tie_best
        self.training_info_path = training_info_path

    def monitor_op(self, value, reference):
        return value > reference if self.mode == "max" else value < reference

    def on_epoch_end(self, epoch, logs=None):
        if self.guard is not None and self.guard.diverged:
            return
        logs = logs or {}
        current = logs.get(self.monitor)
        tie_value = logs.get(self.tie_breaker) if self.tie_breaker else None
        if not (_nan_safe_improvement(self, current, self.best) or self._wins_tie(current, tie_value)):
            return
        folder, name = os.path.split(self.filepath)
        temporary = os.path.join(folder, ".tmp_" + name)
        self.model.save_weights(temporary, overwrite=True)
        os.replace(temporary, self.filepath)
        self._record_in_training_info()
        if self.verbose:
            tie = f", {self.tie_breaker} {float(tie_value):.1f}" if tie_value is not None else ""
            print(f"\nEpoch {epoch + 1}: best {self.monitor} so far ({float(current):.4f}{tie}, previous best "
                  f"{self.best}), saved {self.filepath}", flush=True)
        self.best = float(current)
        self.tie_best = None if tie_value is None or not math.isfinite(float(tie_value)) else float(tie_value)

    def _record_in_training_info(self):
        if not self.training_info_path or not os.path.isfile(self.training_info_path):
            return
        config = run_config.RunConfig.read(self.training_info_path)
        name = os.path.basename(self.filepath)
        if config.best_checkpoint != name:
            config.replace(best_checkpoint=name).write(self.training_info_path)

    def _wins_tie(self, current, tie_value):
        if current is None or self.best is None or tie_value is None or not math.isfinite(float(tie_value)):
            return False
        if float(current) != float(self.best):
            return False
        return self.tie_best is None or float(tie_value) < self.tie_best

    def state(self):
        """The values to restore on resume."""
        return {"best": self.best, "tie_best": self.tie_best}


class LastCheckpoint(keras.callbacks.Callback):
    """Saves weights and optimiser state to ``last.weights.h5`` atomically after every epoch.

    The weights go to a temporary file that is renamed over the old one, then the state JSON is
    replaced the same way; a kill at any moment leaves a complete pair from the same or the
    previous epoch (resume cross-checks the optimiser step count, which the weights file carries).

    Args:
        snapshot_path (str): folder.
        steps_per_epoch (int): recorded so that resume can check the step count.
        guard (NaNGuard | None): skip saving once training diverged.
        monitors (list): callbacks with a ``best`` (and ``state()``) whose values are saved.
        extra_state (dict | None): more JSON fields (command line, recipe).
    """

    def __init__(self, snapshot_path, steps_per_epoch, guard=None, monitors=(), extra_state=None):
        super().__init__()
        self.snapshot_path = snapshot_path
        self.steps_per_epoch = int(steps_per_epoch)
        self.guard = guard
        self.monitors = list(monitors)
        self.extra_state = dict(extra_state or {})
        self.weights_path = os.path.join(snapshot_path, LAST_WEIGHTS_FILENAME)
        self.state_path = os.path.join(snapshot_path, TRAINING_STATE_FILENAME)

    def on_epoch_end(self, epoch, logs=None):
        if self.guard is not None and self.guard.diverged:
            return
        # The suffix must stay ".weights.h5": Keras picks the format from the file name.
        temporary = os.path.join(self.snapshot_path, ".tmp_last.weights.h5")
        self.model.save_weights(temporary, overwrite=True)
        os.replace(temporary, self.weights_path)
        state = dict(self.extra_state)
        state.update({
            "epoch": epoch + 1,
            "iterations": _optimizer_iterations(self.model),
            "steps_per_epoch": self.steps_per_epoch,
            "learning_rate": _learning_rate(self.model),
            "monitors": {monitor.monitor: _monitor_state(monitor) for monitor in self.monitors},
            "logs": {key: _finite_or_none(value) for key, value in (logs or {}).items()},
        })  # fmt: skip
        write_json_atomic(self.state_path, state)


def _monitor_state(monitor):
    if hasattr(monitor, "state"):
        return monitor.state()
    return {"best": None if monitor.best is None else float(monitor.best)}


def _finite_or_none(value):
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def restore_last_checkpoint(model, snapshot_path):
    """Loads the last weights and optimiser state of a run into a compiled model.

    Args:
        model (keras.Model): the compiled training model (same architecture).
        snapshot_path (str): the run's snapshot folder.

    Returns:
        dict: the training state, with ``epoch`` corrected from the step count if the JSON lagged
        behind the weights (a kill between the two renames).
    """
    state = read_training_state(snapshot_path)
    model.optimizer.build(model.trainable_variables)
    model.load_weights(os.path.join(snapshot_path, LAST_WEIGHTS_FILENAME))
    iterations = _optimizer_iterations(model)
    if iterations != state["iterations"]:
        steps = int(state.get("steps_per_epoch") or 0)
        if steps <= 0 or iterations % steps:
            raise ValueError(
                f"--resume {snapshot_path}: the last checkpoint holds {iterations} optimiser steps but "
                f"{TRAINING_STATE_FILENAME} records {state['iterations']}"
            )
        print(f"resume: {TRAINING_STATE_FILENAME} lagged the weights; continuing after epoch {iterations // steps}")
        state["epoch"] = iterations // steps
        state["iterations"] = iterations
    state["learning_rate"] = _learning_rate(model)
    return state
