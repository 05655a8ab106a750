"""Exports a trained EfficientPose prediction model for deployment, and checks the export.

(About 600 lines: four formats, each with the conversion details its runtime needs; int8
quantisation lives in ``quantization.py``.)

Formats (``--format``):

- ``saved_model``: a TensorFlow SavedModel with a ``serving_default`` signature; inputs ``image``
  (B, S, S, 3) float32 in [0, 255] and ``camera_parameters`` (B, 6), outputs ``boxes``,
  ``scores``, ``labels``, ``rotations`` and ``translations``. The batch size is free.
- ``tflite``: TFLite flatbuffer with the same signature (batch 1). NMS stays in the graph; the
  converter is allowed TensorFlow ops (``SELECT_TF_OPS``) for what TFLite lacks.
- ``onnx``: ONNX (opset 17, batch 1) through tf2onnx, with NMS in the graph. The concrete function
  is frozen first (``convert_variables_to_constants_v2`` then ``tf2onnx.convert.from_graph_def``):
  converting the Keras model or the unfrozen function turns the constants of EfficientNet's
  in-graph Normalization layer into required graph inputs (seen with TF 2.21 + tf2onnx 1.17).
- ``openvino``: OpenVINO IR (``.xml`` + ``.bin``, batch 1), converted from the SavedModel.

``--precision f32|bf16|int8`` (quantization.FORMAT_PRECISIONS): bf16 and int8 are OpenVINO's. int8
is quantised by NNCF on ``--calibration-size`` images of the dataset subcommand's training split.

After exporting, the file is loaded back through ``runtime.load_predictor`` and compared with the
Keras model on the same inputs (``--no-verify`` skips it): the same kept detections (labels and
count), and boxes, scores, rotations and translations within ``PARITY_RTOL`` relative error. At
bf16 and int8 the detections must agree (quantization.detection_drift) and the drift is reported.

Example:
    python export.py --weights snapshots/phi_0_occlusion_best.keras --format onnx --output model.onnx
"""
import argparse
import os
import sys
import tempfile
import time

import cli

cli.quiet_logs()

import numpy as np

import geometry
import outputs
import quantization
import run_config
import runtime

FORMATS = ("saved_model", "tflite", "onnx", "openvino")
ONNX_OPSET = 17
# Parity tolerance of an export against Keras: relative to the largest magnitude of each output
# (so a near-zero component is not held to an impossible relative bound).
PARITY_RTOL = 1e-3
# Scores closer than this to the NMS threshold are not compared (float noise between runtimes is
# ~1e-6 here; a trained model's scores rarely fall in such a band).
SCORE_TIE_MARGIN = 1e-5
DEFAULT_EXTENSIONS = {"saved_model": "", "tflite": ".tflite", "onnx": ".onnx", "openvino": ".xml"}
# The NMS score threshold an export keeps by default (or the model's, when lower): low, so that
# every runtime can serve the thresholds users ask for (runtime.Predictor applies them), yet high
# enough that NMS does not process every candidate.
EXPORT_SCORE_THRESHOLD = 0.01


class ExportError(RuntimeError):
    """A converter is missing or failed, or the export does not match the Keras model."""


def serving_function(prediction_model, batch_size=None):
    """A ``tf.function`` with the serving signature: named inputs in, named outputs out.

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        batch_size (int | None): fixed batch size, or None for a free one.

    Returns:
        tf.types.experimental.GenericFunction: call with ``image``, ``camera_parameters``.
    """
    import tensorflow as tf

    size = int(prediction_model.inputs[0].shape[1])
    signature = [
        tf.TensorSpec((batch_size, size, size, 3), tf.float32, name="image"),
        tf.TensorSpec((batch_size, 6), tf.float32, name="camera_parameters"),
    ]

    def serve(image, camera_parameters):
        outputs = runtime.call_prediction_model(prediction_model, image, camera_parameters)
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
    import keras

    import model as model_lib

    # Batch norms folded into the convolutions: the same outputs, 13-18% faster on a CPU (model.fold_batch_normalization).
    prediction_model = model_lib.fold_batch_normalization(prediction_model)
    archive = keras.export.ExportArchive()
    archive.track(prediction_model)
    threshold = keras.Variable(runtime.get_score_threshold(prediction_model), trainable=False,
                               name=runtime.EXPORT_THRESHOLD_KEY)  # fmt: skip
    archive.add_variable_collection(runtime.EXPORT_THRESHOLD_KEY, [threshold])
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
    import tensorflow as tf
    from tensorflow.python.framework.convert_to_constants import (
        convert_variables_to_constants_v2,
    )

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
    tf2onnx = _require("tf2onnx", "onnx")
    with _batch_one_saved_model(prediction_model, saved_model) as source:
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
    onnx = _require("onnx")
    proto = onnx.load(output)
    onnx.helper.set_model_props(proto, {runtime.EXPORT_THRESHOLD_KEY: repr(runtime.get_score_threshold(prediction_model))})
    onnx.save(proto, output)
    return output


