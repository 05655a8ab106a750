"""The benchmark's models: controlling how many objects a model detects, on every runtime and precision.

``benchmark.py`` times them (``runtime.timing``); the export, inference and evaluation tests use
the count control to build models with a known number of detections.

**How the object count is controlled.** A randomly initialised network has no real objects to
find, so the count is set through the score threshold:

1. the batch-norm statistics are calibrated on the benchmark image and its flips
   (:func:`calibrate_batch_norm`; an untrained EfficientNet in inference mode shrinks
   activations to ~1e-10 and every score equals the class prior, so there is nothing to rank);
2. the prediction model runs once with threshold 0, and NMS returns its kept scores
   s_1 > s_2 > ...;
3. for k objects the threshold is set to (s_k + s_(k+1)) / 2. Greedy NMS keeps a box depending
   only on higher-scored boxes, so exactly the same k detections survive.

Layer sizes, not weight values, set the cost of the dense network, so calibrated random weights
time like trained ones. A trained model's scores can tie; then the nearest count a threshold can
keep is timed (:func:`nearest_count_threshold`), and the detections every run returned are kept.

Example:
    >>> controlled = CountControlledModel(training_model, prediction_model, image, camera)  # doctest: +SKIP
    >>> predictor = controlled.predictor_for(1)  # doctest: +SKIP
    >>> onnx_predictor = controlled.export_for(8, "onnx", scratch_folder)  # doctest: +SKIP
"""
import contextlib
import os

import keras
import numpy as np

from core import geometry
from runtime.export.common import DEFAULT_EXTENSIONS
from runtime.export.dispatch import export, export_int8
from runtime.export.saved_model import export_saved_model
from runtime.folding import fold_batch_normalization
from runtime.keras_predictors import KerasPredictor, set_score_threshold
from runtime.loading import load_predictor

# The benchmark's camera: Linemod's (Table 5 times Linemod-sized images).
LINEMOD_CAMERA = geometry.LINEMOD_CAMERA_MATRIX
# Translations of the benchmark's camera vector are in mm, as Linemod's (geometry's default).
BENCHMARK_TRANSLATION_SCALE = geometry.DEFAULT_TRANSLATION_SCALE


class CalibrationError(RuntimeError):
    """The model's scores do not allow choosing a threshold that keeps exactly k detections."""


# --------------------------------------------------------------------------------------------
# Controlling the number of detections
# --------------------------------------------------------------------------------------------


def calibration_batch(image):
    """The image and its three flips: a batch for :func:`calibrate_batch_norm`.

    The deepest pyramid level is 1x1 at small inputs; statistics over a single image would give
    such a channel zero variance, and a network whose normalisation divides by sqrt(ε) there turns
    1e-7 of float noise into visible output differences between runtimes. Four related images give
    every channel a non-zero spread, so the calibrated network is well conditioned.

    Args:
        image (np.ndarray): (1, S, S, 3) preprocessed image.

    Returns:
        np.ndarray: (4, S, S, 3).
    """
    single = np.asarray(image)[0]
    return np.stack([single, single[:, ::-1], single[::-1], single[::-1, ::-1]])


def calibrate_batch_norm(training_model, image, camera_parameters):
    """Sets every BatchNormalization's moving statistics to its batch statistics on one input.

    One training-mode pass with momentum 0 (and dropout off, so that training and inference mode
    compute the same function) over :func:`calibration_batch` of the image. In inference mode
    activations then keep their scale and scores vary from anchor to anchor, as in a trained
    network.

    Args:
        training_model (keras.Model): the training model (shares its layers with the prediction
            model).
        image (np.ndarray): (1, S, S, 3) preprocessed image.
        camera_parameters (np.ndarray): (1, 6).
    """
    norms = [layer for layer in training_model.layers if isinstance(layer, keras.layers.BatchNormalization)]
    dropouts = [layer for layer in training_model.layers if isinstance(layer, keras.layers.Dropout)]
    momenta, rates = [layer.momentum for layer in norms], [layer.rate for layer in dropouts]
    frozen = [layer.trainable for layer in norms]
    batch = calibration_batch(image)
    cameras = np.repeat(np.asarray(camera_parameters, np.float32), len(batch), axis=0)
    try:
        for layer in norms:
            layer.momentum, layer.trainable = 0.0, True
        for layer in dropouts:
            layer.rate = 0.0
        training_model([batch, cameras], training=True)
    finally:
        for layer, momentum, trainable in zip(norms, momenta, frozen):
            layer.momentum, layer.trainable = momentum, trainable
        for layer, rate in zip(dropouts, rates):
            layer.rate = rate


