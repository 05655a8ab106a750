"""One ``predict(image, camera_parameters)`` interface over every runtime a model can run on.

One Predictor per backend, each with its own loading checks and thread settings:

- ``keras``: a Keras prediction model (``runtime.keras_predictors``, which keeps the Keras imports
  out of this module);
- ``saved_model``: a SavedModel's ``serving_default`` signature (TensorFlow, no Keras);
- ``onnx``: ONNX Runtime (no TensorFlow);
- ``openvino``: an OpenVINO IR (no TensorFlow);
- ``tflite``: the TFLite interpreter (with the Flex delegate that ships with TensorFlow).

Every predictor takes ``image`` (B, S, S, 3) float32 in [0, 255] and ``camera_parameters``
(B, 6) float32, and returns a dict of NumPy arrays with the prediction model's output names. A
file becomes a predictor through ``runtime.loading.load_predictor``, the one path from a file.

Example:
    >>> predictor = OnnxPredictor("model.onnx", threads=2)  # doctest: +SKIP
    >>> outputs = predictor.predict(image[None], camera_parameters[None])  # doctest: +SKIP
    >>> outputs["rotations"].shape  # doctest: +SKIP
    (1, 100, 3)
"""
import os
import warnings

import numpy as np

import runtime.metadata as metadata
from runtime.detections import apply_score_threshold
from weights.formats import ModelLoadError, check_model_file, kind_for_name

INPUT_NAMES = ("image", "camera_parameters")
OUTPUT_NAMES = ("boxes", "scores", "labels", "rotations", "translations")
DETECTION_OUTPUT_NAMES = ("boxes", "scores", "labels")
BACKENDS = ("keras", "saved_model", "onnx", "openvino", "tflite")
# Thresholds this close count as equal (the recorded value went through float32 and text).
THRESHOLD_TOLERANCE = 1e-6