def export_tflite(prediction_model, output, saved_model=None):
    """Writes a TFLite model (batch 1) with a ``serving_default`` signature, NMS in the graph.

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        output (str): the ``.tflite`` file.
        saved_model (str | None): a batch-1 SavedModel of the same model to convert.

    Returns:
        str: ``output``.
    """
    import tensorflow as tf

    with _batch_one_saved_model(prediction_model, saved_model) as source:
        converter = tf.lite.TFLiteConverter.from_saved_model(source, signature_keys=["serving_default"])
        # TensorFlow ops (Flex) for anything without a TFLite builtin.
        converter.target_spec.supported_ops = [tf.lite.OpsSet.TFLITE_BUILTINS, tf.lite.OpsSet.SELECT_TF_OPS]
        flatbuffer = converter.convert()
    with open(output, "wb") as file:
        file.write(_with_tflite_threshold(flatbuffer, runtime.get_score_threshold(prediction_model)))
    return output


def _with_tflite_threshold(flatbuffer, score_threshold):
    """The flatbuffer with the NMS score threshold in its metadata (``runtime.tflite_recorded_threshold``)."""
    from tensorflow.lite.python import schema_py_generated as schema
    from tensorflow.lite.tools import flatbuffer_utils

    model = flatbuffer_utils.convert_bytearray_to_object(bytearray(flatbuffer))
    buffer = schema.BufferT()
    buffer.data = np.frombuffer(repr(float(score_threshold)).encode(), np.uint8)
    model.buffers.append(buffer)
    entry = schema.MetadataT()
    entry.name, entry.buffer = runtime.EXPORT_THRESHOLD_KEY, len(model.buffers) - 1
    model.metadata = [*(model.metadata or []), entry]
    return bytes(flatbuffer_utils.convert_object_to_bytearray(model))


def export_openvino(prediction_model, output, saved_model=None, precision="f32", calibration=None,
                    accuracy_control=None):
    """Writes an OpenVINO IR (``output`` .xml plus its .bin, batch 1), converted from a SavedModel.

    OpenVINO reads the SavedModel's functional While loop (the padded NMS) directly; from the
    ONNX export it fails on the Loop node (openvino 2026.4: "loop body graph canonical inputs
    size does not match"), so the SavedModel is the source.

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        output (str): the ``.xml`` file.
        saved_model (str | None): a batch-1 SavedModel of the same model to convert.
        precision (str): ``f32``; ``bf16`` (recorded as the IR's inference precision); ``int8``
            (quantised with NNCF, ``quantization.quantize_openvino``).
        calibration (Sequence[dict] | None): int8 calibration inputs (``quantization.calibration_inputs``).
        accuracy_control (dict | None): int8 only: ``validation``, ``validation_fn`` and ``max_drop`` of
            ``quantization.quantize_openvino_accuracy_aware`` (NNCF's accuracy-aware quantisation);
            None quantises with the default float scopes alone.

    Returns:
        str: ``output``.
    """
    openvino = _require("openvino")
    with _batch_one_saved_model(prediction_model, saved_model) as source:
        converted = openvino.convert_model(source)
        _make_top_k_unstable(converted)
        if precision == "int8" and accuracy_control:
            converted = quantization.quantize_openvino_accuracy_aware(converted, calibration, **accuracy_control)
        elif precision == "int8":
            converted = quantization.quantize_openvino(converted, calibration)
        else:
            quantization.set_inference_precision(converted, precision)
        converted.set_rt_info(repr(runtime.get_score_threshold(prediction_model)), list(runtime.OPENVINO_THRESHOLD_RT_INFO))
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


class _batch_one_saved_model:
    """The given batch-1 SavedModel, or a temporary one exported from the Keras model."""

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


