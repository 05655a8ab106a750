"""One ``predict(image, camera_parameters)`` interface over every runtime a model can run on.

(Over 600 lines on purpose: the five runtimes sit behind one interface, each with its own loading
checks and thread settings, and the model-file rules beside them; one module keeps that interface
in one place.)

``inference.py``, ``benchmark.py`` and ``export.py`` (its parity check) all go through
:func:`load_predictor`, so a model behaves the same whichever file it comes from:

- ``.keras``: a full Keras model (``keras.saving.load_model``, ``safe_mode=True``);
- ``.weights.h5`` / ``.h5``: weights only; the prediction model is rebuilt from ``phi`` and
  ``num_classes`` with ``model.build_EfficientPose``;
- a SavedModel directory: its ``serving_default`` signature (TensorFlow, no Keras);
- ``.onnx``: ONNX Runtime (no TensorFlow);
- ``.xml``: OpenVINO IR (no TensorFlow);
- ``.tflite``: the TFLite interpreter (with the Flex delegate that ships with TensorFlow).

Every predictor takes ``image`` (B, S, S, 3) float32 in [0, 255] and ``camera_parameters``
(B, 6) float32, and returns a dict of NumPy arrays with the prediction model's output names.

Example:
    >>> predictor = load_predictor("model.onnx", threads=2)  # doctest: +SKIP
    >>> outputs = predictor.predict(image[None], camera_parameters[None])  # doctest: +SKIP
    >>> outputs["rotations"].shape  # doctest: +SKIP
    (1, 100, 3)
"""
import os

import numpy as np

import run_config

INPUT_NAMES = ("image", "camera_parameters")
OUTPUT_NAMES = ("boxes", "scores", "labels", "rotations", "translations")
DETECTION_OUTPUT_NAMES = ("boxes", "scores", "labels")
BACKENDS = ("keras", "saved_model", "onnx", "openvino", "tflite")

# OpenVINO picks bf16 on CPUs with AMX/AVX512-BF16 unless told otherwise; bf16 loses the 1e-3
# pose parity with Keras, so f32 is the default and bf16 is opt-in.
OPENVINO_DEFAULT_PRECISION = "f32"
# Where an export records the score threshold of its NMS (export.py): the lowest threshold it can
# serve. ONNX keeps it in metadata_props, OpenVINO in rt_info, TFLite in the flatbuffer's metadata,
# a SavedModel as a variable collection. A Predictor applies any higher requested threshold itself.
EXPORT_THRESHOLD_KEY = "efficientpose_score_threshold"
OPENVINO_THRESHOLD_RT_INFO = ("efficientpose", "score_threshold")
# Detections a threshold removes become padding, as FilterDetections pads: label -1, score -1.
PADDING_LABEL = -1
PADDING_SCORE = -1.0
# Thresholds this close count as equal (the recorded value went through float32 and text).
THRESHOLD_TOLERANCE = 1e-6
# Where export.py records an IR's inference precision (``--precision bf16``) in its rt_info;
# OpenVinoPredictor uses it unless told a precision.
OPENVINO_PRECISION_RT_INFO = ("runtime_options", "INFERENCE_PRECISION_HINT")


class ModelLoadError(ValueError):
    """A weights file or exported model cannot be used; the message names the file."""


def apply_score_threshold(outputs, score_threshold):
    """Drops the detections scoring below ``score_threshold`` (they become padding).

    NMS run at a lower threshold keeps the same detections above a higher one, in the same order
    (greedy NMS never lets a lower-scored box suppress a higher one, and candidates are chosen
    before the threshold), so this gives an export the detections its graph would give at
    ``score_threshold``.

    Args:
        outputs (dict[str, np.ndarray]): batched predictor outputs (``scores`` (B, D) sorted
            descending per image, padded with label -1).
        score_threshold (float): minimum score kept.

    Returns:
        dict[str, np.ndarray]: the same keys and shapes.
    """
    keep = (np.asarray(outputs["labels"]) >= 0) & (np.asarray(outputs["scores"]) >= score_threshold)
    result = {}
    for name, value in outputs.items():
        value = np.asarray(value)
        if name == "labels":
            result[name] = np.where(keep, value, PADDING_LABEL).astype(value.dtype)
        elif name == "scores":
            result[name] = np.where(keep, value, PADDING_SCORE).astype(value.dtype)
        else:
            result[name] = value * keep.reshape(keep.shape + (1,) * (value.ndim - keep.ndim)).astype(value.dtype)
    return result


