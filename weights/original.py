"""The original EfficientPose's Keras 2 HDF5 weights (ybkscht/EfficientPose): reading and naming.

The original's files come in two layouts, both read here: ``save_weights`` files, with one group per
layer at the root, and whole-model files (what its train.py's ModelCheckpoint writes, so every
published checkpoint), with the same groups under ``model_weights``. Either way the root (or
``model_weights``) carries the Keras 2 attributes ``keras_version`` and ``layer_names``, and each
layer group a ``weight_names`` list; those lists, not the HDF5 tree, say what is where.

Names are mapped by block (``ORIGINAL_LAYER_RULES``, ``ORIGINAL_SUBNET_RULES``); weights within a
layer keep their order. This module only reads: ``weights.loading.load_original_weights`` puts the
arrays into a network, checking every shape, and ``weights.convert.build_converted_model`` builds
the network with the original's wiring first.

Example:
    >>> original = read_original_weights("phi_0_linemod_best_ADD.h5")  # doctest: +SKIP
    >>> original.describe()  # doctest: +SKIP
    'φ=0, 1 class, with pose heads'
"""
import dataclasses
import os
import re

import h5py
import numpy as np

from core import run_config
from core.anchors import NUM_ANCHORS_PER_LOCATION
from core.config import PHI_PARAMETERS
from weights.formats import ModelFormatError, check_model_file

# Layer groups of the original's training model whose weights come under one group per subnet
# (its subnets are Keras sub-models); the others hold one layer each.
ORIGINAL_SUBNETS = ("class_net", "box_net", "rotation_net", "translation_net")

# (pattern of an original layer name, our layer name) for layers outside the subnets. The backbone
# (stem_*, block*, top_*) has the same names in keras.applications and in qubvel's EfficientNet.
ORIGINAL_LAYER_RULES = (
    (r"(stem_\w+|block\d+[a-z]_\w+|top_\w+)", r"\1"),
    (r"resample_p6/conv2d", "resample_p6_conv"),
    (r"resample_p6/bn", "resample_p6_bn"),
    # The first BiFPN cell resamples C3..C5 per edge: resample_0_<level - 3>_<op>.
    (r"fpn_cells/cell_0/fnode(\d+)/resample_0_(\d)_\d+/conv2d", lambda m: f"bifpn0_node{m[1]}_input_p{int(m[2]) + 3}_conv"),
    (r"fpn_cells/cell_0/fnode(\d+)/resample_0_(\d)_\d+/bn", lambda m: f"bifpn0_node{m[1]}_input_p{int(m[2]) + 3}_bn"),
    (r"fpn_cells/cell_(\d+)/fnode(\d+)/add", r"bifpn\1_node\2_add"),
    (r"fpn_cells/cell_(\d+)/fnode(\d+)/op_after_combine\d+/conv", r"bifpn\1_node\2_conv"),
    (r"fpn_cells/cell_(\d+)/fnode(\d+)/op_after_combine\d+/bn", r"bifpn\1_node\2_bn"),
)

# (pattern of a layer inside an original subnet, our layer name). The original names its norms
# <conv>-bn-<level> / <conv>-gn-<level> and its iterative norms sub-<step>-<conv>-gn-<level>.
ORIGINAL_SUBNET_RULES = (
    (r"class-(\d+)", r"class_net_conv\1"),
    (r"class-predict", "class_net_predict"),
    (r"class-(\d+)-bn-(\d)", r"class_net_\1_norm_p\2"),
    (r"box-(\d+)", r"box_net_conv\1"),
    (r"box-predict", "box_net_predict"),
    (r"box-(\d+)-bn-(\d)", r"box_net_\1_norm_p\2"),
    (r"rotation-(\d+)", r"rotation_net_conv\1"),
    (r"rotation-init-predict", "rotation_net_init_predict"),
    (r"rotation-(\d+)-gn-(\d)", r"rotation_net_\1_norm_p\2"),
    (r"iterative-rotation-sub-(\d+)", r"rotation_net_iter_conv\1"),
    (r"iterative-rotation-sub-predict", "rotation_net_iter_predict"),
    (r"iterative-rotation-sub-(\d+)-(\d+)-gn-(\d)", r"rotation_net_iter\1_\2_norm_p\3"),
    (r"translation-(\d+)", r"translation_net_conv\1"),
    (r"translation-xy-init-predict", "translation_net_init_xy"),
    (r"translation-z-init-predict", "translation_net_init_z"),
    (r"translation-(\d+)-gn-(\d)", r"translation_net_\1_norm_p\2"),
    (r"iterative-translation-sub-(\d+)", r"translation_net_iter_conv\1"),
    (r"iterative-translation-xy-sub-predict", "translation_net_iter_xy"),
    (r"iterative-translation-z-sub-predict", "translation_net_iter_z"),
    (r"iterative-translation-sub-(\d+)-(\d+)-gn-(\d)", r"translation_net_iter\1_\2_norm_p\3"),
)