EXPORTERS = {
    "saved_model": export_saved_model,
    "tflite": export_tflite,
    "onnx": export_onnx,
    "openvino": export_openvino,
}


def _require(*modules):
    """Imports the converter packages, with an install hint instead of a bare ImportError."""
    import importlib

    loaded = []
    for name in modules:
        try:
            loaded.append(importlib.import_module(name))
        except ImportError as error:
            raise ExportError(f"exporting needs the '{name}' package: pip install -e '.[deploy]'") from error
    return loaded[0]


def is_previous_export(path, export_format):
    """True when ``path`` is an export of ``export_format`` (which a rerun may replace).

    Args:
        path (str): an existing file or folder.
        export_format (str): one of ``FORMATS``.

    Returns:
        bool: a SavedModel folder (``saved_model.pb`` and nothing foreign beside it), or a file with
        the format's extension and signature (TFLite ``TFL3``, an OpenVINO ``<net`` XML, an ONNX
        protobuf starting with its ``ir_version`` field).
    """
    if export_format == "saved_model":
        if not os.path.isdir(path) or not os.path.isfile(os.path.join(path, "saved_model.pb")):
            return False
        known = {"saved_model.pb", "variables", "assets", "fingerprint.pb", "keras_metadata.pb",
                 run_config.FILENAME}
        return set(os.listdir(path)) <= known
    if not os.path.isfile(path) or not path.endswith(DEFAULT_EXTENSIONS[export_format]):
        return False
    with open(path, "rb") as file:
        head = file.read(512)
    if export_format == "tflite":
        return head[4:8] == b"TFL3"
    if export_format == "openvino":
        return head.lstrip().startswith(b"<?xml") and b"<net" in head
    return head[:1] == b"\x08"


