"""Training plumbing that train.py needs beyond Keras' own callbacks.

(About 600 lines: the resumable, NaN-safe callbacks and the tf.distribute plumbing, each short;
train.py keeps the command line.)

- :class:`LastCheckpoint`: the "last" weights + optimiser state, written atomically each epoch,
  with a JSON of the training state beside it, so that ``train.py --resume`` can continue;
- :class:`NaNGuard`: stops at the first non-finite loss, naming the step, and keeps the last good
  checkpoint untouched;
- :class:`LinearWarmup`: a linear learning-rate ramp over the first steps (the CPU recipes need it;
  the paper's recipe does not use it);
- :class:`PlateauScheduler`, :class:`BestCheckpoint`: Keras' ReduceLROnPlateau and ModelCheckpoint
  made NaN-safe (an evaluation without any detection has no mean point distance) and resumable;
- :class:`FillMissingLogs`: puts NaN for metrics of epochs without an evaluation, so that the CSV log
  keeps a fixed set of columns;
- :class:`FusedAdam`: keras' Adam, with each variable's update run by TensorFlow's fused
  ``ResourceApplyAdam`` kernel (fewer graph ops: a faster, smaller train step);
- :func:`any_worker`: the stop decisions every worker of a multi-worker run must share;
- :func:`make_strategy`, :func:`is_chief`, :func:`multi_worker_model`: the tf.distribute plumbing
  of ``--strategy``;
- :func:`check_writable_dir`, :func:`write_json_atomic`, :func:`read_training_state`.

Example:
    >>> callbacks = [NaNGuard(), LastCheckpoint("snapshots", steps_per_epoch=100)]  # doctest: +SKIP
"""
import json
import math
import os
import tempfile
import time

import keras
import numpy as np

from run_config import FILENAME as TRAINING_INFO_FILENAME  # noqa: F401  (the run configuration's name)

LAST_WEIGHTS_FILENAME = "last.weights.h5"
TRAINING_STATE_FILENAME = "train_state.json"


@keras.saving.register_keras_serializable(package="EfficientPose")
class FusedAdam(keras.optimizers.Adam):
    """``keras.optimizers.Adam``, whose per-variable update is TensorFlow's ``ResourceApplyAdam``.

    The same algorithm, hyperparameters, variables (so checkpoints and ``--resume`` are those of
    keras' Adam) and the same handling of clipnorm, weight decay and distribution, which keras
    does outside ``update_step``. keras writes the update as ~15 graph ops per variable; at φ=0
    that is some 6,000 ops per train step for 392 variables. The fused kernel does the moment and
    weight updates in one op:

        m ← β₁ m + (1 − β₁) g,    v ← β₂ v + (1 − β₂) g²,
        θ ← θ − lr · sqrt(1 − β₂ᵗ) / (1 − β₁ᵗ) · m / (sqrt(v) + ε),

    which is keras' update (tests/test_train.py checks both against NumPy). The smaller graph
    takes less time and memory to build and run (tests/bench/bench_train.py measures the step).
    AMSGrad and other backends fall back to keras' code.
    """

    def update_step(self, gradient, variable, learning_rate):
        if self.amsgrad or keras.backend.backend() != "tensorflow":
            return super().update_step(gradient, variable, learning_rate)
        import tensorflow as tf

        dtype = variable.dtype
        local_step = tf.cast(self.iterations + 1, dtype)
        index = self._get_variable_index(variable)
        return tf.raw_ops.ResourceApplyAdam(
            var=variable.handle,
            m=self._momentums[index].handle,
            v=self._velocities[index].handle,
            beta1_power=tf.pow(tf.cast(self.beta_1, dtype), local_step),
            beta2_power=tf.pow(tf.cast(self.beta_2, dtype), local_step),
            lr=tf.cast(learning_rate, dtype),
            beta1=tf.cast(self.beta_1, dtype),
            beta2=tf.cast(self.beta_2, dtype),
            epsilon=tf.cast(self.epsilon, dtype),
            grad=tf.cast(gradient, dtype),
        )


class TrainingDivergedError(RuntimeError):
    """The loss became NaN or infinite; the message names the step."""


class SnapshotPathError(OSError):
    """The snapshot (or log) folder cannot be created or written."""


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


def write_json_atomic(path, data):
    """Writes JSON to a temporary file in the same folder, then renames it over ``path``.

    Args:
        path (str): destination.
        data: JSON-serialisable object.
    """
    folder = os.path.dirname(os.path.abspath(path))
    descriptor, temporary = tempfile.mkstemp(dir=folder, prefix=".tmp_", suffix=".json")
    try:
        with os.fdopen(descriptor, "w", encoding="utf-8") as file:
            json.dump(data, file, indent=2, sort_keys=True, default=_json_default)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.remove(temporary)
        raise


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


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


