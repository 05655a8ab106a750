"""The EfficientPose network (Bukschat & Vetter 2020) for φ = 0..7, and the vanilla EfficientDet.

The scaling table and the BiFPN topology are data (``PHI_PARAMETERS``, ``BIFPN_NODES``); the
builders below only interpret them. Every layer is a stock Keras layer or one of the registered
layers of ``layers.py``, so both models save as ``.keras`` and load with ``safe_mode=True``.

Example:
    >>> training_model, prediction_model = build_EfficientPose(0, num_classes=1, input_size=128)
    >>> sorted(prediction_model.output.keys())
    ['boxes', 'labels', 'rotations', 'scores', 'translations']
"""
import collections
import math
import pathlib
import re

import keras
import numpy as np

import layers as efficientpose_layers
from core.anchors import NUM_ANCHORS_PER_LOCATION
from core.config import DEFAULT_SCORE_THRESHOLD, IMAGENET_MEAN_RGB, IMAGENET_STD_RGB, PHI_PARAMETERS, PhiParameters  # noqa: F401
from core.run_config import resolve_input_size
from weights.loading import (  # noqa: F401  (the loading API, also reached as model.*)
    WeightsMismatchError,
    WeightsUnavailableError,
    check_weights_file,
    is_whole_network_file,
    load_weights_by_name,
    set_layer_weights,
)

# BatchNormalization settings of EfficientDet / EfficientPose.
BN_MOMENTUM = 0.997
BN_EPSILON = 1e-4
# TensorFlow-Addons' GroupNormalization default, which the original EfficientPose uses.
GN_EPSILON = 1e-3
# Prior probability of the class head's bias (RetinaNet, Lin et al. 2017, Sec. 4.1).
CLASS_PRIOR_PROBABILITY = 0.01
# The deepest pyramid level has stride 2^7: the input side must be a multiple of it so that the
# BiFPN's 2x up-sampling meets the down-sampled maps exactly.
MAX_STRIDE = 128
NUM_LEVELS = 5
FIRST_LEVEL = 3

# Backbone block groups whose last output is C3, C4, C5 (strides 8, 16, 32). The 1280-channel
# top convolution of keras.applications is not used, as in EfficientDet.
BACKBONE_TAP_BLOCKS = (3, 5, 7)

# One BiFPN layer (EfficientDet Fig. 2d). Each node fuses its inputs at ``level``; an input is
# ("input", level) — the layer's input at that level — or ("node", index) — an earlier node.
# Inputs from another level are resampled (nearest up-sampling or 3x3/2 max pooling).
BiFPNNode = collections.namedtuple("BiFPNNode", ["level", "inputs"])
BIFPN_NODES = (
    BiFPNNode(6, (("input", 6), ("input", 7))),  # top-down P6
    BiFPNNode(5, (("input", 5), ("node", 0))),  # top-down P5
    BiFPNNode(4, (("input", 4), ("node", 1))),  # top-down P4
    BiFPNNode(3, (("input", 3), ("node", 2))),  # P3 output
    BiFPNNode(4, (("input", 4), ("node", 2), ("node", 3))),  # bottom-up P4
    BiFPNNode(5, (("input", 5), ("node", 1), ("node", 4))),  # bottom-up P5
    BiFPNNode(6, (("input", 6), ("node", 0), ("node", 5))),  # bottom-up P6
    BiFPNNode(7, (("input", 7), ("node", 6))),  # P7 output
)
# Nodes a BiFPN layer returns for P3..P7: the paper's (bottom-up outputs) and the original code's,
# which returns the top-down nodes for P4..P6 (see build_bifpn).
BIFPN_OUTPUT_NODES = (3, 4, 5, 6, 7)
ORIGINAL_BIFPN_OUTPUT_NODES = (3, 2, 1, 0, 7)


# The BiFPN node batch norms (the original's "fpn_cells/cell_*/fnode*/op_after_combine*/bn", 8 per
# BiFPN layer: 24 at φ=0) that the original leaves trainable under freeze_bn: its BiFPN merge step
# builds them without passing freeze_bn on. See _freeze for why they stay trainable here too.
ORIGINAL_UNFROZEN_BATCH_NORMS = re.compile(r"bifpn\d+_node\d+_bn")


def _batch_norm(name):
    # layers.BatchNormalization: Keras 2's moving-variance update (the unbiased batch variance),
    # which the original trained with; everything else is keras' layer.
    return efficientpose_layers.BatchNormalization(momentum=BN_MOMENTUM, epsilon=BN_EPSILON, name=name)


