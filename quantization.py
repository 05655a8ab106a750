"""Export precisions: post-training int8 quantisation of the OpenVINO IR (NNCF), and bf16 hints.

``export.py --precision f32|bf16|int8`` is the one spelling for every format;
:data:`FORMAT_PRECISIONS` says which format takes which:

- ``f32``: every format.
- ``bf16`` (OpenVINO): the f32 IR with OpenVINO's ``INFERENCE_PRECISION_HINT`` set to bf16 in its
  ``rt_info`` (``runtime_options``), which ``runtime.OpenVinoPredictor`` reads when it is not told a
  precision. CPUs without bf16 arithmetic (no AVX512-BF16 or AMX) run it in f32.
- ``int8`` (OpenVINO): the IR quantised by ``nncf.quantize`` on calibration images that go through
  the training preprocessing, the same network input the predictor gets. The float scopes of
  :data:`DEFAULT_FLOAT_SCOPES` stay in float (measured; see the README's int8 section).

SavedModel, TFLite and ONNX are refused anything but f32: TFLite and ONNX Runtime int8 were not as
good here (README).

Example:
    >>> inputs = calibration_inputs(reader, 300)  # doctest: +SKIP
    >>> quantized = quantize_openvino(openvino.Core().read_model("model.xml"), inputs)  # doctest: +SKIP
"""
import logging

import numpy as np

import runtime

PRECISIONS = ("f32", "bf16", "int8")
FORMAT_PRECISIONS = {
    "saved_model": ("f32",),
    "tflite": ("f32",),
    "onnx": ("f32",),
    "openvino": ("f32", "bf16", "int8"),
}
# Formats export.py quantises to int8 (benchmark.py asks).
INT8_FORMATS = tuple(name for name, precisions in FORMAT_PRECISIONS.items() if "int8" in precisions)
# The default: NNCF's own default subset size, enough for stable activation ranges.
DEFAULT_CALIBRATION_SIZE = 300
# Training images that score each candidate of the accuracy-aware quantisation (export.py
# --max-accuracy-drop): 30 per object for the demo's three, as its test split has.
DEFAULT_VALIDATION_SIZE = 90
# The Concat layers that gather each head's raw per-anchor output keep their Keras names through
# OpenVINO's conversion; its layout transformations rename the convolutions themselves
# ("Transpose_42048"), so the float scopes are found in the graph from these anchors.
RAW_OUTPUT_ANCHORS = {
    "rotation": "rotation_raw/concat",
    "translation": "translation_raw/concat",
    "classification": "class_net_logits/concat",
    "box": "regression/concat",
}
# What a float scope keeps out of int8 (:func:`float_node_names`).
FLOAT_SCOPES = {
    "decoding": "box and translation decoding and NMS: every node after the raw head outputs",
    "pose_heads": "the rotation and translation head convolutions (those writing the raw values) and the "
                  "element-wise refinement sums after them",
    "pose_subnets": "every node of the rotation and translation subnets (convolutions, GroupNorm)",
    "class_box_subnets": "every node of the class and box subnets",
    "depthwise": "every depthwise convolution (GroupConvolution), wherever it is",
}
# Kept in float by export.py --precision int8: every head subnet, so the EfficientNet backbone and
# the BiFPN run in int8. The most accurate fixed mix measured on make demo's model; with the pose
# subnets in int8 the t_z regression breaks first (the README's int8 section has the table).
DEFAULT_FLOAT_SCOPES = ("decoding", "pose_subnets", "class_box_subnets")
# Parity of a low-precision export against Keras: detections scoring within this band above the
# threshold are not required on the other side (int8 moves scores by ~1e-2, far above f32 noise).
LOW_PRECISION_SCORE_MARGIN = 0.05
# A low-precision detection matches a Keras one of the same label when their boxes overlap this much.
LOW_PRECISION_MIN_IOU = 0.5


class QuantizationError(RuntimeError):
    """A precision a format cannot take, NNCF missing, or unusable calibration data."""


def check_precision(export_format, precision):
    """Raises :class:`QuantizationError` unless ``export_format`` supports ``precision``.

    Args:
        export_format (str): one of ``export.FORMATS``.
        precision (str): one of :data:`PRECISIONS`.
    """
    supported = FORMAT_PRECISIONS.get(export_format, ())
    if precision not in supported:
        raise QuantizationError(
            f"--precision {precision}: --format {export_format} exports {', '.join(supported) or 'nothing'} only "
            f"(bf16 and int8 are OpenVINO's: --format openvino)"
        )