def any_worker(model, flag):
    """Whether ``flag`` holds on any worker when ``model`` trains under MultiWorkerMirroredStrategy.

    A decision to stop training must be the same on every worker: one that stops alone leaves
    the others waiting in the next step's collective. Every worker must call this at the same
    point (it is a collective itself). Without that strategy it returns ``flag``.
    """
    import tensorflow as tf

    strategy = getattr(model, "distribute_strategy", None)
    if not isinstance(strategy, tf.distribute.MultiWorkerMirroredStrategy):
        return bool(flag)
    votes = strategy.run(lambda: tf.constant(1.0 if flag else 0.0))
    return float(strategy.reduce("SUM", votes, axis=None)) > 0.0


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
    """

    def __init__(self, filepath, monitor, mode="max", guard=None, initial_best=None, min_delta=0.0, verbose=1,
                 tie_breaker=None, initial_tie_best=None):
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
        if self.verbose:
            tie = f", {self.tie_breaker} {float(tie_value):.1f}" if tie_value is not None else ""
            print(f"\nEpoch {epoch + 1}: best {self.monitor} so far ({float(current):.4f}{tie}, previous best "
                  f"{self.best}), saved {self.filepath}", flush=True)
        self.best = float(current)
        self.tie_best = None if tie_value is None or not math.isfinite(float(tie_value)) else float(tie_value)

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


# --------------------------------------------------------------------------- distribution


def make_strategy(name):
    """The tf.distribute strategy for ``--strategy``.

    Args:
        name (str): one of ``recipes.STRATEGIES``.

    Returns:
        tf.distribute.Strategy: the strategy (the default one for ``default``).
    """
    import tensorflow as tf

    if name == "default":
        return tf.distribute.get_strategy()
    if name == "mirrored":
        gpus = tf.config.list_logical_devices("GPU")
        devices = [device.name for device in (gpus or tf.config.list_logical_devices("CPU"))]
        return tf.distribute.MirroredStrategy(devices=devices)
    if "TF_CONFIG" not in os.environ:
        raise SystemExit("--strategy multi-worker needs TF_CONFIG (cluster and task) in the environment")
    return tf.distribute.MultiWorkerMirroredStrategy()


def is_chief(strategy):
    """Whether this process writes files: always, except non-chief multi-worker tasks.

    Under MultiWorkerMirroredStrategy every worker runs every callback that takes part in a
    collective or in a decision the workers must share (evaluation: ``predict_on_batch`` gathers
    across workers; the NaN guard, the time budget, the learning-rate schedules), but only the
    chief writes checkpoints, state, CSV, TensorBoard events and images. The other workers need no
    temporary folder (TensorFlow's convention for ``tf.train.Checkpoint``): ``.weights.h5`` files
    are written from each variable's local copy, without a collective.
    """
    resolver = getattr(strategy, "cluster_resolver", None)
    if resolver is None or not getattr(resolver, "task_type", None):
        return True
    cluster = resolver.cluster_spec().as_dict()
    if resolver.task_type == "chief":
        return True
    return resolver.task_type == "worker" and resolver.task_id == 0 and "chief" not in cluster


def multi_worker_model(training_model):
    """The training model re-wrapped for ``MultiWorkerMirroredStrategy`` (same layers and weights).

    Keras 3.16's ``fit`` fails under MultiWorkerMirroredStrategy in two places, for any model:

    - after each step it reduces the step's metrics across workers with
      ``strategy.reduce("MEAN", value, axis=0)``, which fails on scalars ("Invalid reduction
      dimension 0 for input with 0 dimensions"; tensorflow/tensorflow#72388). ``train_step`` and
      ``test_step`` here give every metric a leading axis of length 1 (public API), so that the
      reduction averages the workers' values and every worker logs the same numbers: the NaN guard
      and the learning-rate schedulers then take the same decisions everywhere, as they must (a
      worker that stops alone leaves the others waiting in a collective).
    - before the first step it builds the compiled losses and metrics from the first distributed
      batch, which it first averages across workers with ``strategy.reduce``; that call does not
      accept nested (dict) values under this strategy ("Attempt to convert a value ({'image':
      PerReplica ...})"). Only the shapes matter there, so :meth:`_maybe_symbolic_build` builds
      from this worker's own part of the batch instead. Keras has no public hook for this step
      (``Model.build`` does not build the compiled losses and metrics), hence the override of a
      private method; it keeps Keras' own code path and only changes where the sample batch comes
      from.

    The layers are shared with ``training_model``, so weight files are interchangeable with it.
    Call inside ``strategy.scope()``, before ``compile``.
    """
    import keras
    import tensorflow as tf

    class MultiWorkerTrainingModel(keras.Model):
        def train_step(self, data):
            return tf.nest.map_structure(_with_worker_axis, super().train_step(data))

        def test_step(self, data):
            return tf.nest.map_structure(_with_worker_axis, super().test_step(data))

        def _maybe_symbolic_build(self, iterator=None, data_batch=None):
            if iterator is not None and data_batch is None:
                local = self.distribute_strategy.experimental_local_results
                for _, _, batches in iterator:
                    data_batch = tf.nest.map_structure(lambda value: local(value)[0], next(batches))
                    break
            super()._maybe_symbolic_build(data_batch=data_batch)

    return MultiWorkerTrainingModel(training_model.input, training_model.output, name=training_model.name)


def _with_worker_axis(value):
    import tensorflow as tf

    return tf.expand_dims(value, 0)