def _separable_conv(filters, name, bias_initializer="zeros"):
    scaling = keras.initializers.VarianceScaling
    return keras.layers.SeparableConv2D(filters, kernel_size=3, padding="same", depthwise_initializer=scaling(),
                                        pointwise_initializer=scaling(), bias_initializer=bias_initializer, name=name)


def build_backbone(image_input, backbone_name, weights=None):
    """keras.applications EfficientNet tapped at C3, C4, C5.

    Args:
        image_input (KerasTensor): (B, S, S, 3) pixels in [0, 255] (normalised in-graph).
        backbone_name (str): e.g. ``"EfficientNetB0"``.
        weights (str | None): None, ``"imagenet"`` or a keras EfficientNet (no-top) ``.h5`` file.

    Returns:
        tuple[list[KerasTensor], keras.Model]: [C3, C4, C5] and the full backbone model.

    Raises:
        WeightsUnavailableError: ImageNet weights cannot be downloaded, or the file is missing.
    """
    if weights not in (None, "imagenet") and not pathlib.Path(weights).is_file():
        raise WeightsUnavailableError(f"backbone weights file not found: {weights}")
    constructor = getattr(keras.applications, backbone_name)
    try:
        backbone = constructor(include_top=False, weights=weights, input_tensor=image_input)
    except Exception as error:  # a download failure surfaces as several exception types
        if weights != "imagenet":
            raise
        raise WeightsUnavailableError(
            f"could not obtain ImageNet weights for {backbone_name} ({error}). Without network "
            "access pass a local file instead: --weights path/to/file.weights.h5 (a saved "
            f"EfficientPose) or a keras {backbone_name.lower()}_notop.h5 file."
        ) from error
    _name_preprocessing_layers(backbone)
    _fuse_batch_norms(backbone)
    if weights is None:
        _set_imagenet_normalization(backbone)
    names = [layer.name for layer in backbone.layers]
    taps = []
    for group in BACKBONE_TAP_BLOCKS:
        last = [name for name in names if name.startswith(f"block{group}")][-1]
        taps.append(backbone.get_layer(last).output)
    return taps, backbone


def _fuse_batch_norms(backbone):
    """keras.applications' batch norms as :class:`layers.BatchNormalization` (fused in training)."""
    for layer in backbone.layers:
        if type(layer) is keras.layers.BatchNormalization:
            layer.__class__ = efficientpose_layers.BatchNormalization


def _set_imagenet_normalization(backbone):
    """Sets the in-graph Normalization to the ImageNet mean and standard deviation.

    keras.applications leaves it at mean 0, variance 1 unless it loads ImageNet weights, and then
    adds a second Rescaling by 1/sqrt(std) to match its own ported checkpoints. The original
    EfficientPose normalises outside the network with (x / 255 - mean) / std, which is what
    Rescaling(1/255) followed by this Normalization computes: the same network input, so its
    weights (and models trained here) see what they were trained on.
    """

    for layer in backbone.layers:
        if isinstance(layer, keras.layers.Normalization):
            mean, variance, count = layer.get_weights()
            set_layer_weights(layer, [np.asarray(IMAGENET_MEAN_RGB, mean.dtype).reshape(mean.shape),
                                      np.square(np.asarray(IMAGENET_STD_RGB, variance.dtype)).reshape(variance.shape),
                                      count])  # fmt: skip


def _name_preprocessing_layers(backbone):
    """Gives keras.applications' auto-named input layers (rescaling, normalization) fixed names.

    Keras numbers auto-named layers per process ("normalization_1" for the second model built),
    which would break loading weights by layer name between two models of one session.
    """
    for index, layer in enumerate(backbone.layers):
        if not layer.name.startswith(("stem", "block", "top")) and not isinstance(layer, keras.layers.InputLayer):
            layer.name = f"backbone_{type(layer).__name__.lower()}_{index}"


def _resample(feature, from_level, to_level, name):
    if from_level == to_level:
        return feature
    if from_level == to_level + 1:
        return keras.layers.UpSampling2D(2, interpolation="nearest", name=f"{name}_up")(feature)
    if from_level == to_level - 1:
        return keras.layers.MaxPooling2D(3, strides=2, padding="same", name=f"{name}_down")(feature)
    raise ValueError(f"BiFPN edge {name} skips levels {from_level} -> {to_level}")


