"""The tf.distribute plumbing of ``train.py --strategy``: strategies, the chief, shared decisions.

Example:
    >>> strategy = make_strategy("mirrored")  # doctest: +SKIP
    >>> is_chief(strategy)  # doctest: +SKIP
    True
"""
import os

import keras
import tensorflow as tf


def make_strategy(name):
    """The tf.distribute strategy for ``--strategy``.

    Args:
        name (str): one of ``recipes.STRATEGIES``.

    Returns:
        tf.distribute.Strategy: the strategy (the default one for ``default``).
    """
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


def any_worker(model, flag):
    """Whether ``flag`` holds on any worker when ``model`` trains under MultiWorkerMirroredStrategy.

    A decision to stop training must be the same on every worker: one that stops alone leaves
    the others waiting in the next step's collective. Every worker must call this at the same
    point (it is a collective itself). Without that strategy it returns ``flag``.
    """
    strategy = getattr(model, "distribute_strategy", None)
    if not isinstance(strategy, tf.distribute.MultiWorkerMirroredStrategy):
        return bool(flag)
    votes = strategy.run(lambda: tf.constant(1.0 if flag else 0.0))
    return float(strategy.reduce("SUM", votes, axis=None)) > 0.0


class MultiWorkerTrainingModel(keras.Model):
    """A functional training model whose ``fit`` works under ``MultiWorkerMirroredStrategy``.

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
    """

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


def multi_worker_model(training_model):
    """The training model re-wrapped as a :class:`MultiWorkerTrainingModel` (same layers and weights).

    The layers are shared with ``training_model``, so weight files are interchangeable with it.
    Call inside ``strategy.scope()``, before ``compile``.
    """
    return MultiWorkerTrainingModel(training_model.input, training_model.output, name=training_model.name)


def _with_worker_axis(value):
    return tf.expand_dims(value, 0)