def resolve_output(output, export_format, weights=None):
    """The file or folder to write: ``output``, or a file inside it when it is an existing folder.

    ``--output DIR`` works for every format: a file format writes ``DIR/<weights stem><ext>`` (or
    ``DIR/model<ext>``) when ``DIR`` is an existing folder that is not a SavedModel, ends with a
    path separator, or lacks the format's extension (OpenVINO itself refuses an ``.xml`` path
    without it, with "Path for xml file doesn't contains file name with 'xml' extension").

    Args:
        output (str): the ``--output`` argument.
        export_format (str): one of ``FORMATS``.
        weights (str | None): the source model, for the file name.

    Returns:
        str: the path.
    """
    output = os.fspath(output)
    into_folder = output.endswith(os.sep) or (os.path.isdir(output) and not is_previous_export(output, "saved_model"))
    into_folder |= not os.path.isfile(output) and not output.lower().endswith(DEFAULT_EXTENSIONS[export_format])
    if export_format == "saved_model" or not into_folder:
        return output
    stem = os.path.basename(_default_output(weights, export_format)) if weights else "model" + DEFAULT_EXTENSIONS[export_format]
    return os.path.join(output, stem)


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
        precision (str): one of ``quantization.FORMAT_PRECISIONS[export_format]``.
        calibration (Sequence[dict] | None): int8 calibration inputs.
        accuracy_control (dict | None): int8 accuracy-aware quantisation (see :func:`export_openvino`).

    Returns:
        str: the written path.

    Raises:
        outputs.OutputError: ``output`` exists and is not a previous export of this format.
        quantization.QuantizationError: the format does not take ``precision``.
    """
    if export_format not in EXPORTERS:
        raise ValueError(f"unknown export format {export_format!r}; choose from {FORMATS}")
    quantization.check_precision(export_format, precision)
    options = {"precision": precision, "calibration": calibration, "accuracy_control": accuracy_control}
    options = options if export_format == "openvino" else {}
    with outputs.atomic_output(output, lambda path: is_previous_export(path, export_format), overwrite) as staged:
        if export_format == "saved_model":
            export_saved_model(prediction_model, staged)
        else:
            EXPORTERS[export_format](prediction_model, staged, saved_model=saved_model, **options)
    return os.fspath(output)


def parity_inputs(input_size, seed=0, image=None):
    """Inputs for the parity check: a given preprocessed image, or a reproducible random one.

    Args:
        input_size (int): S.
        seed (int): seed of the random image.
        image (np.ndarray | None): (S, S, 3) float32 preprocessed image to use instead.

    Returns:
        tuple: image (1, S, S, 3) float32, camera_parameters (1, 6) float32 (Linemod camera,
        translation scale 1000, image scale S / 640).
    """
    if image is None:
        image = np.random.default_rng(seed).uniform(0.0, 255.0, (input_size, input_size, 3))
    from generators.common import camera_parameters_vector

    image_scale = input_size / geometry.LINEMOD_IMAGE_SIZE[0]
    camera = camera_parameters_vector(geometry.LINEMOD_CAMERA_MATRIX, image_scale, geometry.DEFAULT_TRANSLATION_SCALE)[None]
    return np.asarray(image, np.float32)[None], camera


def compare_outputs(reference, candidate, rtol=PARITY_RTOL, score_threshold=None, margin=SCORE_TIE_MARGIN):
    """Compares two prediction outputs: the same kept detections, geometry within ``rtol``.

    Two kept detections whose scores tie within float noise may come out in either order, so each
    reference detection is matched to the export's detection of the same label with the closest
    box. With ``score_threshold``, detections scoring within ``margin`` above it are left out on
    both sides: float noise between runtimes may put them on either side of the threshold.

    Args:
        reference (dict[str, np.ndarray]): Keras outputs.
        candidate (dict[str, np.ndarray]): the export's outputs.
        rtol (float): error allowed relative to the largest magnitude of each output.
        score_threshold (float | None): the NMS threshold both were run with.
        margin (float): score band above the threshold that is not compared.

    Returns:
        dict: ``detections`` (kept count), ``max_relative_error`` per output.

    Raises:
        ExportError: a different number of kept detections, different labels, or an error above
            ``rtol``.
    """
    kept_reference = reference["labels"][0] >= 0
    kept_candidate = candidate["labels"][0] >= 0
    if score_threshold is not None:
        kept_reference &= reference["scores"][0] >= score_threshold + margin
        kept_candidate &= candidate["scores"][0] >= score_threshold + margin
    if kept_reference.sum() != kept_candidate.sum():
        raise ExportError(f"parity: Keras keeps {kept_reference.sum()} detections, the export {kept_candidate.sum()}")
    order = _match_detections(reference, candidate, kept_reference, kept_candidate)
    errors = {}
    for name in ("boxes", "scores", "rotations", "translations"):
        expected = reference[name][0][kept_reference]
        actual = candidate[name][0][kept_candidate][order]
        scale = max(float(np.abs(expected).max(initial=0.0)), 1e-6)
        errors[name] = float(np.abs(actual - expected).max(initial=0.0)) / scale
        if errors[name] > rtol:
            raise ExportError(f"parity: {name} differ by {errors[name]:.3g} relative (limit {rtol})")
    return {"detections": int(kept_reference.sum()), "max_relative_error": errors}


def _match_detections(reference, candidate, kept_reference, kept_candidate):
    """Index into the candidate's kept detections for each reference detection."""
    reference_labels = reference["labels"][0][kept_reference]
    candidate_labels = candidate["labels"][0][kept_candidate]
    reference_boxes = reference["boxes"][0][kept_reference]
    candidate_boxes = candidate["boxes"][0][kept_candidate]
    order = []
    free = np.ones(len(candidate_labels), bool)
    for label, box in zip(reference_labels, reference_boxes):
        distance = np.abs(candidate_boxes - box).sum(axis=1)
        distance[(candidate_labels != label) | ~free] = np.inf
        best = int(np.argmin(distance)) if len(distance) else -1
        if best < 0 or not np.isfinite(distance[best]):
            raise ExportError(f"parity: Keras detection of label {label} at {box.round(1)} has no match in the export")
        free[best] = False
        order.append(best)
    return np.asarray(order, dtype=np.int64)


def verify(prediction_model, path, export_format, threads=None, image=None, precision="f32", camera=None):
    """Loads an export back and compares it with the Keras model on the same inputs.

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        path (str): the export.
        export_format (str): its format.
        threads (int | None): runtime threads.
        image (np.ndarray | None): (S, S, 3) preprocessed image; a random one by default.
        precision (str): below f32 the detections must agree, the drift is reported (``quantization.detection_drift``).
        camera (np.ndarray | None): (6,) camera parameters of ``image`` (default: Linemod's).

    Returns:
        dict: see :func:`compare_outputs` (and ``max_absolute_error`` below f32).
    """
    keras_predictor = runtime.KerasPredictor(prediction_model)
    threshold = runtime.get_score_threshold(prediction_model)
    # At the graph's own threshold: every detection the export can give is compared.
    exported = runtime.load_predictor(path, backend=export_format, threads=threads, score_threshold=threshold)
    image, default_camera = parity_inputs(keras_predictor.input_size, image=image)
    camera = default_camera if camera is None else np.asarray(camera, np.float32).reshape(1, 6)
    reference, candidate = keras_predictor.predict(image, camera), exported.predict(image, camera)
    if precision != "f32":
        try:
            return quantization.detection_drift(reference, candidate, score_threshold=threshold)
        except quantization.QuantizationError as error:
            raise ExportError(str(error)) from error
    return compare_outputs(reference, candidate, score_threshold=threshold)


