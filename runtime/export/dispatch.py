"""The export dispatcher: any format, written safely (staged beside the output, renamed into place).

Example:
    >>> export(prediction_model, "onnx", "model.onnx")  # doctest: +SKIP
    'model.onnx'
"""
import os

import numpy as np

import runtime.export.saved_model as saved_model_export
from core import outputs
from runtime.export.common import FORMATS, check_precision, is_previous_export
from runtime.export.onnx import export_onnx
from runtime.export.openvino import export_openvino
from runtime.export.tflite import export_tflite

# The converters that start from a batch-1 SavedModel (the SavedModel itself has a free batch).
CONVERTERS = {"tflite": export_tflite, "onnx": export_onnx, "openvino": export_openvino}


def export(prediction_model, export_format, output, saved_model=None, overwrite=False, precision="f32",
           calibration=None, accuracy_control=None):
    """Exports in one of ``FORMATS``, safely.

    The export is written to a temporary path beside ``output`` and renamed into place when
    complete: a failed export leaves any previous one whole. An existing ``output`` that is not a
    previous export of the same format is refused unless ``overwrite``.

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        export_format (str): one of ``FORMATS``.
        output (str): the file or directory to write.
        saved_model (str | None): for tflite, onnx and openvino, an existing batch-1 SavedModel of
            the same model to convert instead of exporting one (saves the trace).
        overwrite (bool): replace an existing ``output`` of any kind.
        precision (str): one of ``common.FORMAT_PRECISIONS[export_format]``.
        calibration (Sequence[dict] | None): int8 calibration inputs.
        accuracy_control (dict | None): int8 accuracy-aware quantisation (see ``export_openvino``).

    Returns:
        str: the written path.

    Raises:
        core.outputs.OutputError: ``output`` exists and is not a previous export of this format.
        common.QuantizationError: the format does not take ``precision``.
    """
    if export_format not in FORMATS:
        raise ValueError(f"unknown export format {export_format!r}; choose from {FORMATS}")
    check_precision(export_format, precision)
    options = {"precision": precision, "calibration": calibration, "accuracy_control": accuracy_control}
    options = options if export_format == "openvino" else {}
    with outputs.atomic_output(output, lambda path: is_previous_export(path, export_format), overwrite) as staged:
        if export_format == "saved_model":
            # Looked up on the module at call time, so a test can stand in for the writer.
            saved_model_export.export_saved_model(prediction_model, staged)
        else:
            CONVERTERS[export_format](prediction_model, staged, saved_model=saved_model, **options)
    return os.fspath(output)


def export_int8(prediction_model, export_format, output, calibration, saved_model=None):
    """Writes an int8 export of a Keras prediction model (:func:`export` with ``precision="int8"``).

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        export_format (str): one of ``common.INT8_FORMATS``.
        output (str): the file to write (replaced if it exists).
        calibration (Sequence[dict] | tuple): network inputs from ``quantize.calibration_inputs``, or
            a pair of arrays ``(images (N, S, S, 3), camera_parameters (N, 6))``.
        saved_model (str | None): a batch-1 SavedModel of the same model to convert.

    Returns:
        str: ``output``.
    """
    if isinstance(calibration, tuple) and len(calibration) == 2 and not isinstance(calibration[0], dict):
        images, cameras = (np.asarray(array, np.float32) for array in calibration)
        calibration = [{"image": image[None], "camera_parameters": camera[None]} for image, camera in zip(images, cameras)]
    return export(prediction_model, export_format, output, saved_model=saved_model, overwrite=True, precision="int8",
                  calibration=calibration)  # fmt: skip