def backend_for_path(path):
    """The backend that reads ``path``, from its extension (a directory is a SavedModel).

    Args:
        path (str | os.PathLike): weights file or exported model.

    Returns:
        str: one of ``BACKENDS``.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        if not os.path.isfile(os.path.join(path, "saved_model.pb")):
            raise ModelLoadError(f"{path}: a directory but not a SavedModel (no saved_model.pb)")
        return "saved_model"
    if not os.path.isfile(path):
        raise FileNotFoundError(f"model not found: {path}")
    lowered = path.lower()
    for suffix, backend in ((".keras", "keras"), (".h5", "keras"), (".onnx", "onnx"), (".xml", "openvino"),
                            (".tflite", "tflite")):
        if lowered.endswith(suffix):
            return backend
    raise ModelLoadError(
        f"{path}: unknown model format (expected .keras, .weights.h5, a SavedModel directory, .onnx, "
        ".xml or .tflite)"
    )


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
        import warnings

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


def kept_detections(outputs, index=0, score_threshold=None):
    """The kept detections of one image of a prediction output (padding, label -1, dropped).

    The one detection filter: inference, the evaluator and the export checks all use it.

    Args:
        outputs (dict[str, np.ndarray]): a predictor's batched outputs.
        index (int): image in the batch.
        score_threshold (float | None): drop detections below it as well.

    Returns:
        dict[str, np.ndarray]: every output of that image, kept rows only (boxes (N, 4), scores (N,),
        labels (N,), rotations (N, 3), translations (N, 3)).
    """
    keep = np.asarray(outputs["labels"][index]) >= 0
    if score_threshold is not None:
        keep &= np.asarray(outputs["scores"][index]) >= score_threshold
    return {name: np.asarray(value[index])[keep] for name, value in outputs.items()}


class Predictor:
    """Base class: ``predict`` plus the fixed square ``input_size`` the model was built for.

    Attributes:
        backend (str): one of ``BACKENDS``.
        input_size (int): S of the (B, S, S, 3) image input.
        path (str): where the model came from.
    """

    backend = None
    # The score threshold in the model's own NMS (None: not recorded) and the one ``predict``
    # applies on top of it (None: the graph's alone); see :func:`load_predictor`.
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


class KerasPredictor(Predictor):
    """A Keras prediction model, called through ``tf.function`` traced once per batch size.

    With ``fixed_batch`` (the default) each batch size gets its own trace with the batch fixed in
    the input signature. ``FilterDetections`` then runs the per-image NMS op instead of
    ``tf.image.non_max_suppression_padded``, whose ``While`` loop is slower even without
    detections (README, Benchmark); both keep the same detections (``tests/test_inference.py``
    compares them). ``fixed_batch=False`` keeps one trace with a free batch size, as a
    SavedModel's signature has.

    Args:
        model (keras.Model): the prediction model of ``build_EfficientPose``.
        path (str): where it came from, for messages.
        fold_batch_norm (bool): run a copy with the batch norms folded into the convolutions
            (``model.fold_batch_normalization``: same outputs, faster). The copy holds the
            weights of the moment it is made, so pass False for a model that is still training.
        fixed_batch (bool): one trace per batch size with the batch fixed (fast NMS), or one
            trace with a free batch size.
    """

    backend = "keras"

    def __init__(self, model, path="<in memory>", fold_batch_norm=True, fixed_batch=True):
        import model as model_lib

        super().__init__(path, int(model.inputs[0].shape[1]))
        self.model = model_lib.fold_batch_normalization(model) if fold_batch_norm else model
        self.fixed_batch = bool(fixed_batch)
        self._functions = {}  # batch size (None: free) -> traced tf.function
        self.graph_score_threshold = get_score_threshold(self.model) if _has_filter_layer(self.model) else None

    def request_score_threshold(self, score_threshold):
        """A Keras model takes any threshold: it goes into its own NMS (retraced on next use)."""
        if score_threshold is not None and self.graph_score_threshold is not None:
            set_score_threshold(self.model, score_threshold)
            self.graph_score_threshold = float(score_threshold)
            self._functions.clear()

    def function_for(self, batch_size):
        """The traced function that runs a batch of ``batch_size`` images (traced on first use).

        Args:
            batch_size (int): B of the image batch.

        Returns:
            tf.types.experimental.GenericFunction: call with (image, camera_parameters).
        """
        import tensorflow as tf

        key = int(batch_size) if self.fixed_batch else None
        if key not in self._functions:
            size = self.input_size
            signature = [
                tf.TensorSpec((key, size, size, 3), tf.float32, name="image"),
                tf.TensorSpec((key, 6), tf.float32, name="camera_parameters"),
            ]

            def call(image, camera_parameters):
                return call_prediction_model(self.model, image, camera_parameters)

            function = tf.function(call, input_signature=signature, autograph=False)
            # TensorFlow counts traces of every predictor's function together and warns of
            # "excessive retracing"; each of these is one deliberate trace per batch size.
            logger = tf.get_logger()
            level = logger.level
            logger.setLevel("ERROR")
            try:
                function.get_concrete_function()
            finally:
                logger.setLevel(level)
            self._functions[key] = function
        return self._functions[key]

    def _run(self, image, camera_parameters):
        outputs = self.function_for(image.shape[0])(image, camera_parameters)
        return {name: value.numpy() for name, value in outputs.items()}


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


def call_prediction_model(model, image, camera_parameters):
    """Calls a Keras prediction model and names its outputs, whatever structure it returns.

    Args:
        model (keras.Model): prediction model with inputs ``image`` and ``camera_parameters``.
        image (Tensor): (B, S, S, 3).
        camera_parameters (Tensor): (B, 6).

    Returns:
        dict[str, Tensor]: keyed by ``OUTPUT_NAMES``.
    """
    input_names = [tensor.name.split(":")[0] for tensor in model.inputs]
    by_name = {"image": image, "camera_parameters": camera_parameters}
    ordered = [by_name[name] if name in by_name else (image, camera_parameters)[index]
               for index, name in enumerate(input_names)]
    outputs = model(ordered, training=False)
    if not isinstance(outputs, dict):
        outputs = dict(zip(OUTPUT_NAMES, outputs))
    # The vanilla EfficientDet (pose_heads=False) has no rotations and translations.
    return {name: outputs[name] for name in OUTPUT_NAMES if name in outputs}


class SavedModelPredictor(Predictor):
    """The ``serving_default`` signature of a SavedModel, run by TensorFlow without Keras."""

    backend = "saved_model"

    def __init__(self, path):
        import tensorflow as tf

        self._tf = tf
        loaded = tf.saved_model.load(os.fspath(path))
        if "serving_default" not in loaded.signatures:
            raise ModelLoadError(f"{path}: SavedModel has no 'serving_default' signature")
        self._loaded = loaded  # the signature needs its owner alive
        self._signature = loaded.signatures["serving_default"]
        specs = self._signature.structured_input_signature[1]
        missing = [name for name in INPUT_NAMES if name not in specs]
        if missing:
            raise ModelLoadError(f"{path}: serving signature lacks input(s) {missing} (has {sorted(specs)})")
        super().__init__(path, specs["image"].shape[1])
        recorded = getattr(loaded, EXPORT_THRESHOLD_KEY, None)
        if recorded:
            self.graph_score_threshold = float(recorded[0].numpy())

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
        options = onnxruntime.SessionOptions()
        if threads:
            options.intra_op_num_threads = int(threads)
            # Sequential execution runs one node at a time on the intra-op pool, so the process
            # uses ``threads`` cores, as TensorFlow's and OpenVINO's settings do.
            options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
            options.inter_op_num_threads = 1
        self._session = onnxruntime.InferenceSession(os.fspath(path), options, providers=["CPUExecutionProvider"])
        inputs = {node.name: node for node in self._session.get_inputs()}
        missing = [name for name in INPUT_NAMES if name not in inputs]
        if missing:
            raise ModelLoadError(f"{path}: ONNX model lacks input(s) {missing} (has {sorted(inputs)})")
        self._output_names = [node.name for node in self._session.get_outputs()]
        self._batch = inputs["image"].shape[0] if isinstance(inputs["image"].shape[0], int) else None
        super().__init__(path, inputs["image"].shape[1])
        recorded = self._session.get_modelmeta().custom_metadata_map.get(EXPORT_THRESHOLD_KEY)
        if recorded is not None:
            self.graph_score_threshold = float(recorded)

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
            export recorded (:func:`recorded_openvino_precision`).
    """

    backend = "openvino"

    def __init__(self, path, threads=None, precision=None):
        try:
            import openvino
        except ImportError as error:
            raise ModelLoadError(f"{path}: needs openvino (pip install '.[deploy]')") from error
        core = openvino.Core()
        model = core.read_model(os.fspath(path))
        config = {"INFERENCE_PRECISION_HINT": precision or recorded_openvino_precision(model),
                  "PERFORMANCE_HINT": "LATENCY"}
        if threads:
            config["INFERENCE_NUM_THREADS"] = int(threads)
        self._attach(core.compile_model(model, "CPU", config), path)
        key = list(OPENVINO_THRESHOLD_RT_INFO)
        if model.has_rt_info(key):
            self.graph_score_threshold = float(model.get_rt_info(key).astype(str))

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
        import tensorflow as tf

        self._threads = int(threads) if threads else None
        self._interpreter = tf.lite.Interpreter(model_path=os.fspath(path), num_threads=self._threads)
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
        self.graph_score_threshold = tflite_recorded_threshold(path)

    def _run(self, image, camera_parameters):
        if image.shape[0] != self._batch:
            self._interpreter.resize_tensor_input(self._runner.get_input_details()["image"]["index"], image.shape)
            self._batch = image.shape[0]
        return self._runner(image=image, camera_parameters=camera_parameters)

    def thread_settings(self):
        """The interpreter's thread count (the interpreter cannot be asked; -1 is its own choice)
        and TensorFlow's pools, which run the Flex (TensorFlow) ops of the graph."""
        return {"tflite_num_threads": self._threads if self._threads else -1, **tensorflow_thread_settings()}