# Layers of ours that no original file holds: the in-graph ImageNet normalisation (the original
# normalises outside the network; ``model`` sets the same statistics).
NOT_IN_ORIGINAL_FILES = re.compile(r"backbone_normalization_\d+")

# The original's Occlusion-Linemod objects, in its class order (generators/occlusion.py).
ORIGINAL_OCCLUSION_OBJECT_IDS = (1, 5, 6, 8, 9, 10, 11, 12)


class WeightsFormatError(ValueError):
    """A weights file that cannot be read as asked: not HDF5, truncated, of another format, φ or class count."""


def phis_of_bifpn_width(width):
    """The φ values whose BiFPN has ``width`` channels, lowest first (φ 6 and 7 share theirs).

    Args:
        width (int): a BiFPN width, e.g. 64.

    Returns:
        list[int]: e.g. ``[0]`` for 64, ``[]`` for a width no φ has.
    """
    return [phi for phi, parameters in sorted(PHI_PARAMETERS.items()) if parameters.bifpn_width == width]


@dataclasses.dataclass
class OriginalWeights:
    """The layers of an original file.

    Attributes:
        path (str): the file.
        layers (dict[str, list[tuple[str, np.ndarray]]]): our layer name -> (original weight
            name, array) in the original's order.
        keras_version (str): the Keras that wrote it.
        whole_model (bool): the layers sat under ``model_weights``.
    """

    path: str
    layers: dict
    keras_version: str
    whole_model: bool

    def class_count_and_width(self):
        """(num_classes, BiFPN width) from the class head's pointwise kernel, or (None, None)."""
        weights = self.layers.get("class_net_predict")
        if not weights:
            return None, None
        pointwise = weights[1][1]
        return pointwise.shape[-1] // NUM_ANCHORS_PER_LOCATION, pointwise.shape[-2]

    def phis(self):
        """The φ values whose BiFPN width matches the file's (φ 6 and 7 share theirs)."""
        _, width = self.class_count_and_width()
        return phis_of_bifpn_width(width)

    def has_pose_heads(self):
        return "rotation_net_init_predict" in self.layers

    def describe(self):
        """'φ=0, 1 class, with pose heads', from the shapes."""
        num_classes, _ = self.class_count_and_width()
        phis = self.phis()
        phi_text = f"φ={phis[0]}" if len(phis) == 1 else ("φ=" + " or ".join(map(str, phis)) if phis else "an unknown φ")
        heads = "with pose heads" if self.has_pose_heads() else "without pose heads (EfficientDet)"
        return f"{phi_text}, {num_classes} class{'es' if num_classes != 1 else ''}, {heads}"


def _text(value):
    return value.decode("utf8") if isinstance(value, bytes) else str(value)


def _open_layer_root(file):
    """The group holding 'layer_names' (the root, or 'model_weights' of a whole-model file)."""
    if "layer_names" in file.attrs:
        return file, False
    if "model_weights" in file and "layer_names" in file["model_weights"].attrs:
        return file["model_weights"], True
    return None, False


def is_original_weights_file(path):
    """True for a Keras 2 HDF5 file of the original EfficientPose or EfficientDet (either layout).

    Args:
        path (str): any file.

    Returns:
        bool: False for anything else, including this project's Keras 3 ``.weights.h5``.
    """
    if not os.path.isfile(path) or not h5py.is_hdf5(path):
        return False
    try:
        with h5py.File(path, "r") as file:
            root, _ = _open_layer_root(file)
            if root is None or not _text(root.attrs.get("keras_version", "3")).startswith("2"):
                return False
            # keras.applications' EfficientNet files are Keras 2 HDF5 too, but hold no BiFPN.
            names = [_text(name) for name in root.attrs["layer_names"]]
            return any(name.startswith("fpn_cells/") or name in ORIGINAL_SUBNETS for name in names)
    except OSError:
        return False