def _kept_descending(kept_scores):
    scores = np.asarray(kept_scores, np.float64)
    return np.sort(scores[scores >= 0])[::-1]


def threshold_for_count(kept_scores, count):
    """The score threshold that keeps exactly the ``count`` best of NMS's kept detections.

    Args:
        kept_scores (np.ndarray): scores NMS kept at threshold 0, best first (padding < 0).
        count (int): k.

    Returns:
        float: (s_k + s_(k+1)) / 2.

    Raises:
        CalibrationError: fewer than k + 1 kept scores, or s_k == s_(k+1).
    """
    scores = _kept_descending(kept_scores)
    if len(scores) <= count:
        raise CalibrationError(f"NMS kept {len(scores)} detections, need more than {count} to choose a threshold")
    if scores[count - 1] <= scores[count]:
        raise CalibrationError(f"scores {count} and {count + 1} tie ({scores[count]:.6g}): no threshold keeps exactly {count}")
    return float(0.5 * (scores[count - 1] + scores[count]))


def nearest_count_threshold(kept_scores, count):
    """A threshold for exactly ``count`` detections, or for the nearest count the scores allow.

    A trained model's scores saturate at 1.0 on many anchors of a noise image, so several kept
    detections can tie and no threshold separates them; then the nearest count that a threshold can
    keep is used (the report shows the detections every row really had).

    Args:
        kept_scores (np.ndarray): scores NMS kept at threshold 0, best first (padding < 0).
        count (int): the wanted k.

    Returns:
        tuple[float, int]: the threshold and the count it keeps.
    """
    with contextlib.suppress(CalibrationError):
        return threshold_for_count(kept_scores, count), count
    scores = _kept_descending(kept_scores)
    if len(scores) == 0:
        raise CalibrationError("NMS kept no detection at threshold 0: nothing to time")
    feasible = [k for k in range(1, len(scores)) if scores[k - 1] > scores[k]] + [len(scores)]
    achieved = min(feasible, key=lambda k: (abs(k - count), -k))
    threshold = 0.5 * (scores[achieved - 1] + scores[achieved]) if achieved < len(scores) else 0.5 * scores[-1]
    return float(threshold), achieved


def widest_gap_count(kept_scores, max_count):
    """The k <= ``max_count`` whose threshold has the widest margin to its neighbouring scores.

    Used by the export parity tests, so that float noise between runtimes cannot flip the set.

    Args:
        kept_scores (np.ndarray): scores NMS kept at threshold 0, best first.
        max_count (int): the largest k considered.

    Returns:
        tuple[int, float]: k and the gap s_k - s_(k+1).
    """
    scores = _kept_descending(kept_scores)
    gaps = scores[:max_count] - scores[1 : max_count + 1]
    best = int(np.argmax(gaps))
    return best + 1, float(gaps[best])