def tflite_recorded_threshold(path):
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


def load_keras_model(path, phi=None, num_classes=None, input_size=None, score_threshold=None, pose_heads=True):
    """The Keras prediction model from a ``.keras`` file or a weights file.

    A ``.keras`` prediction model is loaded as it is. A weights file (``.weights.h5``, as train.py
    writes) or a ``.keras`` training model is loaded into a prediction model rebuilt with
    ``model.build_EfficientPose(phi, num_classes, input_size=..., weights=path)``; φ, the class
    count and the input size default to the ``training_info.json`` beside the file.

    Args:
        path (str): ``.keras`` model or ``.weights.h5``.
        phi (int | None): φ of a weights file.
        num_classes (int | None): class count of a weights file.
        input_size (int | None): input side of a weights file (default: training_info, else φ's).
        score_threshold (float | None): the FilterDetections threshold (default: the model's, or
            the training run's for weights files).
        pose_heads (bool): False for a vanilla EfficientDet weights file.

    Returns:
        keras.Model: the prediction model.
    """
    import keras

    import layers  # noqa: F401  (registers the custom layers for deserialisation)

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"weights not found: {path}")
    if path.lower().endswith(".keras"):
        import zipfile

        if not zipfile.is_zipfile(path):
            raise ModelLoadError(f"{path}: not a Keras archive (a .keras file is a zip; this one is truncated or corrupt)")
        try:
            loaded = keras.saving.load_model(path, safe_mode=True, compile=False)
        except (ValueError, OSError, TypeError) as error:
            raise ModelLoadError(f"{path}: cannot load Keras model ({error})") from error
        if _is_prediction_model(loaded):
            if score_threshold is not None:
                set_score_threshold(loaded, score_threshold)
            return loaded
    import convert_weights

    original = path.lower().endswith(".h5") and convert_weights.is_original_weights_file(path)
    config = None if original else read_run_config(path)
    if original:
        phi, num_classes = _original_file_settings(path, phi, num_classes)
    if config is not None:
        try:
            config.cross_check(phi=phi, num_classes=num_classes, input_size=input_size)
        except run_config.RunConfigError as error:
            raise ModelLoadError(str(error)) from error
        phi = config.phi if phi is None else phi
        num_classes = config.num_classes if num_classes is None else num_classes
        input_size = config.input_size if input_size is None else input_size
        score_threshold = config.score_threshold if score_threshold is None else score_threshold
    if phi is None or num_classes is None:
        raise ModelLoadError(
            f"{path}: a weights file needs --phi and --num-classes (no {run_config.FILENAME} beside it)"
        )
    if score_threshold is None:
        score_threshold = run_config.DEFAULT_SCORE_THRESHOLD
    import model as model_lib

    try:
        _, prediction_model = model_lib.build_EfficientPose(
            int(phi), int(num_classes), input_size=input_size, score_threshold=float(score_threshold),
            pose_heads=pose_heads, weights=path, strict_weights=True,
            original_bifpn_outputs=original or bool(config is not None and config.original_bifpn_outputs),
        )
    except (model_lib.WeightsUnavailableError, ValueError, OSError) as error:
        raise ModelLoadError(f"cannot load {path} as φ={phi} with {num_classes} classes: {error}") from error
    return prediction_model


