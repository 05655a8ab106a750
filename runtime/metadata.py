"""What an export records about itself, written by ``runtime.export`` and read back by ``runtime.predictors``.

One contract, one place: each format keeps the score threshold of its NMS (the lowest threshold
the export can serve; a Predictor applies any higher one itself), and an OpenVINO IR its inference
precision:

- SavedModel: a variable collection named :data:`EXPORT_THRESHOLD_KEY`;
- ONNX: a ``metadata_props`` entry :data:`EXPORT_THRESHOLD_KEY`;
- OpenVINO: ``rt_info`` at :data:`OPENVINO_THRESHOLD_RT_INFO` (the threshold) and
  :data:`OPENVINO_PRECISION_RT_INFO` (the inference precision, ``--precision bf16``);
- TFLite: a flatbuffer metadata entry :data:`EXPORT_THRESHOLD_KEY`.

An export made before the threshold was recorded reads as None (its threshold is unknown).

Example:
    >>> record_openvino_threshold(openvino_model, 0.01)  # doctest: +SKIP
    >>> openvino_threshold(openvino_model)  # doctest: +SKIP
    0.01
"""
import numpy as np

EXPORT_THRESHOLD_KEY = "efficientpose_score_threshold"
OPENVINO_THRESHOLD_RT_INFO = ("efficientpose", "score_threshold")
OPENVINO_PRECISION_RT_INFO = ("runtime_options", "INFERENCE_PRECISION_HINT")
# OpenVINO picks bf16 on CPUs with AMX/AVX512-BF16 unless told otherwise; bf16 loses the 1e-3
# pose parity with Keras, so f32 is the default and bf16 is opt-in.
OPENVINO_DEFAULT_PRECISION = "f32"


def saved_model_threshold_variable(score_threshold):
    """The variable that :func:`saved_model_threshold` reads back, for ``ExportArchive.add_variable_collection``.

    Returns:
        tuple[str, list[keras.Variable]]: the collection name and its one variable.
    """
    import keras

    variable = keras.Variable(float(score_threshold), trainable=False, name=EXPORT_THRESHOLD_KEY)
    return EXPORT_THRESHOLD_KEY, [variable]


def saved_model_threshold(loaded):
    """The NMS score threshold of a loaded SavedModel (``tf.saved_model.load``), or None."""
    recorded = getattr(loaded, EXPORT_THRESHOLD_KEY, None)
    return float(recorded[0].numpy()) if recorded else None


def record_onnx_threshold(path, score_threshold):
    """Writes the NMS score threshold into the ``metadata_props`` of the ONNX file at ``path``."""
    import onnx

    proto = onnx.load(path)
    onnx.helper.set_model_props(proto, {EXPORT_THRESHOLD_KEY: repr(float(score_threshold))})
    onnx.save(proto, path)


def onnx_threshold(session):
    """The NMS score threshold an ONNX Runtime session's model records, or None."""
    recorded = session.get_modelmeta().custom_metadata_map.get(EXPORT_THRESHOLD_KEY)
    return None if recorded is None else float(recorded)


def record_openvino_threshold(openvino_model, score_threshold):
    """Records the NMS score threshold in an OpenVINO model's ``rt_info`` (saved with it)."""
    openvino_model.set_rt_info(repr(float(score_threshold)), list(OPENVINO_THRESHOLD_RT_INFO))


def openvino_threshold(openvino_model):
    """The NMS score threshold an IR's ``rt_info`` records, or None."""
    key = list(OPENVINO_THRESHOLD_RT_INFO)
    return float(openvino_model.get_rt_info(key).astype(str)) if openvino_model.has_rt_info(key) else None


def set_inference_precision(openvino_model, precision):
    """Records the inference precision in the IR's ``rt_info``, for ``runtime.OpenVinoPredictor``.

    Args:
        openvino_model (openvino.Model): the model to save.
        precision (str): ``f32`` or ``bf16``.
    """
    openvino_model.set_rt_info(precision, list(OPENVINO_PRECISION_RT_INFO))


def recorded_openvino_precision(openvino_model):
    """The inference precision an IR's rt_info records (export.py ``--precision bf16``), else f32.

    Args:
        openvino_model (openvino.Model): a model read from an ``.xml``.

    Returns:
        str: e.g. ``f32`` or ``bf16``.
    """
    key = list(OPENVINO_PRECISION_RT_INFO)
    if openvino_model.has_rt_info(key):
        return str(openvino_model.get_rt_info(key).astype(str))
    return OPENVINO_DEFAULT_PRECISION


def tflite_with_threshold(flatbuffer, score_threshold):
    """The TFLite flatbuffer with the NMS score threshold in its metadata (:func:`tflite_threshold`).

    Args:
        flatbuffer (bytes): the converter's output.
        score_threshold (float): the threshold of the graph's NMS.

    Returns:
        bytes: the flatbuffer to write.
    """
    from tensorflow.lite.python import schema_py_generated as schema
    from tensorflow.lite.tools import flatbuffer_utils

    model = flatbuffer_utils.convert_bytearray_to_object(bytearray(flatbuffer))
    buffer = schema.BufferT()
    buffer.data = np.frombuffer(repr(float(score_threshold)).encode(), np.uint8)
    model.buffers.append(buffer)
    entry = schema.MetadataT()
    entry.name, entry.buffer = EXPORT_THRESHOLD_KEY, len(model.buffers) - 1
    model.metadata = [*(model.metadata or []), entry]
    return bytes(flatbuffer_utils.convert_object_to_bytearray(model))


def tflite_threshold(path):
    """The NMS score threshold a ``.tflite`` file records in its flatbuffer metadata, or None."""
    from tensorflow.lite.python import schema_py_generated as schema

    with open(path, "rb") as file:
        flatbuffer = bytearray(file.read())
    model = schema.Model.GetRootAs(flatbuffer, 0)
    for index in range(model.MetadataLength()):
        entry = model.Metadata(index)
        if entry.Name() is not None and entry.Name().decode() == EXPORT_THRESHOLD_KEY:
            return float(model.Buffers(entry.Buffer()).DataAsNumpy().tobytes().decode())
    return None