def arguments_problem(export_format, precision, dataset_type, calibration_size, max_accuracy_drop=None,
                      validation_size=None):
    """What is wrong with export.py's precision arguments, as its error message, or None.

    Args:
        export_format (str): ``--format``.
        precision (str): ``--precision``.
        dataset_type (str | None): the dataset subcommand, if any (int8's calibration images).
        calibration_size (int): ``--calibration-size``.
        max_accuracy_drop (float | None): ``--max-accuracy-drop``, ADD(-S) points.
        validation_size (int | None): ``--validation-size``.

    Returns:
        str | None: the message.
    """
    try:
        check_precision(export_format, precision)
    except QuantizationError as error:
        return str(error)
    if precision == "int8" and dataset_type is None:
        return ("--precision int8 needs a dataset subcommand for its calibration images, e.g. "
                "... --precision int8 occlusion PATH")
    if precision != "int8" and dataset_type is not None:
        return f"the {dataset_type} subcommand gives int8 its calibration images; --precision {precision} does not use it"
    if calibration_size < 1:
        return f"--calibration-size must be at least 1, got {calibration_size}"
    if max_accuracy_drop is not None:
        if precision != "int8":
            return f"--max-accuracy-drop is for --precision int8, not {precision}"
        if not 0.0 <= max_accuracy_drop <= 100.0:
            return f"--max-accuracy-drop is ADD(-S) points in [0, 100], got {max_accuracy_drop}"
        if validation_size is not None and validation_size < 1:
            return f"--validation-size must be at least 1, got {validation_size}"
    return None


# --------------------------------------------------------------------------- calibration


def network_inputs(reader, index):
    """One image of a dataset reader as the predictor gets it: the training preprocessing.

    Args:
        reader (generators.common.Generator): a dataset reader.
        index (int): image index.

    Returns:
        dict[str, np.ndarray]: ``image`` (1, S, S, 3) float32 and ``camera_parameters`` (1, 6).
    """
    from generators.common import camera_parameters_vector, preprocess_image

    image, image_scale = preprocess_image(reader.load_image(index), reader.input_size)
    camera = camera_parameters_vector(reader.load_camera_matrix(index), image_scale, reader.translation_scale)
    return {"image": image[None], "camera_parameters": camera[None]}


def calibration_indices(num_images, count):
    """``count`` image indices spread evenly over ``num_images`` (all of them when fewer).

    Evenly spread, not the first ``count``: a dataset's images are often in scene order.
    """
    if num_images < 1:
        raise QuantizationError("the calibration split has no images")
    count = min(int(count), num_images)
    return np.unique(np.linspace(0, num_images - 1, count).round().astype(int)).tolist()


def calibration_inputs(reader, count=DEFAULT_CALIBRATION_SIZE):
    """The calibration set: ``count`` images of ``reader`` through :func:`network_inputs`.

    Returns:
        list[dict[str, np.ndarray]]: one network input per image.
    """
    return [network_inputs(reader, index) for index in calibration_indices(reader.size(), count)]


def calibration_from_arguments(args, input_size):
    """The calibration inputs of a command line's dataset subcommand (its training split).

    Args:
        args (argparse.Namespace): with ``generators.add_dataset_subparsers``' fields and
            ``calibration_size``.
        input_size (int): the model's input side S.

    Returns:
        list[dict[str, np.ndarray]]: see :func:`calibration_inputs`.
    """
    import time

    reader = _training_reader(args, input_size)
    start = time.perf_counter()
    inputs = calibration_inputs(reader, args.calibration_size)
    print(f"int8: {len(inputs)} calibration images of {reader.size()} ({args.dataset_type} training split) "
          f"prepared in {time.perf_counter() - start:.1f} s")
    return inputs


def _training_reader(args, input_size):
    """The dataset subcommand's training split as the predictor sees it: no augmentation, in order."""
    import generators

    return generators.create_generator(args, train=True, input_size=input_size, six_dof_augmentation=False,
                                       color_augmentation=False, shuffle=False)  # fmt: skip