def _original_file_settings(path, phi, num_classes):
    """φ and class count for an original file: the command line's, else what its shapes say."""
    import convert_weights

    try:
        original = convert_weights.read_original_weights(path)
    except convert_weights.WeightsFormatError as error:
        raise ModelLoadError(str(error)) from error
    file_classes, _ = original.class_count_and_width()
    phis = original.phis()
    phi = phi if phi is not None else (phis[0] if phis else None)
    num_classes = num_classes if num_classes is not None else file_classes
    print(f"{path}: the original EfficientPose's weights ({original.describe()}); converting them in memory "
          "with its conventions (convert_weights.py writes them in this project's format)")  # fmt: skip
    return phi, num_classes


def _is_prediction_model(loaded):
    names = set(getattr(loaded, "output_names", None) or [])
    outputs = loaded.output if isinstance(getattr(loaded, "output", None), dict) else {}
    return set(DETECTION_OUTPUT_NAMES) <= (names | set(outputs))


def _filter_layer(prediction_model):
    from layers import FilterDetections

    found = [layer for layer in prediction_model.layers if isinstance(layer, FilterDetections)]
    if len(found) != 1:
        raise ModelLoadError(f"expected one FilterDetections layer in the prediction model, found {len(found)}")
    return found[0]


def _has_filter_layer(prediction_model):
    from layers import FilterDetections

    return any(isinstance(layer, FilterDetections) for layer in prediction_model.layers)