def _prepare_backbone_input(feature, width, name):
    """1x1 conv + BN that brings a backbone map to the BiFPN width."""
    feature = keras.layers.Conv2D(width, 1, padding="same", name=f"{name}_conv")(feature)
    return _batch_norm(f"{name}_bn")(feature)


def _initial_bifpn_inputs(backbone_features, width):
    """P3..P7 inputs of the first BiFPN layer, as callables per (node, level) edge.

    C3..C5 edges each get their own 1x1 conv + BN (EfficientDet resamples per edge, which is why
    the original has two convolutions for C4 and for C5); P6 is a 1x1 conv + BN of C5 followed by
    max pooling, P7 a max pooling of P6; both are shared by the nodes that read them.
    """
    c3, c4, c5 = backbone_features
    p6 = _prepare_backbone_input(c5, width, "resample_p6")
    p6 = keras.layers.MaxPooling2D(3, strides=2, padding="same", name="resample_p6_pool")(p6)
    p7 = keras.layers.MaxPooling2D(3, strides=2, padding="same", name="resample_p7_pool")(p6)
    backbone_by_level = {3: c3, 4: c4, 5: c5}

    def get(node_index, level):
        if level in backbone_by_level:
            name = f"bifpn0_node{node_index}_input_p{level}"
            return _prepare_backbone_input(backbone_by_level[level], width, name)
        return {6: p6, 7: p7}[level]

    return get


def _bifpn_layer(get_input, width, layer_index, output_nodes):
    nodes = []
    for node_index, node in enumerate(BIFPN_NODES):
        prefix = f"bifpn{layer_index}_node{node_index}"
        fused_inputs = []
        for edge_index, (kind, source) in enumerate(node.inputs):
            if kind == "input":
                feature, from_level = get_input(node_index, source), source
            else:
                feature, from_level = nodes[source], BIFPN_NODES[source].level
            fused_inputs.append(_resample(feature, from_level, node.level, f"{prefix}_edge{edge_index}"))
        fused = efficientpose_layers.wBiFPNAdd(name=f"{prefix}_add")(fused_inputs)
        fused = keras.layers.Activation("silu", name=f"{prefix}_act")(fused)
        fused = keras.layers.SeparableConv2D(width, 3, padding="same", name=f"{prefix}_conv")(fused)
        nodes.append(_batch_norm(f"{prefix}_bn")(fused))
    return [nodes[index] for index in output_nodes]


def build_bifpn(backbone_features, width, depth, original_outputs=False):
    """Stacks ``depth`` BiFPN layers on C3..C5 and returns P3..P7.

    The original EfficientPose code returns, from every BiFPN layer, the *top-down* nodes for
    P4, P5 and P6 (its own TODO asks whether that is a bug); the bottom-up nodes of P4..P6 then
    only feed the P7 output. Here each layer returns its bottom-up outputs, as the EfficientDet
    paper (Fig. 2d) and google/automl do, because that is the architecture the paper describes and
    scales. ``original_outputs=True`` reproduces the original wiring, e.g. to port its weights.
    The parameter count is the same either way: every node is built and used.

    Args:
        backbone_features (list[KerasTensor]): C3, C4, C5.
        width (int): BiFPN channels W.
        depth (int): number of BiFPN layers.
        original_outputs (bool): return the top-down nodes like the original code.

    Returns:
        list[KerasTensor]: P3..P7, ``width`` channels each.
    """
    output_nodes = ORIGINAL_BIFPN_OUTPUT_NODES if original_outputs else BIFPN_OUTPUT_NODES
    get_input = _initial_bifpn_inputs(backbone_features, width)
    features = None
    for layer_index in range(depth):
        if layer_index > 0:
            previous = features

            def get_input(node_index, level, previous=previous):
                return previous[level - FIRST_LEVEL]

        features = _bifpn_layer(get_input, width, layer_index, output_nodes)
    return features


def _shared_conv_stack(features, convs, norm_factory, name):
    """Applies shared convs to every level with one normalisation layer per (conv, level)."""
    outputs = []
    for level_index, feature in enumerate(features):
        for conv_index, conv in enumerate(convs):
            feature = conv(feature)
            feature = norm_factory(f"{name}_{conv_index}_norm_p{level_index + FIRST_LEVEL}")(feature)
            feature = keras.layers.Activation("silu", name=f"{name}_{conv_index}_act_p{level_index + FIRST_LEVEL}")(
                feature
            )
        outputs.append(feature)
    return outputs