def accuracy_control_from_arguments(args, input_size):
    """The accuracy-aware quantisation of a command line (``--max-accuracy-drop``, ``--validation-size``).

    The candidates are scored on training images, not on the test split the result is reported on.

    Returns:
        dict: ``validation``, ``validation_fn`` and ``max_drop`` for :func:`quantize_openvino_accuracy_aware`.
    """
    reader = _training_reader(args, input_size)
    validation = validation_items(reader, args.validation_size)
    print(f"int8: accuracy-aware, at most {args.max_accuracy_drop:g} ADD(-S) points lost on {len(validation)} "
          f"{args.dataset_type} training images")
    return {"validation": validation, "validation_fn": add_s_validation(reader, input_size, reader.translation_scale),
            "max_drop": args.max_accuracy_drop / 100.0}


# --------------------------------------------------------------------------- OpenVINO


def _require_nncf():
    try:
        import nncf
    except ImportError as error:
        raise QuantizationError("int8 needs the 'nncf' package: pip install -e '.[deploy]'") from error
    return nncf


CONVOLUTION_TYPES = ("Convolution", "GroupConvolution")


def _anchor(openvino_model, head):
    suffix = "/" + RAW_OUTPUT_ANCHORS[head]
    for operation in openvino_model.get_ops():
        if operation.get_friendly_name().endswith(suffix):
            return operation
    raise QuantizationError(f"the OpenVINO model has no node named *{suffix} (the {head} head's raw outputs); "
                            "is it an EfficientPose export?")


def _walk(start, step, through=lambda node: True):
    """Nodes reachable from ``start`` by ``step`` (a node's neighbours), entering only ``through`` nodes."""
    seen, stack = {}, [start]
    while stack:
        node = stack.pop()
        name = node.get_friendly_name()
        if name in seen:
            continue
        seen[name] = node
        if node is start or through(node):
            stack.extend(step(node))
    return seen


def _inputs(node):
    return [value.get_node() for value in node.input_values()]


def _consumers(node):
    return [target.get_node() for output in node.outputs() for target in output.get_target_inputs()]


def _head_convolutions(anchor):
    """The convolutions writing a head's raw values, and the conv-free path from them to ``anchor``.

    The separable head convolution is a pointwise Convolution after a GroupConvolution; the
    refinement adds its output to the previous estimate, so the walk back from the Concat passes
    Add, Reshape and bias nodes and stops at the first convolution of each path.
    """
    path = _walk(anchor, _inputs, through=lambda node: node.get_type_name() not in CONVOLUTION_TYPES)
    heads = {name: node for name, node in path.items() if node.get_type_name() == "Convolution"}
    for node in list(heads.values()):
        heads.update({depthwise.get_friendly_name(): depthwise for depthwise in _inputs(node)
                      if depthwise.get_type_name() == "GroupConvolution"})  # fmt: skip
    return {**path, **heads}


def _private_nodes(openvino_model, heads):
    """The nodes that feed only ``heads`` (their subnets), not the other heads (the shared BiFPN and backbone)."""
    others = {}
    for head in set(RAW_OUTPUT_ANCHORS) - set(heads):
        others.update(_walk(_anchor(openvino_model, head), _inputs))
    private = {}
    for head in heads:
        private.update({name: node for name, node in _walk(_anchor(openvino_model, head), _inputs).items()
                        if name not in others})  # fmt: skip
    return private


def float_node_names(openvino_model, scopes=DEFAULT_FLOAT_SCOPES):
    """Names of the OpenVINO nodes that stay in float, for ``nncf.IgnoredScope``.

    Args:
        openvino_model (openvino.Model): the f32 IR of an EfficientPose prediction model.
        scopes (Iterable[str]): keys of :data:`FLOAT_SCOPES`.

    Returns:
        list[str]: node names (constants and parameters left out).

    Raises:
        QuantizationError: an unknown scope, or a model without the raw-output Concat nodes.
    """
    unknown = sorted(set(scopes) - set(FLOAT_SCOPES))
    if unknown:
        raise QuantizationError(f"unknown float scope(s) {unknown}; choose from {sorted(FLOAT_SCOPES)}")
    selected = {}
    scopes = set(scopes)
    if "decoding" in scopes:
        for head in RAW_OUTPUT_ANCHORS:
            selected.update(_walk(_anchor(openvino_model, head), _consumers))
    if scopes & {"pose_heads", "pose_subnets"}:
        pose = [_anchor(openvino_model, head) for head in ("rotation", "translation")]
    if "pose_heads" in scopes:
        for anchor in pose:
            selected.update(_head_convolutions(anchor))
    for scope, heads in (("pose_subnets", ("rotation", "translation")), ("class_box_subnets", ("classification", "box"))):
        if scope in scopes:
            selected.update(_private_nodes(openvino_model, heads))
    if "depthwise" in scopes:
        selected.update({operation.get_friendly_name(): operation for operation in openvino_model.get_ops()
                         if operation.get_type_name() == "GroupConvolution"})  # fmt: skip
    return sorted(name for name, node in selected.items() if node.get_type_name() not in ("Constant", "Parameter"))