def _parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    parser.add_argument("--weights", required=True,
                        help="Keras model (.keras) or weights (.weights.h5, with --phi and --num-classes)")
    parser.add_argument("--format", required=True, choices=FORMATS, dest="export_format",
                        help="saved_model: a TensorFlow SavedModel folder (free batch); tflite, onnx, openvino: one "
                             "batch-1 file (OpenVINO: .xml with its .bin), NMS in the graph")
    parser.add_argument("--output",
                        help="file or folder to write; an existing folder receives the file inside it for the "
                             "file formats (default: beside the weights)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing --output that is not a previous export of this format "
                             "(without it such an output is refused and left untouched)")
    parser.add_argument("--phi", type=int, choices=range(8), metavar="{0..7}",
                        help="φ, for weights files without training_info.json")
    parser.add_argument("--num-classes", type=int, help="number of classes, for weights files")
    parser.add_argument("--input-size", type=int, help="input side S, for weights files (default: φ's)")
    parser.add_argument("--score-threshold", type=float,
                        help="the lowest score threshold the export can serve: the threshold of its NMS (default: "
                             f"{EXPORT_SCORE_THRESHOLD}, or the model's when lower). Evaluate and inference apply "
                             "their own --score-threshold (default: the training run's) on top of it, as on Keras")
    parser.add_argument("--no-verify", action="store_true", help="skip the parity check against Keras")
    parser.add_argument("--verify-image", help="image for the parity check (default: reproducible noise)")
    parser.add_argument("--threads", type=int, help="CPU threads for the parity check")
    parser.add_argument("--precision", choices=quantization.PRECISIONS, default="f32",
                        help="f32 (default, every format); openvino only: bf16 (f32 weights, bf16 recorded as the "
                             "inference precision) or int8 (NNCF post-training quantisation on a dataset "
                             "subcommand's training images; the README's int8 section says what stays in float)")
    parser.add_argument("--calibration-size", type=int, default=quantization.DEFAULT_CALIBRATION_SIZE,
                        help="int8: calibration images, spread evenly over the training split (default: "
                             f"{quantization.DEFAULT_CALIBRATION_SIZE}, or all when fewer)")
    parser.add_argument("--max-accuracy-drop", type=float, metavar="POINTS",
                        help="int8: NNCF's accuracy-aware quantisation; quantisers go back to float, those that "
                             "change the outputs most first, until the ADD(-S) of --validation-size training images "
                             "is at most POINTS below f32's (e.g. 2). Default: plain quantisation with the README's "
                             "float scopes")
    parser.add_argument("--validation-size", type=int, default=quantization.DEFAULT_VALIDATION_SIZE,
                        help="--max-accuracy-drop: training images, spread evenly, that score each candidate "
                             "(default: %(default)s)")
    import generators

    # Only int8 reads a dataset (its calibration images), so the subcommand is optional here.
    generators.add_dataset_subparsers(parser).required = False
    return parser.parse_args(argv)


def _default_output(weights, export_format):
    stem = os.fspath(weights)
    for suffix in (".weights.h5", ".keras", ".h5"):
        if stem.endswith(suffix):
            stem = stem[: -len(suffix)]
            break
    return stem + ("_saved_model" if export_format == "saved_model" else "") + DEFAULT_EXTENSIONS[export_format]


