"""runtime.metadata: what an export records (its NMS score threshold, OpenVINO's precision) reads back the
same from every format, and a file that records nothing reads as None (its threshold unknown)."""
import numpy as np
import pytest

import runtime.metadata as metadata
from tests.runtime_models import tiny_onnx


def test_onnx_threshold_round_trip(tmp_path):
    onnxruntime = pytest.importorskip("onnxruntime")
    path = str(tiny_onnx(tmp_path / "tiny.onnx"))
    assert metadata.onnx_threshold(onnxruntime.InferenceSession(path)) is None
    metadata.record_onnx_threshold(path, 0.0125)
    assert metadata.onnx_threshold(onnxruntime.InferenceSession(path)) == 0.0125


def _small_openvino_model():
    import openvino
    import openvino.opset13 as ops

    image = ops.parameter([1, 4, 4, 3], np.float32, name="image")
    return openvino.Model([ops.result(ops.relu(image))], [image], "small")


def test_openvino_threshold_and_precision_round_trip(tmp_path):
    openvino = pytest.importorskip("openvino")
    model = _small_openvino_model()
    assert metadata.openvino_threshold(model) is None
    assert metadata.recorded_openvino_precision(model) == metadata.OPENVINO_DEFAULT_PRECISION == "f32"
    metadata.record_openvino_threshold(model, 0.3)
    metadata.set_inference_precision(model, "bf16")
    path = str(tmp_path / "small.xml")
    openvino.save_model(model, path, compress_to_fp16=False)
    read = openvino.Core().read_model(path)
    assert metadata.openvino_threshold(read) == 0.3
    assert metadata.recorded_openvino_precision(read) == "bf16"


def _small_tflite():
    import tensorflow as tf

    function = tf.function(lambda image: {"scores": tf.reduce_mean(image, axis=[1, 2, 3])},
                           input_signature=[tf.TensorSpec((1, 4, 4, 3), tf.float32, name="image")])
    converter = tf.lite.TFLiteConverter.from_concrete_functions([function.get_concrete_function()], function)
    return converter.convert()


def test_tflite_threshold_round_trip_keeps_the_model_runnable(tmp_path):
    import tensorflow as tf

    plain, recorded = tmp_path / "plain.tflite", tmp_path / "recorded.tflite"
    flatbuffer = _small_tflite()
    plain.write_bytes(flatbuffer)
    recorded.write_bytes(metadata.tflite_with_threshold(flatbuffer, 0.05))
    assert metadata.tflite_threshold(str(plain)) is None
    assert metadata.tflite_threshold(str(recorded)) == 0.05
    interpreter = tf.lite.Interpreter(model_path=str(recorded))
    interpreter.allocate_tensors()
    image = np.arange(48, dtype=np.float32).reshape(1, 4, 4, 3)
    interpreter.set_tensor(interpreter.get_input_details()[0]["index"], image)
    interpreter.invoke()
    scores = interpreter.get_tensor(interpreter.get_output_details()[0]["index"])
    np.testing.assert_allclose(scores, [image.mean()], rtol=1e-6)


def test_saved_model_threshold_round_trip(tmp_path):
    import keras
    import tensorflow as tf

    model = keras.Sequential([keras.Input((3,)), keras.layers.Dense(1)])
    archive = keras.export.ExportArchive()
    archive.track(model)
    archive.add_variable_collection(*metadata.saved_model_threshold_variable(0.02))
    archive.add_endpoint("serve", model.call, input_signature=[tf.TensorSpec((None, 3), tf.float32)])
    archive.write_out(str(tmp_path / "saved_model"), verbose=False)
    assert metadata.saved_model_threshold(tf.saved_model.load(str(tmp_path / "saved_model"))) == pytest.approx(0.02)
    assert metadata.saved_model_threshold(object()) is None
