"""What the command line and every exporter share: the formats and their precisions, file names and paths.

Formats: ``saved_model`` (a folder, free batch), ``tflite``, ``onnx`` and ``openvino`` (one batch-1
file; OpenVINO's ``.xml`` with its ``.bin``). ``--precision`` (:data:`FORMAT_PRECISIONS`): f32
everywhere; bf16 and int8 are OpenVINO's (``runtime.export.quantize``); TFLite and ONNX Runtime int8
were not as good here (README). This module imports no TensorFlow, so a command's ``--help`` and its
argument checks stay fast.

Example:
    >>> resolve_output("exports/", "onnx", "snapshots/phi_0_best.keras")  # doctest: +SKIP
    'exports/phi_0_best.onnx'
"""
import importlib
import os

from core import run_config

FORMATS = ("saved_model", "tflite", "onnx", "openvino")
DEFAULT_EXTENSIONS = {"saved_model": "", "tflite": ".tflite", "onnx": ".onnx", "openvino": ".xml"}
# What a SavedModel folder of ours holds; anything else in it is someone else's.
SAVED_MODEL_ENTRIES = {"saved_model.pb", "variables", "assets", "fingerprint.pb", "keras_metadata.pb",
                       run_config.FILENAME}  # fmt: skip
WEIGHTS_SUFFIXES = (".weights.h5", ".keras", ".h5")
# The NMS score threshold an export keeps by default (or the model's, when lower): low, so that
# every runtime can serve the thresholds users ask for (runtime.Predictor applies them), yet high
# enough that NMS does not process every candidate.
EXPORT_SCORE_THRESHOLD = 0.01
PRECISIONS = ("f32", "bf16", "int8")
FORMAT_PRECISIONS = {
    "saved_model": ("f32",),
    "tflite": ("f32",),
    "onnx": ("f32",),
    "openvino": ("f32", "bf16", "int8"),
}
# Formats export.py quantises to int8 (benchmark.py asks).
INT8_FORMATS = tuple(name for name, precisions in FORMAT_PRECISIONS.items() if "int8" in precisions)
# The default: NNCF's own default subset size, enough for stable activation ranges.
DEFAULT_CALIBRATION_SIZE = 300
# Training images that score each candidate of the accuracy-aware quantisation (export.py
# --max-accuracy-drop): 30 per object for the demo's three, as its test split has.
DEFAULT_VALIDATION_SIZE = 90


class ExportError(RuntimeError):
    """A converter is missing or failed, or the export does not match the Keras model."""


class QuantizationError(RuntimeError):
    """A precision a format cannot take, NNCF missing, or unusable calibration data."""


def check_precision(export_format, precision):
    """Raises :class:`QuantizationError` unless ``export_format`` supports ``precision``.

    Args:
        export_format (str): one of ``runtime.export.common.FORMATS``.
        precision (str): one of :data:`PRECISIONS`.
    """
    supported = FORMAT_PRECISIONS.get(export_format, ())
    if precision not in supported:
        raise QuantizationError(
            f"--precision {precision}: --format {export_format} exports {', '.join(supported) or 'nothing'} only "
            f"(bf16 and int8 are OpenVINO's: --format openvino)"
        )


def arguments_problem(export_format, precision, dataset_type, calibration_size, max_accuracy_drop=None,
                      validation_size=None):
    """What is wrong with export.py's precision arguments, as its error message, or None.

    Args:
        export_format (str): ``--format``.
        precision (str): ``--precision``.
        dataset_type (str | None): the dataset subcommand, if any (int8's calibration images).
        calibration_size (int): ``--calibration-size``.
        max_accuracy_drop (float | None): ``--max-accuracy-drop``, ADD(-S) points.
        validation_size (int | None): ``--validation-size``.

    Returns:
        str | None: the message.
    """
    try:
        check_precision(export_format, precision)
    except QuantizationError as error:
        return str(error)
    if precision == "int8" and dataset_type is None:
        return ("--precision int8 needs a dataset subcommand for its calibration images, e.g. "
                "... --precision int8 occlusion PATH")
    if precision != "int8" and dataset_type is not None:
        return f"the {dataset_type} subcommand gives int8 its calibration images; --precision {precision} does not use it"
    if calibration_size < 1:
        return f"--calibration-size must be at least 1, got {calibration_size}"
    if max_accuracy_drop is not None:
        if precision != "int8":
            return f"--max-accuracy-drop is for --precision int8, not {precision}"
        if not 0.0 <= max_accuracy_drop <= 100.0:
            return f"--max-accuracy-drop is ADD(-S) points in [0, 100], got {max_accuracy_drop}"
        if validation_size is not None and validation_size < 1:
            return f"--validation-size must be at least 1, got {validation_size}"
    return None


