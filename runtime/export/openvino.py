"""The OpenVINO export: an IR (``.xml`` + ``.bin``, batch 1) converted from a batch-1 SavedModel.

OpenVINO reads the SavedModel's functional While loop (the padded NMS) directly; from the ONNX
export it fails on the Loop node (openvino 2026.4: "loop body graph canonical inputs size does not
match"), so the SavedModel is the source. bf16 is recorded as the IR's inference precision; int8
is quantised by ``runtime.export.quantize``.

Example:
    >>> export_openvino(prediction_model, "model.xml", precision="bf16")  # doctest: +SKIP
"""
import runtime.export.quantize as quantize
import runtime.metadata as metadata
from runtime.export.common import require
from runtime.export.saved_model import batch_one_saved_model
from runtime.keras_predictors import get_score_threshold


def export_openvino(prediction_model, output, saved_model=None, precision="f32", calibration=None,
                    accuracy_control=None):
    """Writes an OpenVINO IR (``output`` .xml plus its .bin, batch 1), converted from a SavedModel.

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        output (str): the ``.xml`` file.
        saved_model (str | None): a batch-1 SavedModel of the same model to convert.
        precision (str): ``f32``; ``bf16`` (recorded as the IR's inference precision); ``int8``
            (quantised with NNCF, ``quantize.quantize_openvino``).
        calibration (Sequence[dict] | None): int8 calibration inputs (``quantize.calibration_inputs``).
        accuracy_control (dict | None): int8 only: ``validation``, ``validation_fn`` and ``max_drop`` of
            ``quantize.quantize_openvino_accuracy_aware`` (NNCF's accuracy-aware quantisation);
            None quantises with the default float scopes alone.

    Returns:
        str: ``output``.
    """
    openvino = require("openvino")
    with batch_one_saved_model(prediction_model, saved_model) as source:
        converted = openvino.convert_model(source)
        _make_top_k_unstable(converted)
        if precision == "int8" and accuracy_control:
            converted = quantize.quantize_openvino_accuracy_aware(converted, calibration, **accuracy_control)
        elif precision == "int8":
            converted = quantize.quantize_openvino(converted, calibration)
        else:
            metadata.set_inference_precision(converted, precision)
        metadata.record_openvino_threshold(converted, get_score_threshold(prediction_model))
        # Weights stay f32: compressing them to f16 would cost the 1e-3 parity with Keras.
        openvino.save_model(converted, output, compress_to_fp16=False)
    return output


def _make_top_k_unstable(openvino_model):
    """Drops the ``stable`` flag that OpenVINO's TF frontend puts on every converted ``TopK``.

    TensorFlow's ``top_k`` orders ties by index, so the frontend asks for a stable TopK; OpenVINO's
    CPU plugin implements that in O(N·k): on the 49,104 × 8 class scores of φ=0 with k = 1000 it
    took 1.2 s of a 1.3 s inference (measured), against 2 ms unstable. Only exactly equal
    scores can come out in another order.
    """
    for operation in openvino_model.get_ops():
        if operation.get_type_name() == "TopK" and operation.get_attributes().get("stable"):
            operation.set_attribute("stable", False)
