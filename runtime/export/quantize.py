"""int8: post-training quantisation of the OpenVINO IR with NNCF, on images of the training preprocessing.

``export.py --precision int8`` (OpenVINO only, ``runtime.export.common.FORMAT_PRECISIONS``): the f32
IR quantised by ``nncf.quantize`` on calibration images that go through the training
preprocessing (``runtime.prediction.prepare_inputs``), the same network input the predictor gets.
The float scopes of :data:`DEFAULT_FLOAT_SCOPES` stay in float (measured; see the README's int8
section). ``--max-accuracy-drop`` runs NNCF's accuracy-aware quantisation instead, scoring every
candidate with the evaluator's ADD(-S). bf16 needs no quantisation: the f32 IR records it as its
inference precision (``runtime.metadata.set_inference_precision``).

Example:
    >>> inputs = calibration_inputs(reader, 300)  # doctest: +SKIP
    >>> quantized = quantize_openvino(openvino.Core().read_model("model.xml"), inputs)  # doctest: +SKIP
"""
import logging
import time

import numpy as np

import generators
import runtime.metadata as metadata
from eval import evaluator
from runtime.export.common import DEFAULT_CALIBRATION_SIZE, QuantizationError
from runtime.prediction import predict_image, prepare_inputs
from runtime.predictors import OpenVinoPredictor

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


# --------------------------------------------------------------------------- calibration


def network_inputs(reader, index):
    """One image of a dataset reader as the predictor gets it: the training preprocessing.

    Args:
        reader (generators.common.Generator): a dataset reader.
        index (int): image index.

    Returns:
        dict[str, np.ndarray]: ``image`` (1, S, S, 3) float32 and ``camera_parameters`` (1, 6).
    """
    image, camera = prepare_inputs(reader.load_image(index), reader.load_camera_matrix(index), reader.input_size,
                                   reader.translation_scale)  # fmt: skip
    return {"image": image, "camera_parameters": camera}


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
    reader = _training_reader(args, input_size)
    start = time.perf_counter()
    inputs = calibration_inputs(reader, args.calibration_size)
    print(f"int8: {len(inputs)} calibration images of {reader.size()} ({args.dataset_type} training split) "
          f"prepared in {time.perf_counter() - start:.1f} s")
    return inputs


def _training_reader(args, input_size):
    """The dataset subcommand's training split as the predictor sees it: no augmentation, in order."""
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
    return [{"inputs": network_inputs(reader, index), "image": reader.load_image(index),
             "truth": evaluator.ground_truth_record(reader, index)}
            for index in calibration_indices(reader.size(), count)]  # fmt: skip


def add_s_validation(reader, input_size, translation_scale=None):
    """``validation_fn`` for ``nncf.quantize_with_accuracy_control``: the ADD(-S) of a candidate model.

    Each candidate is scored by the evaluator that ``evaluate.py`` runs, through
    ``OpenVinoPredictor.from_compiled`` and ``runtime.prediction.predict_image``, on the items of
    :func:`validation_items`.

    Args:
        reader: the reader the items come from (its objects).
        input_size (int): the network input side.
        translation_scale (float | None): the dataset's translation scale.

    Returns:
        callable: ``(compiled_model, items) -> (ADD(-S) averaged over objects in [0, 1], None)``;
        None lets NNCF rank the quantisers by the change of the model outputs.
    """
    objects = evaluator.object_infos_from_reader(reader)

    def validate(compiled_model, items):
        predictor = OpenVinoPredictor.from_compiled(compiled_model, "NNCF candidate")
        truths = [item["truth"] for item in items]
        predictions = [predict_image(predictor, item["image"], item["truth"]["camera_matrix"], input_size,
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
              "INFERENCE_PRECISION_HINT": precision or metadata.recorded_openvino_precision(model)}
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
