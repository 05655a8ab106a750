"""The one path from a model file (and the ``training_info.json`` beside it) to a model.

``evaluate.py``, ``inference.py``, ``benchmark.py`` and ``export.py`` (its parity check) all go
through :func:`load_predictor` or :func:`load_keras_model`, so a model behaves the same whichever
file it comes from:

- ``.keras``: a full Keras model (``keras.saving.load_model``, ``safe_mode=True``);
- ``.weights.h5``: weights only; the prediction model is rebuilt from ``phi`` and ``num_classes``
  with ``model.build_EfficientPose``;
- ``.h5`` of the original EfficientPose: converted in memory (``weights.original``);
- a SavedModel directory, ``.onnx``, ``.xml`` (OpenVINO IR), ``.tflite``: the predictors of
  ``runtime.predictors``.

Settings a file does not hold (φ, class count, input size, score threshold) come from the command
line, else the run configuration beside the file (:func:`read_run_config`), else the defaults.

Every file is first checked by ``weights.formats.check_model_file`` (truncated, misnamed, missing
its ``.bin`` or ``variables/``: a ``ModelFormatError`` that names the file). That check imports no
TensorFlow, so a command can call it itself before this module (which imports Keras) loads.

Example:
    >>> predictor = load_predictor("model.onnx", threads=2, score_threshold=0.3)  # doctest: +SKIP
    >>> prediction_model = load_keras_model("phi_0_best.weights.h5")  # doctest: +SKIP
"""
import os
import sys

import keras

import layers  # noqa: F401  (registers the custom layers for deserialisation)
import model as model_lib
from core import run_config
from runtime.keras_predictors import KerasPredictor, set_score_threshold
from runtime.predictors import (
    BACKENDS,
    DETECTION_OUTPUT_NAMES,
    ModelLoadError,
    OnnxPredictor,
    OpenVinoPredictor,
    SavedModelPredictor,
    TFLitePredictor,
    configure_tensorflow_threads,
)
from weights.formats import check_model_file
from weights.loading import WeightsUnavailableError
from weights.original import (
    WeightsFormatError,
    converted_training_info,
    is_original_weights_file,
    read_original_weights,
)

# Extension -> backend; the first that matches wins (a directory is a SavedModel).
EXTENSION_BACKENDS = ((".keras", "keras"), (".h5", "keras"), (".onnx", "onnx"), (".xml", "openvino"),
                      (".tflite", "tflite"))  # fmt: skip