def quantize_openvino(openvino_model, calibration, scopes=DEFAULT_FLOAT_SCOPES, **nncf_options):
    """Quantises an f32 OpenVINO IR to int8 with ``nncf.quantize``, keeping ``scopes`` in float.

    Args:
        openvino_model (openvino.Model): the f32 IR (batch 1, inputs ``image`` and ``camera_parameters``).
        calibration (Sequence[dict]): network inputs from :func:`calibration_inputs`.
        scopes (Iterable[str]): float scopes (:data:`FLOAT_SCOPES`; default :data:`DEFAULT_FLOAT_SCOPES`).
        **nncf_options: passed to ``nncf.quantize`` (``preset``, ``model_type``, ...).

    Returns:
        openvino.Model: the quantised model.
    """
    nncf = _require_nncf()
    if not calibration:
        raise QuantizationError("int8 needs calibration images; the dataset gave none")
    # NNCF logs one INFO line per node it leaves unquantised (thousands here); warnings still show.
    nncf.set_log_level(logging.WARNING)
    scope = nncf.IgnoredScope(names=float_node_names(openvino_model, scopes), validate=False)
    # fast_bias_correction is NNCF's default and keeps the weights' bias shifts small; the subset
    # is the whole set we pass (NNCF would otherwise stop at its own 300).
    return nncf.quantize(
        openvino_model, nncf.Dataset(list(calibration)), subset_size=len(calibration), ignored_scope=scope,
        **nncf_options,
    )  # fmt: skip


def validation_items(reader, count):
    """Images for accuracy-aware quantisation, spread over ``reader``, read once.

    NNCF scores every candidate on these items, so the image and its ground truth are loaded here
    and not again per candidate.

    Args:
        reader: a ``generators`` reader (not the test split that the result is reported on).
        count (int): at most this many images.

    Returns:
        list[dict]: ``inputs`` (:func:`network_inputs`, what NNCF feeds the model), ``image`` (the
        decoded image) and ``truth`` (``evaluator.ground_truth_record``).
    """
    from eval import evaluator

    return [{"inputs": network_inputs(reader, index), "image": reader.load_image(index),
             "truth": evaluator.ground_truth_record(reader, index)}
            for index in calibration_indices(reader.size(), count)]  # fmt: skip


def add_s_validation(reader, input_size, translation_scale=None):
    """``validation_fn`` for ``nncf.quantize_with_accuracy_control``: the ADD(-S) of a candidate model.

    Each candidate is scored by the evaluator that ``evaluate.py`` runs, through
    ``runtime.OpenVinoPredictor.from_compiled``, on the items of :func:`validation_items`.

    Args:
        reader: the reader the items come from (its objects).
        input_size (int): the network input side.
        translation_scale (float | None): the dataset's translation scale.

    Returns:
        callable: ``(compiled_model, items) -> (ADD(-S) averaged over objects in [0, 1], None)``;
        None lets NNCF rank the quantisers by the change of the model outputs.
    """
    from eval import evaluator

    objects = evaluator.object_infos_from_reader(reader)

    def validate(compiled_model, items):
        predictor = runtime.OpenVinoPredictor.from_compiled(compiled_model, "NNCF candidate")
        truths = [item["truth"] for item in items]
        predictions = [evaluator.predict_image(predictor, item["image"], item["truth"]["camera_matrix"], input_size,
                                               translation_scale) for item in items]  # fmt: skip
        average = evaluator.evaluate_predictions(predictions, truths, objects)["average"]
        return float(average[evaluator.MIXED_ADD_KEY]), None

    return validate