class CountControlledModel:
    """A Keras prediction model whose score threshold is set to keep exactly k detections.

    Args:
        training_model (keras.Model): for the batch-norm calibration (None: leave as is).
        prediction_model (keras.Model): the model to control.
        image (np.ndarray): (1, S, S, 3) preprocessed benchmark image.
        camera_parameters (np.ndarray): (1, 6).
        calibrate (bool): calibrate batch norm first (random weights need it).
        fold_batch_norm (bool): control a copy with the batch norms folded into the convolutions
            (``runtime.folding.fold_batch_normalization``), as inference.py and export.py run it.
    """

    def __init__(self, training_model, prediction_model, image, camera_parameters, calibrate=True,
                 fold_batch_norm=True):
        if calibrate:
            calibrate_batch_norm(training_model, image, camera_parameters)
        # Folded once, after calibration: every predictor and export below shares the copy.
        self.model = fold_batch_normalization(prediction_model) if fold_batch_norm else prediction_model
        self.as_built = prediction_model
        self.inputs = (image, camera_parameters)
        self._saved_models = {}  # (threshold, batch size) -> SavedModel shared by the converters
        self._exports = {}  # (backend, source, threshold, batch size) -> exported file
        self._thresholds = {}  # (backend, precision, count) -> (threshold, count it keeps) on that runtime
        self._backend_scores = {}  # (backend, precision) -> that runtime's kept scores at threshold 0
        self._set_threshold(0.0)
        outputs = KerasPredictor(self.model, fold_batch_norm=False).predict(image, camera_parameters)
        self.kept_scores = outputs["scores"][0]

    def _set_threshold(self, threshold):
        for prediction_model in {id(self.model): self.model, id(self.as_built): self.as_built}.values():
            set_score_threshold(prediction_model, threshold)

    def predictor_for(self, count, batch_sizes=(1,), as_built=False, fixed_batch=True):
        """A fresh KerasPredictor that keeps ``count`` detections, or the nearest count the scores
        allow (:func:`nearest_count_threshold`).

        Args:
            count (int): detections per image.
            batch_sizes (tuple[int, ...]): batch sizes to trace now: the threshold is traced in,
                and every predictor shares the model whose threshold the next count changes.
            as_built (bool): run the model without its batch norms folded.
            fixed_batch (bool): see ``runtime.KerasPredictor``.

        Returns:
            runtime.KerasPredictor: with ``expected_detections`` set.
        """
        threshold, achieved = nearest_count_threshold(self.kept_scores, count)
        if achieved != count:
            print(f"  note: the model's scores tie, so {achieved} detections are timed where {count} were asked for")
        self._set_threshold(threshold)
        predictor = KerasPredictor(self.as_built if as_built else self.model, fold_batch_norm=False,
                                           fixed_batch=fixed_batch)
        for batch_size in batch_sizes:
            predictor.predict(*(np.repeat(value, batch_size, axis=0) for value in self.inputs))
        predictor.expected_detections = achieved
        return predictor

    def _export(self, backend, threshold, batch_size, folder, exporter=None):
        """The model exported with ``threshold`` at ``batch_size`` (cached), its path."""
        key = (backend, "f32" if exporter is None else "int8", threshold, batch_size)
        if key in self._exports:
            return self._exports[key]
        self._set_threshold(threshold)
        source_key = (threshold, batch_size)
        if source_key not in self._saved_models:
            self._saved_models[source_key] = export_saved_model(
                self.model, os.path.join(folder, f"saved_model_{len(self._saved_models)}_batch{batch_size}"),
                batch_size=batch_size)
        if backend == "saved_model" and exporter is None:
            path = self._saved_models[source_key]
        else:
            path = os.path.join(folder, f"{backend}_{key[1]}_{len(self._exports)}{DEFAULT_EXTENSIONS[backend]}")
            if exporter is None:
                export(self.model, backend, path, saved_model=self._saved_models[source_key])
            else:
                exporter(self.model, backend, path, self._saved_models[source_key], batch_size)
        self._exports[key] = path
        return path

    def export_for(self, count, backend, folder, threads=None, precision="f32", batch_size=1, exporter=None):
        """Exports the model with the threshold for ``count`` and opens it with ``backend``.

        At f32 the threshold comes from the Keras model's scores. A runtime whose scores differ by
        more than the gap around the threshold (OpenVINO bf16, int8, or f32 noise at a narrow gap)
        would return another count, so its threshold is chosen from its own scores, read from an
        export at threshold 0, so that every timed configuration returns exactly ``count``
        detections. The batch-``batch_size`` export reuses the threshold chosen at batch 1.

        Args:
            count (int): detections per image.
            backend (str): ``saved_model``, ``onnx``, ``openvino`` or ``tflite``.
            folder (str): scratch folder for the exports.
            threads (int | None): CPU threads of the runtime.
            precision (str): ``f32``, ``bf16`` (OpenVINO's inference precision) or ``int8``.
            batch_size (int): the batch the export is fixed to.
            exporter (callable | None): ``exporter(prediction_model, backend, path, saved_model,
                batch_size)`` writing a quantised export (:class:`Int8Exporter`); None: ``runtime.export.dispatch.export``.

        Returns:
            runtime.Predictor: with ``expected_detections`` set.
        """
        # f32 and bf16 share one IR and differ in OpenVINO's inference precision; an int8 IR runs
        # with the precision its export recorded.
        openvino_precision = {"f32": "f32", "bf16": "bf16"}.get(precision)

        def open_export(threshold, batch):
            path = self._export(backend, threshold, batch, folder, exporter)
            return load_predictor(path, backend=backend, threads=threads, openvino_precision=openvino_precision)

        def detections(predictor):
            return int(np.sum(predictor.predict(*self.inputs)["scores"][0] >= 0))

        key = (backend, precision, count)
        if key not in self._thresholds:
            threshold, achieved = nearest_count_threshold(self.kept_scores, count)
            # bf16 and int8 move scores by far more than f32 noise: their own scores are read
            # straight away rather than after a failed export at the Keras threshold.
            if precision != "f32" or detections(open_export(threshold, 1)) != achieved:
                if (backend, precision) not in self._backend_scores:
                    own = open_export(0.0, 1).predict(*self.inputs)["scores"][0]
                    self._backend_scores[backend, precision] = own
                threshold, achieved = nearest_count_threshold(self._backend_scores[backend, precision], count)
                if detections(open_export(threshold, 1)) != achieved:
                    raise CalibrationError(f"{backend} {precision}: no threshold keeps exactly {count} detections, "
                                           "even one chosen from its own scores")
            self._thresholds[key] = (threshold, achieved)
        threshold, achieved = self._thresholds[key]
        predictor = open_export(threshold, batch_size)
        predictor.expected_detections = achieved
        return predictor