def backend_for_path(path):
    """The backend that reads ``path``, from its extension (a directory is a SavedModel).

    Args:
        path (str | os.PathLike): weights file or exported model.

    Returns:
        str: one of ``BACKENDS``.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        if not os.path.isfile(os.path.join(path, "saved_model.pb")):
            raise ModelLoadError(f"{path}: a directory but not a SavedModel (no saved_model.pb)")
        return "saved_model"
    if not os.path.isfile(path):
        raise FileNotFoundError(f"model not found: {path}")
    lowered = path.lower()
    for suffix, backend in EXTENSION_BACKENDS:
        if lowered.endswith(suffix):
            return backend
    check_model_file(path)  # an unknown extension: refused, with what the file is when its bytes say
    raise ModelLoadError(f"{path}: unknown model format")


def load_keras_model(path, phi=None, num_classes=None, input_size=None, score_threshold=None, pose_heads=True):
    """The Keras prediction model from a ``.keras`` file or a weights file.

    A ``.keras`` prediction model is loaded as it is. A weights file (``.weights.h5``, as train.py
    writes) or a ``.keras`` training model is loaded into a prediction model rebuilt with
    ``model.build_EfficientPose(phi, num_classes, input_size=..., weights=path)``; φ, the class
    count and the input size default to the ``training_info.json`` beside the file.

    Args:
        path (str): ``.keras`` model or ``.weights.h5``.
        phi (int | None): φ of a weights file.
        num_classes (int | None): class count of a weights file.
        input_size (int | None): input side of a weights file (default: training_info, else φ's).
        score_threshold (float | None): the FilterDetections threshold (default: the model's, or
            the training run's for weights files).
        pose_heads (bool): False for a vanilla EfficientDet weights file.

    Returns:
        keras.Model: the prediction model.

    Raises:
        FileNotFoundError: no file at ``path``.
        weights.formats.ModelFormatError: truncated, misnamed (what it is, what to rename it to).
        ModelLoadError: the file cannot be loaded as asked (φ, classes, layers named).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"weights not found: {path}")
    check_model_file(path)
    if path.lower().endswith(".keras"):
        loaded = _load_keras_archive(path)
        if _is_prediction_model(loaded):
            if score_threshold is not None:
                set_score_threshold(loaded, score_threshold)
            return loaded
    return _build_from_weights(path, phi, num_classes, input_size, score_threshold, pose_heads)


def _load_keras_archive(path):
    try:
        return keras.saving.load_model(path, safe_mode=True, compile=False)
    except (ValueError, OSError, TypeError) as error:
        raise ModelLoadError(f"{path}: cannot load Keras model ({error})") from error


def _build_from_weights(path, phi, num_classes, input_size, score_threshold, pose_heads):
    """The prediction model rebuilt and filled from a weights file (ours or the original's)."""
    original = path.lower().endswith(".h5") and is_original_weights_file(path)
    config = None if original else read_run_config(path)
    if original:
        phi, num_classes = _original_file_settings(path, phi, num_classes)
    if config is not None:
        try:
            config.cross_check(phi=phi, num_classes=num_classes)
        except run_config.RunConfigError as error:
            raise ModelLoadError(str(error)) from error
        _warn_other_input_size(path, config.input_size, input_size)
        phi = config.phi if phi is None else phi
        num_classes = config.num_classes if num_classes is None else num_classes
        input_size = config.input_size if input_size is None else input_size
        score_threshold = config.score_threshold if score_threshold is None else score_threshold
    if phi is None or num_classes is None:
        raise ModelLoadError(
            f"{path}: a weights file needs --phi and --num-classes (no {run_config.FILENAME} beside it)"
        )
    if score_threshold is None:
        score_threshold = run_config.DEFAULT_SCORE_THRESHOLD
    try:
        _, prediction_model = model_lib.build_EfficientPose(
            int(phi), int(num_classes), input_size=input_size, score_threshold=float(score_threshold),
            pose_heads=pose_heads, weights=path, strict_weights=True,
            original_bifpn_outputs=original or bool(config is not None and config.original_bifpn_outputs),
        )
    except (WeightsUnavailableError, ValueError, OSError) as error:
        raise ModelLoadError(f"cannot load {path} as φ={phi} with {num_classes} classes: {error}") from error
    return prediction_model


def _warn_other_input_size(path, trained, asked):
    """The network is fully convolutional, so another input size loads the same weights; but the
    depth is read from the objects' size in the network input, which scales with the input size."""
    if asked is None or trained is None or int(asked) == int(trained):
        return
    ratio = int(asked) / int(trained)
    print(f"warning: {path} was trained at input {trained} and runs at {asked}: an image is scaled {ratio:g}x "
          f"more than in training, so the depths are right for images {ratio:g}x larger than the training "
          f"images (e.g. 640x480 photos for a model trained on 320x240 renders with the same focal length) "
          f"and wrong by that factor otherwise", file=sys.stderr)


def _original_file_settings(path, phi, num_classes):
    """φ and class count for an original file: the command line's, else what its shapes say."""
    try:
        original = read_original_weights(path)
    except WeightsFormatError as error:
        raise ModelLoadError(str(error)) from error
    file_classes, _ = original.class_count_and_width()
    phis = original.phis()
    phi = phi if phi is not None else (phis[0] if phis else None)
    num_classes = num_classes if num_classes is not None else file_classes
    print(f"{path}: the original EfficientPose's weights ({original.describe()}); converting them in memory "
          "with its conventions (convert_weights.py writes them in this project's format)")  # fmt: skip
    return phi, num_classes


def _is_prediction_model(loaded):
    names = set(getattr(loaded, "output_names", None) or [])
    outputs = loaded.output if isinstance(getattr(loaded, "output", None), dict) else {}
    return set(DETECTION_OUTPUT_NAMES) <= (names | set(outputs))


def read_run_config(model_path):
    """The model's :class:`core.run_config.RunConfig` (its ``training_info.json``), or None without one.

    Args:
        model_path (str | os.PathLike): weights file, exported model or SavedModel directory.

    Raises:
        ModelLoadError: the file exists but is not a valid run configuration (file and key named).
    """
    try:
        return run_config.read_for_model(model_path)
    except run_config.RunConfigError as error:
        raise ModelLoadError(str(error)) from error


def _info_target(output):
    """Where an export's ``training_info.json`` goes (inside a SavedModel folder, else beside the file)."""
    output = os.path.abspath(os.fspath(output))
    folder = output if os.path.isdir(output) else os.path.dirname(output)
    return os.path.join(folder, run_config.FILENAME)


def copy_training_info(weights_path, output, **changes):
    """Writes a model's run configuration next to (or into) its export, unless one is there.

    The copy is in the current format (an older file is upgraded), with ``changes`` applied (e.g.
    the export's ``precision``).

    Args:
        weights_path (str): the source model.
        output (str): the exported file or SavedModel directory.
        **changes: :class:`core.run_config.RunConfig` fields to change in the copy.

    Returns:
        str | None: the written file, or None when there was nothing to copy or one exists.
    """
    config = read_run_config(weights_path)
    if config is None:
        return None
    target = _info_target(output)
    if os.path.exists(target):
        return None
    return config.replace(**changes).write(target)


def export_training_info(weights_path, output, input_size, **changes):
    """The ``training_info.json`` of an export: the source's copied, or, for an export made straight
    from one of the original's ``.h5`` files, the one ``convert_weights.py`` would write.

    Args:
        weights_path (str): the source model.
        output (str): the exported file or SavedModel directory.
        input_size (int): the exported model's input side (the original's file does not say).
        **changes: :class:`core.run_config.RunConfig` fields to change (``score_threshold``, ``precision``).

    Returns:
        str | None: the written file, or None when there was nothing to write or one exists.
    """
    copied = copy_training_info(weights_path, output, **changes)
    if copied or not is_original_weights_file(weights_path):
        return copied
    original = read_original_weights(weights_path)
    num_classes, _ = original.class_count_and_width()
    config = converted_training_info(original.phis()[0], num_classes, int(input_size),
                                     source=os.path.abspath(weights_path))  # fmt: skip
    target = _info_target(output)
    if os.path.exists(target):
        return None
    return config.replace(**changes).write(target)


def load_predictor(path, backend=None, threads=None, phi=None, num_classes=None, input_size=None,
                   score_threshold=None, openvino_precision=None):
    """Opens any supported model file behind the common ``runtime.predictors.Predictor`` interface.

    Args:
        path (str | os.PathLike): model file or SavedModel directory.
        backend (str | None): force a backend; default from the file (:func:`backend_for_path`).
        threads (int | None): CPU threads for the runtime.
        phi, num_classes, input_size: for Keras weights files (see :func:`load_keras_model`).
        score_threshold (float | None): the detection score threshold, the same on every backend:
            Keras models take it into their NMS; an export keeps its own (lower) NMS threshold and
            the predictor drops what scores below this one. None: the ``training_info.json``
            beside the model, else the model's own. A threshold below an export's NMS threshold
            is refused (:class:`ModelLoadError`, naming the export's).
        openvino_precision (str | None): OpenVINO inference precision (default: the one the
            export recorded, else f32).

    Returns:
        runtime.predictors.Predictor: ready to ``predict``.
    """
    backend = backend or backend_for_path(path)
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose from {BACKENDS}")
    if backend in ("keras", "saved_model", "tflite"):
        configure_tensorflow_threads(threads)
    if backend == "keras":
        return KerasPredictor(load_keras_model(path, phi, num_classes, input_size, score_threshold), os.fspath(path))
    predictor = _open_export(path, backend, threads, openvino_precision)
    if score_threshold is None:
        config = read_run_config(path)
        # The run's threshold, as its Keras weights use it; an export made with a higher NMS
        # threshold than the run's keeps its own.
        if config is not None:
            score_threshold = max(config.score_threshold, predictor.graph_score_threshold or 0.0)
    predictor.request_score_threshold(score_threshold)
    return predictor


def _open_export(path, backend, threads, openvino_precision):
    if backend == "saved_model":
        return SavedModelPredictor(path)
    if backend == "onnx":
        return OnnxPredictor(path, threads)
    if backend == "openvino":
        return OpenVinoPredictor(path, threads, openvino_precision)
    return TFLitePredictor(path, threads)