def get_score_threshold(prediction_model):
    """The FilterDetections score threshold of a Keras prediction model."""
    return float(_filter_layer(prediction_model).score_threshold)


def set_score_threshold(prediction_model, score_threshold):
    """Changes the FilterDetections score threshold of a Keras prediction model in place.

    The layer reads the attribute when traced, so predictors created afterwards use it.

    Args:
        prediction_model (keras.Model): model containing one ``FilterDetections`` layer.
        score_threshold (float): new threshold.
    """
    _filter_layer(prediction_model).score_threshold = float(score_threshold)


def read_run_config(model_path):
    """The model's :class:`run_config.RunConfig` (its ``training_info.json``), or None without one.

    Args:
        model_path (str | os.PathLike): weights file, exported model or SavedModel directory.

    Raises:
        ModelLoadError: the file exists but is not a valid run configuration (file and key named).
    """
    try:
        return run_config.read_for_model(model_path)
    except run_config.RunConfigError as error:
        raise ModelLoadError(str(error)) from error


def copy_training_info(weights_path, output, **changes):
    """Writes a model's run configuration next to (or into) its export, unless one is there.

    The copy is in the current format (an older file is upgraded), with ``changes`` applied (e.g.
    the export's ``precision``).

    Args:
        weights_path (str): the source model.
        output (str): the exported file or SavedModel directory.
        **changes: :class:`run_config.RunConfig` fields to change in the copy.

    Returns:
        str | None: the written file, or None when there was nothing to copy or one exists.
    """
    config = read_run_config(weights_path)
    if config is None:
        return None
    output = os.path.abspath(os.fspath(output))
    folder = output if os.path.isdir(output) else os.path.dirname(output)
    target = os.path.join(folder, run_config.FILENAME)
    if os.path.exists(target):
        return None
    return config.replace(**changes).write(target)