def port_layer_name(original_name, subnet=None):
    """Our layer name for an original layer (or a layer inside an original subnet).

    Args:
        original_name (str): e.g. ``fpn_cells/cell_1/fnode4/op_after_combine9/bn``, or, with
            ``subnet``, the sub-layer's own name, e.g. ``class-0-bn-3``.
        subnet (str | None): the original subnet group the layer belongs to.

    Returns:
        str | None: our name, or None when no rule matches.
    """
    rules = ORIGINAL_SUBNET_RULES if subnet else ORIGINAL_LAYER_RULES
    for pattern, replacement in rules:
        match = re.fullmatch(pattern, original_name)
        if match:
            return replacement(match) if callable(replacement) else match.expand(replacement)
    return None


def read_original_weights(path):
    """Reads an original file into our layer names.

    Args:
        path (str): a Keras 2 HDF5 file of the original (either layout).

    Returns:
        OriginalWeights: the layers.

    Raises:
        WeightsFormatError: not HDF5 (a ``.keras`` archive is named so), truncated (the file's and its
            header's sizes given), not the original's format, or a layer no rule maps.
    """
    if not os.path.isfile(path):
        raise WeightsFormatError(f"{path}: no such file")
    try:
        check_model_file(path, "hdf5")
    except ModelFormatError as error:
        raise WeightsFormatError(str(error)) from error
    try:
        with h5py.File(path, "r") as file:
            root, whole_model = _open_layer_root(file)
            if root is None:
                raise WeightsFormatError(
                    f"{path}: an HDF5 file without Keras 2 'layer_names': neither the original's weights nor a "
                    "whole-model file (this project's own .weights.h5 files load without conversion)"
                )
            layers = {}
            for group_name in (_text(name) for name in root.attrs["layer_names"]):
                group = root[group_name]
                for weight_name in (_text(name) for name in group.attrs.get("weight_names", [])):
                    ours = _port_name_of_weight(group_name, weight_name)
                    if ours is None:
                        raise WeightsFormatError(
                            f"{path}: layer {group_name!r} (weight {weight_name!r}) has no counterpart in this port"
                        )
                    layers.setdefault(ours, []).append((weight_name, np.asarray(group[weight_name])))
            version = _text(root.attrs.get("keras_version", "?"))
    except OSError as error:
        raise WeightsFormatError(f"{path}: unreadable or truncated HDF5 file ({error})") from error
    return OriginalWeights(os.fspath(path), layers, version, whole_model)


def _port_name_of_weight(group_name, weight_name):
    if group_name not in ORIGINAL_SUBNETS:
        return port_layer_name(group_name)
    # e.g. rotation_net/iterative_rotation_subnet/iterative_rotation_subnet/iterative-rotation-sub-0/bias:0
    sublayer = weight_name.rsplit("/", 2)[-2]
    return port_layer_name(sublayer, subnet=group_name)


def converted_training_info(phi, num_classes, input_size, class_names=None, object_ids=None, symmetric=None,
                            models_info_path=None, source=None):  # fmt: skip
    """The run configuration of a converted model: the original's conventions throughout (its
    translation scale and score threshold are this project's defaults).

    Args:
        phi (int): φ of the file.
        num_classes (int): its class count.
        input_size (int): the network input side.
        class_names (list[str] | None): one per class (default ``class_<n>``).
        object_ids (list[int] | None): dataset object ids in class order (default 0..n-1).
        symmetric (list[bool] | None): symmetry flags (default none symmetric).
        models_info_path (str | None): the dataset's models_info file.
        source (str | None): the original file converted.

    Returns:
        core.run_config.RunConfig: to write as ``training_info.json``.
    """
    return run_config.RunConfig(
        phi=phi,
        input_size=input_size,
        num_classes=num_classes,
        class_names=list(class_names) if class_names else [f"class_{index}" for index in range(num_classes)],
        object_ids=list(object_ids) if object_ids else list(range(num_classes)),
        symmetric=list(symmetric) if symmetric else [False] * num_classes,
        models_info_path=models_info_path,
        original_bifpn_outputs=True,
        converted_from=source,
    )