def _flatten_levels(level_outputs, values_per_anchor, name):
    flat = [
        keras.layers.Reshape((-1, values_per_anchor), name=f"{name}_reshape_p{index + FIRST_LEVEL}")(output)
        for index, output in enumerate(level_outputs)
    ]
    return keras.layers.Concatenate(axis=1, name=name)(flat)


def build_class_box_subnets(features, width, depth, num_classes, num_anchors):
    """Class and box subnets: shared separable convs, BN per level, SiLU (EfficientDet Sec. 3.3).

    Returns:
        tuple[KerasTensor, KerasTensor]: classification (B, A, C) sigmoid, regression (B, A, 4).
    """
    prior_bias = -math.log((1.0 - CLASS_PRIOR_PROBABILITY) / CLASS_PRIOR_PROBABILITY)
    class_convs = [_separable_conv(width, f"class_net_conv{i}") for i in range(depth)]
    class_head = _separable_conv(num_anchors * num_classes, "class_net_predict", keras.initializers.Constant(prior_bias))
    class_features = _shared_conv_stack(features, class_convs, _batch_norm, "class_net")
    class_logits = _flatten_levels([class_head(f) for f in class_features], num_classes, "class_net_logits")
    classification = keras.layers.Activation("sigmoid", name="classification")(class_logits)

    box_convs = [_separable_conv(width, f"box_net_conv{i}") for i in range(depth)]
    box_head = _separable_conv(num_anchors * 4, "box_net_predict")
    box_features = _shared_conv_stack(features, box_convs, _batch_norm, "box_net")
    regression = _flatten_levels([box_head(f) for f in box_features], 4, "regression")
    return classification, regression


def _group_norm_factory(groups):
    def factory(name):
        return efficientpose_layers.GroupNormalization(groups=groups, epsilon=GN_EPSILON, name=name)

    return factory


def _iterative_subnet(features, initial, heads_spec, parameters, name):
    """Initial prediction refined N_iter times with D_iter shared convs (paper eq. 1-3).

    Args:
        features (list[KerasTensor]): per-level outputs of the subnet's shared conv stack.
        initial (list[list[KerasTensor]]): per level, the initial head outputs (one per head).
        heads_spec (list[tuple[str, int]]): (name, channels) of each head.
        parameters (PhiParameters): the scaled parameters.
        name (str): layer-name prefix.

    Returns:
        list[list[KerasTensor]]: per level, the refined outputs, r = r_init + Σ Δr.
    """
    width = parameters.bifpn_width
    convs = [_separable_conv(width, f"{name}_iter_conv{i}") for i in range(parameters.iteration_depth)]
    heads = [_separable_conv(channels, f"{name}_iter_{head}") for head, channels in heads_spec]
    group_norm = _group_norm_factory(parameters.num_groups_gn)
    refined = []
    for level_index, (feature, outputs) in enumerate(zip(features, initial)):
        level = level_index + FIRST_LEVEL
        for step in range(parameters.iteration_steps):
            prefix = f"{name}_iter{step}"
            hidden = keras.layers.Concatenate(axis=-1, name=f"{prefix}_concat_p{level}")([feature, *outputs])
            for conv_index, conv in enumerate(convs):
                hidden = conv(hidden)
                hidden = group_norm(f"{prefix}_{conv_index}_norm_p{level}")(hidden)
                hidden = keras.layers.Activation("silu", name=f"{prefix}_{conv_index}_act_p{level}")(hidden)
            outputs = [
                keras.layers.Add(name=f"{prefix}_{head_name}_add_p{level}")([output, head(hidden)])
                for output, head, (head_name, _) in zip(outputs, heads, heads_spec)
            ]
        refined.append(outputs)
    return refined


def build_rotation_subnet(features, parameters, num_anchors, num_rotation_parameters):
    """Rotation subnet: D_box separable convs + GroupNorm + SiLU, an initial axis-angle head and
    the iterative refinement module. The heads predict r / π; ``ScaleRotation`` multiplies by π.

    Returns:
        KerasTensor: (B, A, R) axis-angle in radians.
    """
    width, depth = parameters.bifpn_width, parameters.subnet_depth
    convs = [_separable_conv(width, f"rotation_net_conv{i}") for i in range(depth)]
    channels = num_anchors * num_rotation_parameters
    initial_head = _separable_conv(channels, "rotation_net_init_predict")
    stacked = _shared_conv_stack(features, convs, _group_norm_factory(parameters.num_groups_gn), "rotation_net")
    initial = [[initial_head(feature)] for feature in stacked]
    refined = _iterative_subnet(stacked, initial, [("predict", channels)], parameters, "rotation_net")
    raw = _flatten_levels([outputs[0] for outputs in refined], num_rotation_parameters, "rotation_raw")
    return efficientpose_layers.ScaleRotation(math.pi, name="rotation")(raw)