def load_predictor(path, backend=None, threads=None, phi=None, num_classes=None, input_size=None,
                   score_threshold=None, openvino_precision=None):
    """Opens any supported model file behind the common :class:`Predictor` interface.

    Args:
        path (str | os.PathLike): model file or SavedModel directory.
        backend (str | None): force a backend; default from the file (``backend_for_path``).
        threads (int | None): CPU threads for the runtime.
        phi, num_classes, input_size: for Keras weights files (see :func:`load_keras_model`).
        score_threshold (float | None): the detection score threshold, the same on every backend:
            Keras models take it into their NMS; an export keeps its own (lower) NMS threshold and
            the predictor drops what scores below this one. None: the ``training_info.json``
            beside the model, else the model's own. A threshold below an export's NMS threshold
            is refused (:class:`ModelLoadError`, naming the export's).
        openvino_precision (str | None): OpenVINO inference precision (default: the one the
            export recorded, else f32).

    Returns:
        Predictor: ready to ``predict``.
    """
    backend = backend or backend_for_path(path)
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose from {BACKENDS}")
    if backend in ("keras", "saved_model", "tflite"):
        configure_tensorflow_threads(threads)
    if backend == "keras":
        return KerasPredictor(load_keras_model(path, phi, num_classes, input_size, score_threshold), os.fspath(path))
    if backend == "saved_model":
        predictor = SavedModelPredictor(path)
    elif backend == "onnx":
        predictor = OnnxPredictor(path, threads)
    elif backend == "openvino":
        predictor = OpenVinoPredictor(path, threads, openvino_precision)
    else:
        predictor = TFLitePredictor(path, threads)
    if score_threshold is None:
        config = read_run_config(path)
        # The run's threshold, as its Keras weights use it; an export made with a higher NMS
        # threshold than the run's keeps its own.
        if config is not None:
            score_threshold = max(config.score_threshold, predictor.graph_score_threshold or 0.0)
    predictor.request_score_threshold(score_threshold)
    return predictor
