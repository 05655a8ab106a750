"""The original EfficientPose's variable names of our network's variables, for any φ and class count.

The names are the ``weight_names`` of the original's HDF5 files (e.g.
``class_net/class_net/class-0/depthwise_kernel:0``): ``debug.py --training-step`` keys its gradients
and weights by them, so that they compare with the original code's.
"""
import re

import keras

from core import anchors as anchor_lib
from layers import wBiFPNAdd
from weights.original import NOT_IN_ORIGINAL_FILES

# (our layer name, the original's layer path). The original numbers the feature maps of a BiFPN
# cell: its 5 inputs P3..P7, then node n's output as 5 + n; a node's convolution block is named by
# its own number ("op_after_combine{5 + n}") and the first cell's input convolutions by the input
# level and the node's number ("resample_0_{level - 3}_{5 + n}").
_FEATURES_PER_CELL = len(anchor_lib.PYRAMID_LEVELS)
_ORIGINAL_LAYER_PATHS = (
    (r"stem_\w+|block\d+[a-z]_\w+|top_\w+", lambda m: m[0]),
    (r"resample_p6_(conv|bn)", lambda m: f"resample_p6/{'conv2d' if m[1] == 'conv' else 'bn'}"),
    (r"bifpn0_node(\d+)_input_p(\d)_(conv|bn)",
     lambda m: f"fpn_cells/cell_0/fnode{m[1]}/resample_0_{int(m[2]) - 3}_{_FEATURES_PER_CELL + int(m[1])}/"
               + ("conv2d" if m[3] == "conv" else "bn")),
    (r"bifpn(\d+)_node(\d+)_add", lambda m: f"fpn_cells/cell_{m[1]}/fnode{m[2]}/add"),
    (r"bifpn(\d+)_node(\d+)_(conv|bn)",
     lambda m: f"fpn_cells/cell_{m[1]}/fnode{m[2]}/op_after_combine{_FEATURES_PER_CELL + int(m[2])}/{m[3]}"),
    # The subnets are Keras sub-models in the original: their weights sit under the subnet's name
    # twice, the iterative refinement under a nested sub-model.
    (r"(class|box)_net_conv(\d+)", lambda m: f"{m[1]}_net/{m[1]}_net/{m[1]}-{m[2]}"),
    (r"(class|box)_net_predict", lambda m: f"{m[1]}_net/{m[1]}_net/{m[1]}-predict"),
    (r"(class|box)_net_(\d+)_norm_p(\d)", lambda m: f"{m[1]}_net/{m[1]}_net/{m[1]}-{m[2]}-bn-{m[3]}"),
    (r"(rotation|translation)_net_conv(\d+)", lambda m: f"{m[1]}_net/{m[1]}_net/{m[1]}-{m[2]}"),
    (r"(rotation|translation)_net_(\d+)_norm_p(\d)", lambda m: f"{m[1]}_net/{m[1]}_net/{m[1]}-{m[2]}-gn-{m[3]}"),
    (r"rotation_net_init_predict", lambda m: "rotation_net/rotation_net/rotation-init-predict"),
    (r"translation_net_init_(xy|z)", lambda m: f"translation_net/translation_net/translation-{m[1]}-init-predict"),
    (r"(rotation|translation)_net_iter_conv(\d+)", lambda m: f"{_iterative(m[1])}/iterative-{m[1]}-sub-{m[2]}"),
    (r"(rotation|translation)_net_iter(\d+)_(\d+)_norm_p(\d)",
     lambda m: f"{_iterative(m[1])}/iterative-{m[1]}-sub-{m[2]}-{m[3]}-gn-{m[4]}"),
    (r"rotation_net_iter_predict", lambda m: f"{_iterative('rotation')}/iterative-rotation-sub-predict"),
    (r"translation_net_iter_(xy|z)", lambda m: f"{_iterative('translation')}/iterative-translation-{m[1]}-sub-predict"),
)  # fmt: skip


def _iterative(subnet):
    return f"{subnet}_net/iterative_{subnet}_subnet/iterative_{subnet}_subnet"


def original_layer_path(layer_name):
    """The original's path of one of our layers, e.g. ``bifpn1_node4_conv`` ->
    ``fpn_cells/cell_1/fnode4/op_after_combine9/conv``; None for a layer it does not have."""
    for pattern, path in _ORIGINAL_LAYER_PATHS:
        match = re.fullmatch(pattern, layer_name)
        if match:
            return path(match)
    return None


def original_variable_names(training_model, original_file=None):
    """The original's name of every variable of our training model that its files hold.

    The names are the ``weight_names`` of the original's HDF5 files, e.g.
    ``class_net/class_net/class-0/depthwise_kernel:0``. With ``original_file`` (an
    ``OriginalWeights``) they are read from that file; otherwise they are derived from the layer
    names (:func:`original_layer_path`), for any φ and class count. Our in-graph ImageNet
    Normalization has no counterpart and no name.

    Returns:
        list[tuple[keras.Variable, str]]: in ``training_model.weights`` order.

    Raises:
        ValueError: a weighted layer without a counterpart (the network is not the original's).
    """
    names, unnamed = [], []
    for layer in training_model.layers:
        if not layer.weights or NOT_IN_ORIGINAL_FILES.fullmatch(layer.name):
            continue
        if original_file is not None:
            stored = original_file.layers.get(layer.name, [])
            if len(stored) != len(layer.weights):
                unnamed.append(layer.name)
                continue
            names += [(variable, name) for variable, (name, _) in zip(layer.weights, stored)]
            continue
        path = original_layer_path(layer.name)
        if path is None:
            unnamed.append(layer.name)
            continue
        for variable in layer.weights:
            if isinstance(layer, wBiFPNAdd):
                short = path  # Keras 2 named the fusion weights after the layer
            elif isinstance(layer, keras.layers.DepthwiseConv2D) and variable.name == "kernel":
                short = "depthwise_kernel"  # Keras 2's name of the same kernel
            else:
                short = variable.name
            names.append((variable, f"{path}/{short}:0"))
    if unnamed:
        raise ValueError(f"{len(unnamed)} layers of the network have no counterpart in the original EfficientPose: "
                         + ", ".join(unnamed[:6]) + (" …" if len(unnamed) > 6 else ""))  # fmt: skip
    return names