def quantize_openvino_accuracy_aware(openvino_model, calibration, validation, validation_fn, max_drop,
                                     scopes=DEFAULT_FLOAT_SCOPES, max_iterations=None):  # fmt: skip
    """``nncf.quantize_with_accuracy_control``: int8, then layers back to float until ADD(-S) holds.

    NNCF quantises as :func:`quantize_openvino` does, scores the result and the f32 model with
    ``validation_fn``, and while the drop exceeds ``max_drop`` returns the quantisers that change
    the outputs most to float, one group at a time.

    Args:
        openvino_model (openvino.Model): the f32 IR.
        calibration (Sequence[dict]): network inputs (:func:`calibration_inputs`).
        validation (Sequence[dict]): :func:`validation_items`.
        validation_fn (callable): :func:`add_s_validation`.
        max_drop (float): the largest ADD(-S) drop accepted, absolute, in [0, 1] (0.02 = 2 points).
        scopes (Iterable[str]): float scopes kept out of int8 from the start.
        max_iterations (int | None): at most this many groups returned to float (None: no limit).

    Returns:
        openvino.Model: the quantised model.
    """
    nncf = _require_nncf()
    from nncf.quantization.advanced_parameters import AdvancedAccuracyRestorerParameters

    if not calibration or not validation:
        raise QuantizationError("accuracy-aware int8 needs calibration and validation images; the dataset gave none")
    nncf.set_log_level(logging.WARNING)
    scope = nncf.IgnoredScope(names=float_node_names(openvino_model, scopes), validate=False)
    restorer = AdvancedAccuracyRestorerParameters()
    if max_iterations is not None:
        restorer.max_num_iterations = int(max_iterations)
    return nncf.quantize_with_accuracy_control(
        openvino_model, nncf.Dataset(list(calibration)), nncf.Dataset(list(validation), lambda item: item["inputs"]),
        validation_fn=validation_fn, max_drop=float(max_drop), subset_size=len(calibration), ignored_scope=scope,
        advanced_accuracy_restorer_parameters=restorer,
    )  # fmt: skip


def export_int8(prediction_model, export_format, output, calibration, saved_model=None):
    """Writes an int8 export of a Keras prediction model (``export.export`` with ``precision="int8"``).

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        export_format (str): one of :data:`INT8_FORMATS`.
        output (str): the file to write (replaced if it exists).
        calibration (Sequence[dict] | tuple): network inputs from :func:`calibration_inputs`, or a
            pair of arrays ``(images (N, S, S, 3), camera_parameters (N, 6))``.
        saved_model (str | None): a batch-1 SavedModel of the same model to convert.

    Returns:
        str: ``output``.
    """
    import export

    if isinstance(calibration, tuple) and len(calibration) == 2 and not isinstance(calibration[0], dict):
        images, cameras = (np.asarray(array, np.float32) for array in calibration)
        calibration = [{"image": image[None], "camera_parameters": camera[None]} for image, camera in zip(images, cameras)]
    return export.export(prediction_model, export_format, output, saved_model=saved_model, overwrite=True,
                         precision="int8", calibration=calibration)  # fmt: skip


def set_inference_precision(openvino_model, precision):
    """Records the inference precision in the IR's ``rt_info``, for ``runtime.OpenVinoPredictor``.

    Args:
        openvino_model (openvino.Model): the model to save.
        precision (str): ``f32`` or ``bf16``.
    """
    openvino_model.set_rt_info(precision, list(runtime.OPENVINO_PRECISION_RT_INFO))


# --------------------------------------------------------------------------- parity


def _iou(box, boxes):
    top_left = np.maximum(box[:2], boxes[:, :2])
    bottom_right = np.minimum(box[2:], boxes[:, 2:])
    inter = np.prod(np.clip(bottom_right - top_left, 0.0, None), axis=1)
    area = np.prod(box[2:] - box[:2]) + np.prod(boxes[:, 2:] - boxes[:, :2], axis=1) - inter
    return inter / np.maximum(area, 1e-9)


def _unmatched(source, target, threshold, margin, min_iou):
    """Confident detections of ``source`` with no same-label, overlapping kept one in ``target``."""
    kept = target["labels"][0] >= 0
    if threshold is not None:
        kept &= target["scores"][0] >= threshold
    confident = source["labels"][0] >= 0
    if threshold is not None:
        confident &= source["scores"][0] >= threshold + margin
    missing, pairs = [], []
    for index in np.flatnonzero(confident):
        label, box = source["labels"][0][index], source["boxes"][0][index]
        candidates = np.flatnonzero(kept & (target["labels"][0] == label))
        overlaps = _iou(box, target["boxes"][0][candidates]) if len(candidates) else np.zeros(0)
        if not len(overlaps) or overlaps.max() < min_iou:
            missing.append((int(label), box.round(1)))
        else:
            pairs.append((int(index), int(candidates[int(np.argmax(overlaps))])))
    return missing, pairs