def _runtime_refusal(path, runtime_name, error, action="load"):
    """A runtime's refusal of a file as one line that names the file (their messages span lines)."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    # OpenVINO prefixes the reason with the C++ source lines that raised it.
    reasons = [line for line in lines if not line.startswith(("Exception from", "Check '"))] or lines
    return ModelLoadError(f"{path}: {runtime_name} cannot {action} it: {' '.join(reasons)[:400] or type(error).__name__}")


def configure_tensorflow_threads(threads):
    """Sets TensorFlow's intra- and inter-op thread pools; must run before TF executes any op.

    TensorFlow fixes its pools when it first runs an op; a later request cannot change them. That
    is reported with a warning (the pools in use are named), not ignored, so a benchmark never
    claims thread settings it did not get.

    Args:
        threads (int | None): threads per pool; None keeps TensorFlow's default (all cores).

    Returns:
        dict[str, int]: ``tf_intra_op`` and ``tf_inter_op`` as TensorFlow reports them afterwards
        (0 is TensorFlow's default: one thread per core).
    """
    import tensorflow as tf

    if threads:
        try:
            tf.config.threading.set_intra_op_parallelism_threads(int(threads))
            tf.config.threading.set_inter_op_parallelism_threads(int(threads))
        except RuntimeError:
            pass
    used = tensorflow_thread_settings()
    if threads and (used["tf_intra_op"], used["tf_inter_op"]) != (int(threads), int(threads)):
        warnings.warn(f"--threads {threads}: TensorFlow was already running with intra-op {used['tf_intra_op']}, "
                      f"inter-op {used['tf_inter_op']} threads (0 = one per core); those stay", stacklevel=2)
    return used


def tensorflow_thread_settings():
    """TensorFlow's intra- and inter-op pool sizes as it reports them (0: its default, one per core)."""
    import tensorflow as tf

    return {"tf_intra_op": tf.config.threading.get_intra_op_parallelism_threads(),
            "tf_inter_op": tf.config.threading.get_inter_op_parallelism_threads()}


def _as_inputs(image, camera_parameters):
    image = np.ascontiguousarray(image, dtype=np.float32)
    camera_parameters = np.ascontiguousarray(camera_parameters, dtype=np.float32)
    if image.ndim != 4 or image.shape[-1] != 3:
        raise ValueError(f"predict: image must be (B, S, S, 3), got {image.shape}")
    if camera_parameters.shape != (image.shape[0], 6):
        raise ValueError(f"predict: camera_parameters must be ({image.shape[0]}, 6), got {camera_parameters.shape}")
    return image, camera_parameters


def _normalise_outputs(outputs):
    """Output dict keyed by ``OUTPUT_NAMES`` as NumPy arrays (labels int32).

    ``rotations`` and ``translations`` may be absent (the vanilla EfficientDet has no pose heads).
    """
    result = {}
    for name in OUTPUT_NAMES:
        matches = [key for key in outputs if key == name or key.split(":")[0] == name]
        if matches:
            result[name] = np.asarray(outputs[matches[0]])
        elif name in DETECTION_OUTPUT_NAMES:
            raise ModelLoadError(f"model output '{name}' missing (outputs: {sorted(outputs)})")
    result["labels"] = result["labels"].astype(np.int32)
    return result


class Predictor:
    """Base class: ``predict`` plus the fixed square ``input_size`` the model was built for.

    Attributes:
        backend (str): one of ``BACKENDS``.
        input_size (int): S of the (B, S, S, 3) image input.
        path (str): where the model came from.
    """

    backend = None
    # The score threshold in the model's own NMS (None: not recorded) and the one ``predict``
    # applies on top of it (None: the graph's alone); see ``runtime.loading.load_predictor``.
    graph_score_threshold = None
    score_threshold = None

    def __init__(self, path, input_size):
        self.path = os.fspath(path)
        self.input_size = int(input_size)

    @property
    def effective_score_threshold(self):
        """The score threshold ``predict`` keeps detections at (None: unknown, an old export's)."""
        return self.score_threshold if self.score_threshold is not None else self.graph_score_threshold

    def request_score_threshold(self, score_threshold):
        """Makes ``predict`` keep only detections scoring at least ``score_threshold``.

        Args:
            score_threshold (float | None): None keeps the graph's threshold alone.

        Raises:
            ModelLoadError: the threshold is below the one in the model's NMS, which cannot give
                detections under it (the message names both and how to export a lower one).
        """
        if score_threshold is None:
            self.score_threshold = None
            return
        graph = self.graph_score_threshold
        if graph is not None and score_threshold < graph - THRESHOLD_TOLERANCE:
            raise ModelLoadError(
                f"{self.path}: score threshold {score_threshold:g} is below the export's own NMS score threshold "
                f"{graph:g}; the export cannot give detections under it. Export the model again with "
                f"`export.py --score-threshold {score_threshold:g}`, or use its Keras weights"
            )
        self.score_threshold = float(score_threshold)

    def predict(self, image, camera_parameters):
        """Runs the model.

        Args:
            image (np.ndarray): (B, S, S, 3) float32 in [0, 255], from ``preprocess_image``.
            camera_parameters (np.ndarray): (B, 6) float32 from ``camera_parameters_vector``.

        Returns:
            dict[str, np.ndarray]: ``boxes`` (B, D, 4), ``scores`` (B, D), ``labels`` (B, D) int32,
            ``rotations`` (B, D, 3), ``translations`` (B, D, 3).
        """
        image, camera_parameters = _as_inputs(image, camera_parameters)
        outputs = _normalise_outputs(self._run(image, camera_parameters))
        if self.score_threshold is not None:
            outputs = apply_score_threshold(outputs, self.score_threshold)
        return outputs

    def _run(self, image, camera_parameters):
        raise NotImplementedError

    def thread_settings(self):
        """The thread settings this runtime actually runs with, as it reports them.

        Returns:
            dict[str, int | str]: runtime-specific keys (TensorFlow's pools by default).
        """
        return tensorflow_thread_settings()


class SavedModelPredictor(Predictor):
    """The ``serving_default`` signature of a SavedModel, run by TensorFlow without Keras."""

    backend = "saved_model"

    def __init__(self, path):
        check_model_file(path, "saved_model")  # before TensorFlow loads
        import tensorflow as tf

        self._tf = tf
        try:
            loaded = tf.saved_model.load(os.fspath(path))
        except (OSError, ValueError, tf.errors.OpError) as error:
            raise _runtime_refusal(path, "TensorFlow", error) from error
        if "serving_default" not in loaded.signatures:
            raise ModelLoadError(f"{path}: SavedModel has no 'serving_default' signature")
        self._loaded = loaded  # the signature needs its owner alive
        self._signature = loaded.signatures["serving_default"]
        specs = self._signature.structured_input_signature[1]
        missing = [name for name in INPUT_NAMES if name not in specs]
        if missing:
            raise ModelLoadError(f"{path}: serving signature lacks input(s) {missing} (has {sorted(specs)})")
        super().__init__(path, specs["image"].shape[1])
        self.graph_score_threshold = metadata.saved_model_threshold(loaded)

    def _run(self, image, camera_parameters):
        outputs = self._signature(image=self._tf.constant(image), camera_parameters=self._tf.constant(camera_parameters))
        return {name: value.numpy() for name, value in outputs.items()}


class OnnxPredictor(Predictor):
    """An ONNX file on ONNX Runtime's CPU provider (TensorFlow is not used).

    Args:
        path (str): the ``.onnx`` file.
        threads (int | None): intra-op threads; None lets ONNX Runtime decide.
    """

    backend = "onnx"

    def __init__(self, path, threads=None):
        try:
            import onnxruntime
        except ImportError as error:
            raise ModelLoadError(f"{path}: needs onnxruntime (pip install '.[deploy]')") from error
        check_model_file(path, "onnx")
        options = onnxruntime.SessionOptions()
        if threads:
            options.intra_op_num_threads = int(threads)
            # Sequential execution runs one node at a time on the intra-op pool, so the process
            # uses ``threads`` cores, as TensorFlow's and OpenVINO's settings do.
            options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
            options.inter_op_num_threads = 1
        try:
            self._session = onnxruntime.InferenceSession(os.fspath(path), options, providers=["CPUExecutionProvider"])
        except Exception as error:  # ONNX Runtime's errors share no base class but Exception
            if type(error).__module__.startswith("onnxruntime"):
                raise _runtime_refusal(path, "ONNX Runtime", error) from error
            raise
        inputs = {node.name: node for node in self._session.get_inputs()}
        missing = [name for name in INPUT_NAMES if name not in inputs]
        if missing:
            raise ModelLoadError(f"{path}: ONNX model lacks input(s) {missing} (has {sorted(inputs)})")
        self._output_names = [node.name for node in self._session.get_outputs()]
        self._batch = inputs["image"].shape[0] if isinstance(inputs["image"].shape[0], int) else None
        super().__init__(path, inputs["image"].shape[1])
        self.graph_score_threshold = metadata.onnx_threshold(self._session)

    def _run(self, image, camera_parameters):
        values = self._session.run(self._output_names, {"image": image, "camera_parameters": camera_parameters})
        return dict(zip(self._output_names, values))

    def thread_settings(self):
        """ONNX Runtime's session options (0: its default, one thread per physical core)."""
        options = self._session.get_session_options()
        return {"ort_intra_op": options.intra_op_num_threads, "ort_inter_op": options.inter_op_num_threads,
                "ort_execution_mode": str(options.execution_mode).split(".")[-1]}


class OpenVinoPredictor(Predictor):
    """An OpenVINO IR (``.xml`` + ``.bin``) compiled for the CPU (TensorFlow is not used).

    Args:
        path (str): the ``.xml`` file.
        threads (int | None): inference threads; None lets OpenVINO decide.
        precision (str | None): ``f32`` (keeps parity) or ``bf16``; None: the precision the
            export recorded (``metadata.recorded_openvino_precision``).
    """

    backend = "openvino"

    def __init__(self, path, threads=None, precision=None):
        try:
            import openvino
        except ImportError as error:
            raise ModelLoadError(f"{path}: needs openvino (pip install '.[deploy]')") from error
        if kind_for_name(path) is not None:  # OpenVINO reads .onnx and .tflite files too: checked as such
            check_model_file(path)
        core = openvino.Core()
        try:
            model = core.read_model(os.fspath(path))
        except RuntimeError as error:
            raise _runtime_refusal(path, "OpenVINO", error) from error
        config = {"INFERENCE_PRECISION_HINT": precision or metadata.recorded_openvino_precision(model),
                  "PERFORMANCE_HINT": "LATENCY"}
        if threads:
            config["INFERENCE_NUM_THREADS"] = int(threads)
        try:
            compiled = core.compile_model(model, "CPU", config)
        except RuntimeError as error:
            raise _runtime_refusal(path, "OpenVINO", error, "compile") from error
        self._attach(compiled, path)
        self.graph_score_threshold = metadata.openvino_threshold(model)

    @classmethod
    def from_compiled(cls, compiled_model, path="<compiled OpenVINO model>"):
        """A predictor over a model already compiled (NNCF's accuracy-aware quantisation hands these out).

        Args:
            compiled_model (openvino.CompiledModel): with the ``image`` and ``camera_parameters`` inputs.
            path (str): a label for messages.
        """
        predictor = cls.__new__(cls)
        predictor._attach(compiled_model, path)
        return predictor

    def _attach(self, compiled_model, path):
        self._compiled = compiled_model
        self._request = self._compiled.create_infer_request()
        input_names = {port.get_any_name(): port for port in self._compiled.inputs}
        missing = [name for name in INPUT_NAMES if name not in input_names]
        if missing:
            raise ModelLoadError(f"{path}: OpenVINO model lacks input(s) {missing} (has {sorted(input_names)})")
        self._outputs = [(_port_name(port), port) for port in self._compiled.outputs]
        super().__init__(path, input_names["image"].get_partial_shape()[1].get_length())

    def _run(self, image, camera_parameters):
        results = self._request.infer({"image": image, "camera_parameters": camera_parameters})
        return {name: np.array(results[port]) for name, port in self._outputs}

    def thread_settings(self):
        """What the compiled model reports: its threads, streams and inference precision."""
        settings = {}
        for key, name in (("INFERENCE_NUM_THREADS", "ov_inference_num_threads"), ("NUM_STREAMS", "ov_num_streams"),
                          ("INFERENCE_PRECISION_HINT", "ov_inference_precision")):
            try:
                value = self._compiled.get_property(key)
            except RuntimeError:
                value = "not reported"
            # An element type prints as "<Type: 'float32'>"; its own spelling is "f32".
            settings[name] = value.to_string() if hasattr(value, "to_string") else str(value)
        return settings


def _port_name(port):
    """The output name we gave the tensor, among the aliases OpenVINO keeps for it."""
    names = port.get_names()
    for name in names:
        if name.split(":")[0] in OUTPUT_NAMES:
            return name.split(":")[0]
    return port.get_any_name()


class TFLitePredictor(Predictor):
    """A ``.tflite`` file through its signature runner (NMS may need the Flex delegate).

    Args:
        path (str): the ``.tflite`` file.
        threads (int | None): interpreter threads.
    """

    backend = "tflite"

    def __init__(self, path, threads=None):
        check_model_file(path, "tflite")  # before TensorFlow loads
        import tensorflow as tf

        self._threads = int(threads) if threads else None
        try:
            self._interpreter = tf.lite.Interpreter(model_path=os.fspath(path), num_threads=self._threads)
        except (ValueError, RuntimeError) as error:
            raise _runtime_refusal(path, "TFLite", error) from error
        signatures = self._interpreter.get_signature_list()
        if "serving_default" not in signatures:
            raise ModelLoadError(f"{path}: TFLite model has no 'serving_default' signature (has {sorted(signatures)})")
        self._runner = self._interpreter.get_signature_runner("serving_default")
        details = self._runner.get_input_details()
        missing = [name for name in INPUT_NAMES if name not in details]
        if missing:
            raise ModelLoadError(f"{path}: TFLite signature lacks input(s) {missing} (has {sorted(details)})")
        self._batch = int(details["image"]["shape"][0])
        super().__init__(path, details["image"]["shape"][1])
        self.graph_score_threshold = metadata.tflite_threshold(path)

    def _run(self, image, camera_parameters):
        if image.shape[0] != self._batch:
            self._interpreter.resize_tensor_input(self._runner.get_input_details()["image"]["index"], image.shape)
            self._batch = image.shape[0]
        return self._runner(image=image, camera_parameters=camera_parameters)

    def thread_settings(self):
        """The interpreter's thread count (the interpreter cannot be asked; -1 is its own choice)
        and TensorFlow's pools, which run the Flex (TensorFlow) ops of the graph."""
        return {"tflite_num_threads": self._threads if self._threads else -1, **tensorflow_thread_settings()}


class LiveKerasPredictor(Predictor):
    """A Keras prediction model that is still training, run with ``predict_on_batch``.

    Used by the training callback (through :func:`as_predictor`): ``predict_on_batch`` reads the
    live weights, and under ``MultiWorkerMirroredStrategy`` it takes part in the collectives every
    worker must join, which a plain ``tf.function`` would not.
    """

    backend = "keras"

    def __init__(self, model, path="<in memory>"):
        super().__init__(path, int(model.inputs[0].shape[1]))
        self.model = model

    def _run(self, image, camera_parameters):
        outputs = self.model.predict_on_batch([image, camera_parameters])
        return outputs if isinstance(outputs, dict) else dict(zip(OUTPUT_NAMES, outputs))


def as_predictor(model):
    """``model`` itself when it is a :class:`Predictor`, else a :class:`LiveKerasPredictor` of it."""
    return model if isinstance(model, Predictor) else LiveKerasPredictor(model)