def build_translation_subnet(features, parameters, num_anchors):
    """Translation subnet: the rotation subnet's topology with two heads, stride-normalised centre
    offsets (2 per anchor) and t_z (1 per anchor), each refined iteratively.

    Returns:
        KerasTensor: (B, A, 3) raw (offset_x, offset_y, t_z).
    """
    width, depth = parameters.bifpn_width, parameters.subnet_depth
    convs = [_separable_conv(width, f"translation_net_conv{i}") for i in range(depth)]
    xy_head = _separable_conv(num_anchors * 2, "translation_net_init_xy")
    z_head = _separable_conv(num_anchors, "translation_net_init_z")
    stacked = _shared_conv_stack(features, convs, _group_norm_factory(parameters.num_groups_gn), "translation_net")
    initial = [[xy_head(feature), z_head(feature)] for feature in stacked]
    spec = [("xy", num_anchors * 2), ("z", num_anchors)]
    refined = _iterative_subnet(stacked, initial, spec, parameters, "translation_net")
    per_level = []
    for level_index, (xy, z) in enumerate(refined):
        level = level_index + FIRST_LEVEL
        xy = keras.layers.Reshape((-1, 2), name=f"translation_xy_reshape_p{level}")(xy)
        z = keras.layers.Reshape((-1, 1), name=f"translation_z_reshape_p{level}")(z)
        per_level.append(keras.layers.Concatenate(axis=-1, name=f"translation_raw_p{level}")([xy, z]))
    return keras.layers.Concatenate(axis=1, name="translation_raw")(per_level)


def _resolve_parameters(phi, input_size):
    size = resolve_input_size(phi, input_size)
    if size <= 0 or size % MAX_STRIDE:
        raise ValueError(f"input_size must be a positive multiple of {MAX_STRIDE}, got {input_size!r}")
    return PHI_PARAMETERS[phi]._replace(input_size=size)


def _freeze(training_model, backbone, freeze_bn, freeze_backbone):
    if freeze_backbone:
        backbone.trainable = False
    if not freeze_bn:
        return
    for layer in training_model.layers:
        # The original's freeze_bn misses the BiFPN node batch norms, so in its training they use
        # batch statistics and learn. Probably an oversight, but it is how the published weights
        # and the paper's numbers were trained: kept for fidelity (train.py's paper recipe).
        if isinstance(layer, keras.layers.BatchNormalization) and not ORIGINAL_UNFROZEN_BATCH_NORMS.fullmatch(layer.name):
            layer.trainable = False