# --------------------------------------------------------------------------------------------
# Precisions
# --------------------------------------------------------------------------------------------




class Int8Exporter:
    """Writes int8 exports as export.py does (``runtime.export.dispatch.export_int8``), calibrated on the benchmark image.

    The calibration set is the benchmark image and its three flips (:func:`calibration_batch`):
    enough for the layer ranges that the speed depends on. Accuracy is measured by evaluate.py on a
    dataset, not here. A :meth:`CountControlledModel.export_for` exporter.
    """

    def __init__(self):
        self.calibration = None  # (images (N, S, S, 3), camera_parameters (N, 6))

    def calibrate_on(self, image, camera_parameters):
        """Calibrates on :func:`calibration_batch` of ``image`` (1, S, S, 3) with its camera (1, 6)."""
        batch = calibration_batch(image)
        self.calibration = (batch, np.repeat(camera_parameters, len(batch), axis=0))

    def __call__(self, prediction_model, backend, path, saved_model, batch_size):
        images, cameras = self.calibration
        # NNCF feeds each calibration item to the IR as it is: whole batches of the export's size.
        batches = [{"image": np.repeat(image[None], batch_size, axis=0),
                    "camera_parameters": np.repeat(camera[None], batch_size, axis=0)}
                   for image, camera in zip(images, cameras)]
        export_int8(prediction_model, backend, path, batches, saved_model=saved_model)
