"""The TFLite export: a flatbuffer (batch 1) with the ``serving_default`` signature, NMS in the graph.

The converter is allowed TensorFlow ops (``SELECT_TF_OPS``, run by the Flex delegate) for what
TFLite has no builtin for.

Example:
    >>> export_tflite(prediction_model, "model.tflite")  # doctest: +SKIP
"""
import tensorflow as tf

import runtime.metadata as metadata
from runtime.export.saved_model import batch_one_saved_model
from runtime.keras_predictors import get_score_threshold


def export_tflite(prediction_model, output, saved_model=None):
    """Writes a TFLite model (batch 1) with a ``serving_default`` signature, NMS in the graph.

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        output (str): the ``.tflite`` file.
        saved_model (str | None): a batch-1 SavedModel of the same model to convert.

    Returns:
        str: ``output``.
    """
    with batch_one_saved_model(prediction_model, saved_model) as source:
        converter = tf.lite.TFLiteConverter.from_saved_model(source, signature_keys=["serving_default"])
        # TensorFlow ops (Flex) for anything without a TFLite builtin.
        converter.target_spec.supported_ops = [tf.lite.OpsSet.TFLITE_BUILTINS, tf.lite.OpsSet.SELECT_TF_OPS]
        flatbuffer = converter.convert()
    with open(output, "wb") as file:
        file.write(metadata.tflite_with_threshold(flatbuffer, get_score_threshold(prediction_model)))
    return output