def build_EfficientPose(  # the original's public name
    phi,
    num_classes,
    num_anchors=NUM_ANCHORS_PER_LOCATION,
    freeze_bn=False,
    freeze_backbone=False,
    score_threshold=DEFAULT_SCORE_THRESHOLD,
    input_size=None,
    pose_heads=True,
    weights=None,
    num_rotation_parameters=3,
    original_bifpn_outputs=False,
    pre_nms_top_k=efficientpose_layers.PRE_NMS_TOP_K,
    strict_weights=False,
):
    """Builds the EfficientPose training and prediction models.

    ``freeze_bn`` freezes the BatchNormalization layers (``trainable = False``, so they also run
    in inference mode) that the original's freeze_bn freezes: the backbone's, the BiFPN input
    ones (``resample_p6_bn``, ``bifpn0_node*_input_p*_bn``) and the class/box subnets'. The BiFPN
    node batch norms after each fusion (the original's ``op_after_combine*/bn``,
    ``bifpn*_node*_bn`` here; 8 per BiFPN layer, 24 at φ=0) stay trainable, as the original
    leaves them: in training they normalise with batch statistics, learn gamma and beta, and
    update their moving statistics with the unbiased batch variance (``layers.BatchNormalization``).
    GroupNormalization (rotation/translation) is never frozen.

    Args:
        phi (int): scaling coefficient 0..7 (``PHI_PARAMETERS``).
        num_classes (int): number of object classes C.
        num_anchors (int): anchors per location (9; must match ``core/anchors.py``).
        freeze_bn (bool): freeze the BatchNormalization layers the original freezes (all but the
            BiFPN node ones).
        freeze_backbone (bool): freeze the EfficientNet backbone.
        score_threshold (float): minimum score of a detection of the prediction model.
        input_size (int | None): override of the φ table's input size (a multiple of 128).
        pose_heads (bool): False builds the vanilla EfficientDet (no rotation/translation).
        weights (str | None): None (random), ``"imagenet"`` (backbone, needs network), a keras
            EfficientNet no-top ``.h5`` file (backbone), or a saved EfficientPose ``.keras`` /
            ``.weights.h5`` file (whole network, see ``load_weights_by_name``).
        num_rotation_parameters (int): 3 for axis-angle.
        original_bifpn_outputs (bool): reproduce the original's BiFPN wiring (see build_bifpn).
        pre_nms_top_k (int): candidates kept before NMS (``FilterDetections``).
        strict_weights (bool): a whole-network ``weights`` file must fit exactly (every weight
            finds its layer, every layer gets its weights), else ``WeightsMismatchError``; False
            (fine-tuning) loads what fits and prints what it skipped.

    Returns:
        tuple[keras.Model, keras.Model]: the training model, inputs [image, camera_parameters],
        outputs dict ``classification``, ``regression``, ``transformation``; and the prediction
        model with outputs dict ``boxes``, ``scores``, ``labels`` (+ ``rotations``,
        ``translations`` with pose heads), sharing the training model's weights.

    Raises:
        ValueError: unknown φ or a bad input size.
        WeightsUnavailableError: requested weights cannot be loaded.
    """
    parameters = _resolve_parameters(phi, input_size)
    if num_classes < 1:
        raise ValueError(f"num_classes must be >= 1, got {num_classes!r}")
    size = parameters.input_size
    whole_model_weights = weights is not None and is_whole_network_file(weights)
    backbone_weights = None if whole_model_weights else weights

    image = keras.Input((size, size, 3), name="image")
    camera_parameters = keras.Input((6,), name="camera_parameters")
    # === Feature network ===
    backbone_features, backbone = build_backbone(image, parameters.backbone, backbone_weights)
    features = build_bifpn(backbone_features, parameters.bifpn_width, parameters.bifpn_depth, original_bifpn_outputs)

    # === Heads ===
    classification, regression = build_class_box_subnets(features, parameters.bifpn_width, parameters.subnet_depth,
                                                         num_classes, num_anchors)  # fmt: skip
    training_outputs = {"classification": classification, "regression": regression}
    detection_inputs = []
    if pose_heads:
        rotation = build_rotation_subnet(features, parameters, num_anchors, num_rotation_parameters)
        translation_raw = build_translation_subnet(features, parameters, num_anchors)
        center_tz = efficientpose_layers.RegressTranslation((size, size), name="translation_regression")(translation_raw)
        translation = efficientpose_layers.CalculateTxTy(name="translation")([center_tz, camera_parameters])
        training_outputs["transformation"] = keras.layers.Concatenate(axis=-1, name="transformation")([rotation,
                                                                                                    translation])
        detection_inputs = [rotation, translation]

    # === Models ===
    training_model = keras.Model([image, camera_parameters], training_outputs, name="efficientpose")
    boxes = efficientpose_layers.RegressBoxes((size, size), name="boxes")(regression)
    boxes = efficientpose_layers.ClipBoxes(name="clipped_boxes")([image, boxes])
    detections = efficientpose_layers.FilterDetections(
        score_threshold=score_threshold, pre_nms_top_k=pre_nms_top_k, name="filtered_detections"
    )([boxes, classification, *detection_inputs])
    detections["boxes"] = efficientpose_layers.RescaleBoxes(name="original_boxes")([detections["boxes"],
                                                                                    detections["labels"], camera_parameters])
    prediction_model = keras.Model([image, camera_parameters], detections, name="efficientpose_prediction")

    _freeze(training_model, backbone, freeze_bn, freeze_backbone)
    if whole_model_weights:
        skipped = load_weights_by_name(training_model, weights, skip_mismatch=not strict_weights)
        if skipped:
            print(f"{weights}: {len(skipped)} layers left as initialised (not in the file, or another shape): "
                  + ", ".join(skipped))  # fmt: skip
    return training_model, prediction_model