def detection_drift(reference, candidate, score_threshold=None, margin=LOW_PRECISION_SCORE_MARGIN,
                    min_iou=LOW_PRECISION_MIN_IOU):
    """Compares a low-precision export with Keras: the same detections, and how far their values drift.

    Every Keras detection scoring ``margin`` above the threshold must have a kept export
    detection of its label with IoU >= ``min_iou``, and the other way round; scores closer to the
    threshold may fall on either side at int8. The drift is reported, not bounded.

    Args:
        reference (dict[str, np.ndarray]): Keras outputs (batch 1).
        candidate (dict[str, np.ndarray]): the export's outputs.
        score_threshold (float | None): the NMS threshold both ran with.
        margin (float): the score band above the threshold not required on the other side.
        min_iou (float): box overlap of a match.

    Returns:
        dict: ``detections`` (matched confident Keras detections), ``max_relative_error`` per
        output (relative to the largest Keras magnitude), ``max_absolute_error`` per output.

    Raises:
        QuantizationError: a confident detection of either side has no match on the other.
    """
    missing, pairs = _unmatched(reference, candidate, score_threshold, margin, min_iou)
    extra, _ = _unmatched(candidate, reference, score_threshold, margin, min_iou)
    if missing or extra:
        raise QuantizationError(f"parity: Keras detections {missing} have no match in the export, export "
                                f"detections {extra} none in Keras (label, box)")  # fmt: skip
    relative, absolute = {}, {}
    names = [name for name in ("boxes", "scores", "rotations", "translations") if name in reference]
    for name in names:
        if not pairs:
            relative[name] = absolute[name] = 0.0
            continue
        expected = reference[name][0][[left for left, _ in pairs]]
        actual = candidate[name][0][[right for _, right in pairs]]
        absolute[name] = float(np.abs(actual - expected).max())
        relative[name] = absolute[name] / max(float(np.abs(expected).max()), 1e-6)
    return {"detections": len(pairs), "max_relative_error": relative, "max_absolute_error": absolute}


# --------------------------------------------------------------------------- profile


def profile_openvino(path, inputs, threads=None, precision=None, runs=10):
    """OpenVINO's per-node profile (``PERF_COUNT``) of an IR, summed by node type and kernel.

    The kernel name (``exec_type``, e.g. ``jit_avx2_I8`` or ``brgconv_avx2_FP32``) says in which
    precision a node really ran, which is how the float islands of an int8 IR show.

    Args:
        path (str): the ``.xml``.
        inputs (dict[str, np.ndarray]): one network input.
        threads (int | None): ``INFERENCE_NUM_THREADS``.
        precision (str | None): ``INFERENCE_PRECISION_HINT`` (default: recorded, else f32).
        runs (int): profiled inferences after one warm-up; times are their means.

    Returns:
        dict: ``by_type`` {node type: ms}, ``by_kernel`` {exec type: ms}, ``nodes`` [(name, type,
        exec type, ms)] sorted by time.
    """
    import openvino

    core = openvino.Core()
    model = core.read_model(path)
    config = {"PERF_COUNT": True, "PERFORMANCE_HINT": "LATENCY",
              "INFERENCE_PRECISION_HINT": precision or runtime.recorded_openvino_precision(model)}
    if threads:
        config["INFERENCE_NUM_THREADS"] = int(threads)
    request = core.compile_model(model, "CPU", config).create_infer_request()
    request.infer(inputs)
    totals = {}
    for _ in range(runs):
        request.infer(inputs)
        for info in request.get_profiling_info():
            key = (info.node_name, info.node_type, info.exec_type)
            totals[key] = totals.get(key, 0.0) + info.real_time.total_seconds() * 1000.0 / runs
    by_type, by_kernel = {}, {}
    for (_, node_type, exec_type), ms in totals.items():
        by_type[node_type] = by_type.get(node_type, 0.0) + ms
        by_kernel[exec_type] = by_kernel.get(exec_type, 0.0) + ms
    nodes = sorted(((name, kind, kernel, ms) for (name, kind, kernel), ms in totals.items()), key=lambda row: -row[3])
    return {"by_type": dict(sorted(by_type.items(), key=lambda item: -item[1])),
            "by_kernel": dict(sorted(by_kernel.items(), key=lambda item: -item[1])), "nodes": nodes}