def graph_score_threshold(run_threshold, requested=None):
    """The score threshold an export's NMS keeps: the one asked for, else the lower of
    :data:`EXPORT_SCORE_THRESHOLD` and the model's own.

    Args:
        run_threshold (float): the Keras model's (the training run's) threshold.
        requested (float | None): ``export.py --score-threshold``.

    Returns:
        float: the threshold to set in the model before exporting.
    """
    return min(EXPORT_SCORE_THRESHOLD, run_threshold) if requested is None else requested


def require(*modules):
    """Imports the converter packages, with an install hint instead of a bare ImportError.

    Returns:
        module: the first of ``modules``.
    """
    loaded = []
    for name in modules:
        try:
            loaded.append(importlib.import_module(name))
        except ImportError as error:
            raise ExportError(f"exporting needs the '{name}' package: pip install -e '.[deploy]'") from error
    return loaded[0]


def is_previous_export(path, export_format):
    """True when ``path`` is an export of ``export_format`` (which a rerun may replace).

    Args:
        path (str): an existing file or folder.
        export_format (str): one of ``FORMATS``.

    Returns:
        bool: a SavedModel folder (``saved_model.pb`` and nothing foreign beside it), or a file with
        the format's extension and signature (TFLite ``TFL3``, an OpenVINO ``<net`` XML, an ONNX
        protobuf starting with its ``ir_version`` field).
    """
    if export_format == "saved_model":
        if not os.path.isdir(path) or not os.path.isfile(os.path.join(path, "saved_model.pb")):
            return False
        return set(os.listdir(path)) <= SAVED_MODEL_ENTRIES
    if not os.path.isfile(path) or not path.endswith(DEFAULT_EXTENSIONS[export_format]):
        return False
    with open(path, "rb") as file:
        head = file.read(512)
    if export_format == "tflite":
        return head[4:8] == b"TFL3"
    if export_format == "openvino":
        return head.lstrip().startswith(b"<?xml") and b"<net" in head
    return head[:1] == b"\x08"


def default_output(weights, export_format):
    """The export's path beside its weights: the weights' stem plus the format's extension.

    Args:
        weights (str): the source model.
        export_format (str): one of ``FORMATS``.

    Returns:
        str: e.g. ``phi_0_best_saved_model`` or ``phi_0_best.onnx``.
    """
    stem = os.fspath(weights)
    for suffix in WEIGHTS_SUFFIXES:
        if stem.endswith(suffix):
            stem = stem[: -len(suffix)]
            break
    return stem + ("_saved_model" if export_format == "saved_model" else "") + DEFAULT_EXTENSIONS[export_format]


def resolve_output(output, export_format, weights=None):
    """The file or folder to write: ``output``, or a file inside it when it is an existing folder.

    ``--output DIR`` works for every format: a file format writes ``DIR/<weights stem><ext>`` (or
    ``DIR/model<ext>``) when ``DIR`` is an existing folder that is not a SavedModel, ends with a
    path separator, or lacks the format's extension (OpenVINO itself refuses an ``.xml`` path
    without it, with "Path for xml file doesn't contains file name with 'xml' extension").

    Args:
        output (str): the ``--output`` argument.
        export_format (str): one of ``FORMATS``.
        weights (str | None): the source model, for the file name.

    Returns:
        str: the path.
    """
    output = os.fspath(output)
    into_folder = output.endswith(os.sep) or (os.path.isdir(output) and not is_previous_export(output, "saved_model"))
    into_folder |= not os.path.isfile(output) and not output.lower().endswith(DEFAULT_EXTENSIONS[export_format])
    if export_format == "saved_model" or not into_folder:
        return output
    stem = os.path.basename(default_output(weights, export_format)) if weights else "model" + DEFAULT_EXTENSIONS[export_format]
    return os.path.join(output, stem)


def unavailable_reason(backend, precision):
    """Why ``backend`` cannot run at ``precision`` here, or None when it can."""
    if precision == "f32":
        return None
    if precision == "bf16":
        return None if backend == "openvino" else (
            f"{backend} has no bf16 inference mode on the CPU here (OpenVINO's INFERENCE_PRECISION_HINT is the bf16 path)")
    if backend not in INT8_FORMATS:
        return f"export.py --precision int8 does not offer {backend} (int8 formats: {', '.join(INT8_FORMATS)})"
    return None
