"""Running a trained model: from a file to a Predictor, on every backend, and its detections.

- ``runtime.loading``: the one path from a model file (and its ``training_info.json``) to a model;
- ``runtime.predictors``: one Predictor per exported backend, and the thread settings;
- ``runtime.keras_predictors``: the Keras backend and the score threshold of a Keras model;
- ``runtime.detections``: the detection filter, the one matcher and the export parity checks;
- ``runtime.metadata``: what an export records about itself (its NMS threshold, its precision);
- ``runtime.export``: the exporters (SavedModel, ONNX, TFLite, OpenVINO) and int8 quantisation;
- ``runtime.prediction``: the one prediction loop (images in, poses out, timed or not), with
  ``cameras``, ``catalog``, ``records`` and ``video`` for inference's inputs and outputs;
- ``runtime.benchmarking``, ``runtime.timing``, ``runtime.benchmark_report``: the benchmark's
  object-count control, interleaved timing, and its tables and charts.

For convenience ``runtime.load_predictor`` and the other public names below resolve to their
submodule on first use (PEP 562), so ``import runtime.export.common`` alone loads no Keras. Library
code imports the submodules themselves.
"""
import importlib

_PUBLIC = {
    "apply_score_threshold": "runtime.detections",
    "kept_detections": "runtime.detections",
    "KerasPredictor": "runtime.keras_predictors",
    "LiveKerasPredictor": "runtime.predictors",
    "as_predictor": "runtime.predictors",
    "call_prediction_model": "runtime.keras_predictors",
    "get_score_threshold": "runtime.keras_predictors",
    "set_score_threshold": "runtime.keras_predictors",
    "backend_for_path": "runtime.loading",
    "copy_training_info": "runtime.loading",
    "export_training_info": "runtime.loading",
    "load_keras_model": "runtime.loading",
    "load_predictor": "runtime.loading",
    "read_run_config": "runtime.loading",
    "EXPORT_THRESHOLD_KEY": "runtime.metadata",
    "OPENVINO_DEFAULT_PRECISION": "runtime.metadata",
    "OPENVINO_PRECISION_RT_INFO": "runtime.metadata",
    "OPENVINO_THRESHOLD_RT_INFO": "runtime.metadata",
    "recorded_openvino_precision": "runtime.metadata",
    "BACKENDS": "runtime.predictors",
    "DETECTION_OUTPUT_NAMES": "runtime.predictors",
    "INPUT_NAMES": "runtime.predictors",
    "OUTPUT_NAMES": "runtime.predictors",
    "ModelLoadError": "runtime.predictors",
    "OnnxPredictor": "runtime.predictors",
    "OpenVinoPredictor": "runtime.predictors",
    "Predictor": "runtime.predictors",
    "SavedModelPredictor": "runtime.predictors",
    "TFLitePredictor": "runtime.predictors",
    "configure_tensorflow_threads": "runtime.predictors",
    "tensorflow_thread_settings": "runtime.predictors",
}


def __getattr__(name):
    if name not in _PUBLIC:
        raise AttributeError(f"module 'runtime' has no attribute {name!r}")
    return getattr(importlib.import_module(_PUBLIC[name]), name)


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
