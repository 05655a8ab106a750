"""The ONNX export (opset 17, batch 1) through tf2onnx, with the NMS in the graph.

The concrete function is frozen first (``convert_variables_to_constants_v2`` then
``tf2onnx.convert.from_graph_def``): converting the Keras model or the unfrozen function turns the
constants of EfficientNet's in-graph Normalization layer into required graph inputs (seen with
TF 2.21 + tf2onnx 1.17).

Example:
    >>> export_onnx(prediction_model, "model.onnx")  # doctest: +SKIP
"""
import runtime.metadata as metadata
from runtime.export.common import require
from runtime.export.saved_model import batch_one_saved_model, frozen_graph_def
from runtime.keras_predictors import get_score_threshold

ONNX_OPSET = 17


def export_onnx(prediction_model, output, saved_model=None, opset=ONNX_OPSET):
    """Writes an ONNX model (batch 1) with inputs ``image``, ``camera_parameters`` and the named outputs.

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        output (str): the ``.onnx`` file.
        saved_model (str | None): a batch-1 SavedModel of the same model to convert (default: made
            here in a temporary folder).
        opset (int): ONNX opset.

    Returns:
        str: ``output``.
    """
    tf2onnx = require("tf2onnx", "onnx")
    with batch_one_saved_model(prediction_model, saved_model) as source:
        graph_def, inputs, output_names = frozen_graph_def(source)
        renames = {tensor: name for name, tensor in output_names.items()}
        renames.update(inputs)
        tf2onnx.convert.from_graph_def(
            graph_def,
            input_names=list(inputs),
            output_names=list(output_names.values()),
            opset=opset,
            tensors_to_rename=renames,
            output_path=output,
        )
    metadata.record_onnx_threshold(output, get_score_threshold(prediction_model))
    return output
