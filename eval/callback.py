"""Keras callback that evaluates the pose metrics during training.

Every ``every`` epochs (and after the last epoch) it runs :func:`eval.evaluator.evaluate` on the
evaluation reader and writes the averaged metrics into the epoch's logs under the original
EfficientPose names (``ADD``, ``ADD-S``, ``ADD(-S)``, ``MixedAveragePointDistanceMean_in_mm``, ...),
so that ReduceLROnPlateau, the checkpoints, CSVLogger and TensorBoard placed after it see them.
Per-object values go to its own TensorBoard writer (``<tag>/<class name>``), and a short summary
goes to stdout.

Example:
    >>> callback = Evaluate(test_generator, prediction_model, input_size=512)  # doctest: +SKIP
    >>> training_model.fit(dataset, callbacks=[callback, checkpoint])  # doctest: +SKIP
"""
import math

import keras
import numpy as np

from eval import evaluator


class _FirstImages:
    """A reader view limited to its first ``count`` images (for cheap evaluations)."""

    def __init__(self, reader, count):
        self._reader = reader
        self._count = min(int(count), reader.size())

    def size(self):
        return self._count

    def __getattr__(self, name):
        return getattr(self._reader, name)


class Evaluate(keras.callbacks.Callback):
    """Runs the evaluator every N epochs and publishes the metrics.

    Args:
        reader: evaluation reader (a ``generators`` reader without augmentation).
        prediction_model (keras.Model): the prediction model sharing the training weights.
        input_size (int): network input side.
        every (int): evaluate after epochs N, 2N, ...; the original evaluates every epoch.
        last_epoch (int | None): also evaluate after this (1-based) epoch, the run's last.
        max_images (int | None): evaluate on the first N images only.
        save_path (str | None): save images with ground-truth and predicted cuboids here.
        tensorboard_dir (str | None): folder for the per-object TensorBoard scalars.
        guard (training.NaNGuard | None): skip evaluating once the loss diverged.
        budget (training.TimeBudget | None): also evaluate when its budget ends the run.
        verbose (bool): print the summary.
        **metric_options: thresholds for :func:`eval.evaluator.evaluate_predictions`.
    """

    def __init__(self, reader, prediction_model, input_size, every=1, last_epoch=None, max_images=None,
                 save_path=None, tensorboard_dir=None, guard=None, budget=None, verbose=True, **metric_options):
        super().__init__()
        if every < 1:
            raise ValueError(f"Evaluate: every must be >= 1, got {every}")
        self.reader = reader if max_images is None else _FirstImages(reader, max_images)
        self.prediction_model = prediction_model
        self.input_size = int(input_size)
        self.every = int(every)
        self.last_epoch = last_epoch
        self.save_path = save_path
        self.tensorboard_dir = tensorboard_dir
        self.guard = guard
        self.budget = budget
        self.verbose = verbose
        self.metric_options = metric_options
        self.objects = evaluator.object_infos_from_reader(reader)
        self.history = []
        self._writer = None

    def should_evaluate(self, epoch):
        """Whether to evaluate after the (0-based) ``epoch``."""
        number = epoch + 1
        if self.budget is not None and self.budget.exhausted:
            return True
        return number % self.every == 0 or (self.last_epoch is not None and number == self.last_epoch)

    def on_epoch_end(self, epoch, logs=None):
        if logs is None or not self.should_evaluate(epoch):
            return
        if self.guard is not None and self.guard.diverged:
            return
        save_path = None
        if self.save_path is not None:
            save_path = f"{self.save_path}/epoch_{epoch + 1:04d}"
        results = evaluator.evaluate(
            self.prediction_model, self.reader, self.input_size, objects=self.objects,
            translation_scale=getattr(self.reader, "translation_scale", None),
            progress=bool(self.verbose), save_path=save_path, **self.metric_options,
        )  # fmt: skip
        average = results["average"]
        for key in evaluator.LOG_KEYS:
            logs[key] = average[key]
        self.history.append({"epoch": epoch + 1, **{key: average[key] for key in evaluator.LOG_KEYS}})
        self._write_tensorboard(epoch + 1, results)
        if self.verbose:
            print(format_summary(epoch + 1, results, self.objects), flush=True)

    def _write_tensorboard(self, step, results):
        if not self.tensorboard_dir:
            return
        import tensorflow as tf

        if self._writer is None:
            self._writer = tf.summary.create_file_writer(self.tensorboard_dir)
        with self._writer.as_default():
            for key in evaluator.LOG_KEYS:
                _scalar(key, results["average"][key], step)
            for label, summary in results["per_object"].items():
                for key in evaluator.ACCURACY_KEYS + (evaluator.AP_KEY,):
                    _scalar(f"{key}/{self.objects[label].name}", summary[key], step)
        self._writer.flush()

    def on_train_end(self, logs=None):
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def _scalar(tag, value, step):
    import tensorflow as tf

    if value is not None and math.isfinite(float(value)):
        tf.summary.scalar(tag, float(value), step=step)


def format_summary(epoch, results, objects):
    """A few lines: per object ADD(-S), detections and box AP, then the averages."""
    lines = [f"\nEvaluation after epoch {epoch}:"]
    for label, summary in results["per_object"].items():
        if not summary[evaluator.NUM_INSTANCES_KEY]:
            continue
        lines.append(
            f"  {objects[label].name:<16} ADD(-S) {summary[evaluator.MIXED_ADD_KEY]:.4f}  "
            f"ADD {summary[evaluator.ADD_KEY]:.4f}  ADD-S {summary[evaluator.ADDS_KEY]:.4f}  "
            f"detected {summary[evaluator.NUM_DETECTED_KEY]}/{summary[evaluator.NUM_INSTANCES_KEY]}  "
            f"AP {summary[evaluator.AP_KEY]:.4f}"
        )
    average = results["average"]
    lines.append(
        f"  average          ADD(-S) {average[evaluator.MIXED_ADD_KEY]:.4f}  ADD {average[evaluator.ADD_KEY]:.4f}  "
        f"ADD-S {average[evaluator.ADDS_KEY]:.4f}  mAP {average[evaluator.MEAN_AP_KEY]:.4f}  "
        f"2D {average[evaluator.PROJ2D_KEY]:.4f}  5cm5° {average[evaluator.CM_DEGREE_KEY]:.4f}  "
        f"mean distance {_number(average[evaluator.MIXED_DISTANCE_MEAN_KEY])} mm"
    )
    return "\n".join(lines)


def _number(value):
    return "n/a" if value is None or not np.isfinite(value) else f"{value:.1f}"
