"""The SavedModel export: a ``serving_default`` signature with named inputs and outputs.

Inputs ``image`` (B, S, S, 3) float32 in [0, 255] and ``camera_parameters`` (B, 6); outputs
``boxes``, ``scores``, ``labels``, ``rotations`` and ``translations``. The batch size is free
unless fixed; the ONNX, TFLite and OpenVINO converters start from a batch-1 SavedModel
(:class:`batch_one_saved_model`), and ONNX from its frozen graph (:func:`frozen_graph_def`).

Example:
    >>> export_saved_model(prediction_model, "model_saved_model")  # doctest: +SKIP
"""
import os
import tempfile

import keras
import tensorflow as tf
from tensorflow.python.framework.convert_to_constants import convert_variables_to_constants_v2

import runtime.metadata as metadata
from runtime.folding import fold_batch_normalization
from runtime.keras_predictors import call_prediction_model, get_score_threshold


def serving_function(prediction_model, batch_size=None):
    """A ``tf.function`` with the serving signature: named inputs in, named outputs out.

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        batch_size (int | None): fixed batch size, or None for a free one.

    Returns:
        tf.types.experimental.GenericFunction: call with ``image``, ``camera_parameters``.
    """
    size = int(prediction_model.inputs[0].shape[1])
    signature = [
        tf.TensorSpec((batch_size, size, size, 3), tf.float32, name="image"),
        tf.TensorSpec((batch_size, 6), tf.float32, name="camera_parameters"),
    ]

    def serve(image, camera_parameters):
        outputs = call_prediction_model(prediction_model, image, camera_parameters)
        # Named identities give the frozen graph (ONNX, OpenVINO) stable output tensor names.
        return {name: tf.identity(value, name=name) for name, value in outputs.items()}

    return tf.function(serve, input_signature=signature, autograph=False)


def export_saved_model(prediction_model, output, batch_size=None):
    """Writes a SavedModel whose ``serving_default`` signature has the named inputs and outputs.

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        output (str): directory to create.
        batch_size (int | None): None keeps the batch size free.

    Returns:
        str: ``output``.
    """
    # Batch norms folded into the convolutions: the same outputs, 13-18% faster on a CPU (runtime.folding).
    prediction_model = fold_batch_normalization(prediction_model)
    archive = keras.export.ExportArchive()
    archive.track(prediction_model)
    archive.add_variable_collection(*metadata.saved_model_threshold_variable(get_score_threshold(prediction_model)))
    function = serving_function(prediction_model, batch_size)
    archive.add_endpoint("serving_default", function)
    archive.write_out(output, verbose=False)
    return output


def frozen_graph_def(saved_model):
    """The serving signature of a SavedModel as a GraphDef with every variable a constant.

    Args:
        saved_model (str): a SavedModel directory from :func:`export_saved_model`.

    Returns:
        tuple: (graph_def, {graph input tensor name: signature input name},
        {output name: graph output tensor name}).
    """
    loaded = tf.saved_model.load(saved_model)  # keeps the signature's variables alive
    signature = loaded.signatures["serving_default"]
    # Functional While ops stay as they are: lowered to Switch/Merge, tf2onnx sees a cyclic graph.
    frozen = convert_variables_to_constants_v2(signature, lower_control_flow=False)
    specs = signature.structured_input_signature[1]
    spec_names = {f"{spec.name}:0": name for name, spec in specs.items()}
    inputs = {tensor.name: spec_names.get(tensor.name, tensor.name.split(":")[0])
              for tensor in frozen.inputs if tensor.dtype != tf.resource}
    # Graph outputs follow tf.nest's flattening of the output dict (sorted keys).
    flat_keys = tf.nest.flatten({name: name for name in signature.structured_outputs})
    output_names = {name: tensor.name for name, tensor in zip(flat_keys, frozen.outputs)}
    graph_def = frozen.graph.as_graph_def()
    del loaded
    return graph_def, inputs, output_names


class batch_one_saved_model:
    """The given batch-1 SavedModel, or a temporary one exported from the Keras model.

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        saved_model (str | None): a batch-1 SavedModel of the same model, used as it is.
    """

    def __init__(self, prediction_model, saved_model):
        self.prediction_model = prediction_model
        self.saved_model = saved_model
        self._scratch = None

    def __enter__(self):
        if self.saved_model is not None:
            return self.saved_model
        self._scratch = tempfile.TemporaryDirectory()
        return export_saved_model(self.prediction_model, os.path.join(self._scratch.name, "saved_model"), batch_size=1)

    def __exit__(self, *exc_info):
        if self._scratch is not None:
            self._scratch.cleanup()