def _write_converted_info(weights, output, prediction_model, score_threshold, precision=None):
    """The ``training_info.json`` of an export made straight from one of the original's ``.h5`` files."""
    import convert_weights

    if not convert_weights.is_original_weights_file(weights):
        return None
    original = convert_weights.read_original_weights(weights)
    num_classes, _ = original.class_count_and_width()
    phi = original.phis()[0]
    config = convert_weights.converted_training_info(phi, num_classes, int(prediction_model.inputs[0].shape[1]),
                                                     source=os.path.abspath(weights))  # fmt: skip
    folder = output if os.path.isdir(output) else os.path.dirname(os.path.abspath(output))
    target = os.path.join(folder, run_config.FILENAME)
    if os.path.exists(target):
        return None
    return config.replace(score_threshold=float(score_threshold), precision=precision).write(target)


def _verify_image(path, prediction_model):
    """The preprocessed ``--verify-image``, or None for the default noise image."""
    if path is None:
        return None
    import cv2

    from generators.common import preprocess_image

    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise SystemExit(f"--verify-image {path}: unreadable image")
    return preprocess_image(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), int(prediction_model.inputs[0].shape[1]))[0]


def main(argv=None):
    """Command-line entry point; returns 0 on success (parity included unless ``--no-verify``)."""
    args = _parse_args(argv)
    problem = quantization.arguments_problem(args.export_format, args.precision, args.dataset_type,
                                             args.calibration_size, args.max_accuracy_drop, args.validation_size)  # fmt: skip
    if problem:
        raise SystemExit(problem)
    # Output and inputs are checked before the model is built: a refusal costs no time.
    output = resolve_output(args.output or _default_output(args.weights, args.export_format), args.export_format,
                            args.weights)
    try:
        outputs.check_output(output, lambda path: is_previous_export(path, args.export_format), args.overwrite)
    except outputs.OutputError as error:
        raise SystemExit(str(error)) from error
    if args.verify_image is not None and not os.path.isfile(args.verify_image):
        raise SystemExit(f"--verify-image {args.verify_image}: no such file")
    try:
        prediction_model = runtime.load_keras_model(
            args.weights, args.phi, args.num_classes, args.input_size, args.score_threshold
        )
    except (runtime.ModelLoadError, FileNotFoundError) as error:
        raise SystemExit(f"--weights: {error}") from error
    run_threshold = runtime.get_score_threshold(prediction_model)
    graph_threshold = (min(EXPORT_SCORE_THRESHOLD, run_threshold) if args.score_threshold is None
                       else args.score_threshold)  # fmt: skip
    runtime.set_score_threshold(prediction_model, graph_threshold)
    verify_image, verify_camera = _verify_image(args.verify_image, prediction_model), None
    size = int(prediction_model.inputs[0].shape[1])
    calibration = quantization.calibration_from_arguments(args, size) if args.precision == "int8" else None
    accuracy_control = (quantization.accuracy_control_from_arguments(args, size)
                        if args.max_accuracy_drop is not None else None)  # fmt: skip
    if calibration and verify_image is None:  # a real image with objects in view beats noise
        verify_image, verify_camera = calibration[0]["image"][0], calibration[0]["camera_parameters"][0]
    start = time.perf_counter()
    export(prediction_model, args.export_format, output, overwrite=args.overwrite, precision=args.precision,
           calibration=calibration, accuracy_control=accuracy_control)
    print(f"exported {args.export_format} ({args.precision}) to {output} in {time.perf_counter() - start:.1f} s")
    # The copy keeps the run's threshold as the default the predictors apply (never below the graph's).
    served = max(run_threshold, graph_threshold)
    copied = (runtime.copy_training_info(args.weights, output, precision=args.precision, score_threshold=served)
              or _write_converted_info(args.weights, output, prediction_model, served, args.precision))
    if copied:
        print(f"wrote the model's metadata to {copied}")
    if not args.no_verify:
        try:
            report = verify(prediction_model, output, args.export_format, args.threads, image=verify_image,
                            precision=args.precision, camera=verify_camera)
        except ExportError as error:
            print(f"export check FAILED: {error}", file=sys.stderr)
            return 1
        if report["detections"] == 0:
            print("export check could not compare: Keras and the export both find 0 detections on the check image "
                  "at this score threshold; pass --verify-image with an object in view", file=sys.stderr)  # fmt: skip
            return 0
        errors = ", ".join(f"{name} {value:.2g}" for name, value in report["max_relative_error"].items())
        bound = "" if args.precision == "f32" else f" (the {args.precision} drift, not bounded)"
        print(f"export check passed: {report['detections']} kept detections match Keras; max relative error{bound} "
              f"{errors}")
    return 0


if __name__ == "__main__":
    cli.run(main)
