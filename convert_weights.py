"""Converts the original EfficientPose's Keras 2 HDF5 weights (ybkscht/EfficientPose) to this port.

Usage::

    python convert_weights.py ORIGINAL.h5 --phi 0 --num-classes 1 --output phi_0_linemod_cat.weights.h5
        [--dataset linemod --object-id 6 | --dataset occlusion] [--class-names a,b] [--object-ids 1,5]
        [--models-info PATH/models_info.yml]

It writes our ``.weights.h5`` and, beside it, the ``training_info.json`` from which evaluate.py,
inference.py and export.py rebuild the same network: the original BiFPN wiring, φ's input size,
translation scale 1000 (the original predicts t_z in metres for data in mm), the score threshold
and the object metadata.

The original's files come in two layouts, both read here: ``save_weights`` files, with one group per
layer at the root, and whole-model files (what its train.py's ModelCheckpoint writes, so every
published checkpoint), with the same groups under ``model_weights``. Either way the root (or
``model_weights``) carries the Keras 2 attributes ``keras_version`` and ``layer_names``, and each
layer group a ``weight_names`` list; those lists, not the HDF5 tree, say what is where.

Names are mapped by block (``ORIGINAL_LAYER_RULES``, ``ORIGINAL_SUBNET_RULES``); weights within a
layer keep their order, and every shape is checked. Loading is strict: every weight of the file must
find its layer and every layer of the network must receive its weights, except the in-graph ImageNet
Normalization (the original normalises outside the network; ``model`` sets the same statistics).
``skip_mismatch=True`` (train.py's fine-tuning from COCO EfficientDet files) loads what matches and
returns what it skipped.
"""
import argparse
import dataclasses
import os
import re

import cli
import run_config

cli.quiet_logs()

import numpy as np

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

# Layers of ours that no original file holds: the in-graph ImageNet normalisation.
NOT_IN_ORIGINAL_FILES = re.compile(r"backbone_normalization_\d+")

# The original's Occlusion-Linemod objects, in its class order (generators/occlusion.py).
ORIGINAL_OCCLUSION_OBJECT_IDS = (1, 5, 6, 8, 9, 10, 11, 12)


class WeightsFormatError(ValueError):
    """A weights file that cannot be read as asked: not HDF5, truncated, of another format, φ or class count."""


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
        return pointwise.shape[-1] // NUM_ANCHORS, pointwise.shape[-2]

    def phis(self):
        """The φ values whose BiFPN width matches the file's (φ 6 and 7 share theirs)."""
        import model as model_lib

        _, width = self.class_count_and_width()
        return [phi for phi, parameters in model_lib.PHI_PARAMETERS.items() if parameters.bifpn_width == width]

    def has_pose_heads(self):
        return "rotation_net_init_predict" in self.layers

    def describe(self):
        """'φ=0, 1 class, with pose heads', from the shapes."""
        num_classes, _ = self.class_count_and_width()
        phis = self.phis()
        phi_text = f"φ={phis[0]}" if len(phis) == 1 else ("φ=" + " or ".join(map(str, phis)) if phis else "an unknown φ")
        heads = "with pose heads" if self.has_pose_heads() else "without pose heads (EfficientDet)"
        return f"{phi_text}, {num_classes} class{'es' if num_classes != 1 else ''}, {heads}"


NUM_ANCHORS = 9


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
    import h5py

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
        WeightsFormatError: not HDF5, truncated, not the original's format, or a layer no rule maps.
    """
    import h5py

    if not os.path.isfile(path):
        raise WeightsFormatError(f"{path}: no such file")
    if not h5py.is_hdf5(path):
        raise WeightsFormatError(f"{path}: not an HDF5 file (expected the original's Keras 2 .h5 weights)")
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


@dataclasses.dataclass
class LoadReport:
    """What :func:`load_original_weights` did.

    Attributes:
        loaded (list[str]): our layers that received weights.
        mismatched (list[str]): layers skipped because the shapes differ (``skip_mismatch``).
        not_in_file (list[str]): our weighted layers the file does not hold (built fresh).
        not_in_model (list[str]): layers of the file our network does not have.
    """

    loaded: list
    mismatched: list
    not_in_file: list
    not_in_model: list


def load_original_weights(model, path, skip_mismatch=False):
    """Loads an original file into one of our models (built with ``original_bifpn_outputs=True``).

    Args:
        model (keras.Model): our training model (or any model with our layer names).
        path (str): the original file.
        skip_mismatch (bool): load what matches and report the rest (fine-tuning), instead of
            failing on the first difference.

    Returns:
        LoadReport: what was loaded and skipped.

    Raises:
        WeightsFormatError: see :func:`read_original_weights`; with ``skip_mismatch=False`` also any
            layer without weights, weights without a layer, or a shape difference, all listed, with
            what the file looks like (φ, classes, heads).
    """
    import model as model_lib

    original = read_original_weights(path)
    ours = {layer.name: layer for layer in model.layers if layer.weights}
    report = LoadReport([], [], [], sorted(set(original.layers) - set(ours)))
    assignments = {}
    for name, layer in ours.items():
        if name not in original.layers:
            if not NOT_IN_ORIGINAL_FILES.fullmatch(name):
                report.not_in_file.append(name)
            continue
        arrays = [array for _, array in original.layers[name]]
        expected = [tuple(weight.shape) for weight in layer.weights]
        if [array.shape for array in arrays] != expected:
            report.mismatched.append(f"{name}: file {[a.shape for a in arrays]}, network {expected}")
            continue
        assignments[name] = arrays
    problems = report.mismatched + report.not_in_file + report.not_in_model
    if problems and not skip_mismatch:
        raise WeightsFormatError(_mismatch_message(path, original, model, report))
    for name, arrays in assignments.items():
        model_lib.set_layer_weights(ours[name], arrays)
        report.loaded.append(name)
    return report


def _mismatch_message(path, original, model, report):
    lines = [f"{path}: the original weights do not fit this network (the file looks like {original.describe()})."]
    for title, items in (("shapes differ", report.mismatched), ("layers missing from the file", report.not_in_file),
                         ("layers of the file the network lacks", report.not_in_model)):  # fmt: skip
        if items:
            shown = ", ".join(items[:8]) + (f", … ({len(items) - 8} more)" if len(items) > 8 else "")
            lines.append(f"  {title} ({len(items)}): {shown}")
    lines.append("  Pass the --phi and --num-classes the file was trained with.")
    return "\n".join(lines)


def build_converted_model(path, phi, num_classes, score_threshold=run_config.DEFAULT_SCORE_THRESHOLD, **build_options):
    """Builds our network with the original's wiring and loads an original file into it (strict).

    Args:
        path (str): the original file.
        phi (int): φ of the file.
        num_classes (int): its class count.
        score_threshold (float): of the prediction model.
        **build_options: more ``model.build_EfficientPose`` arguments (e.g. ``input_size``).

    Returns:
        tuple[keras.Model, keras.Model]: training and prediction models.

    Raises:
        WeightsFormatError: the file is not the original's or is of another φ / class count.
    """
    import model as model_lib

    original = read_original_weights(path)  # format errors before a network is built
    file_classes, file_width = original.class_count_and_width()
    expected_width = model_lib.PHI_PARAMETERS[phi].bifpn_width
    if file_classes is not None and (file_classes != num_classes or file_width != expected_width):
        raise WeightsFormatError(
            f"{path}: the file looks like {original.describe()}, but φ={phi} with {num_classes} "
            f"class{'es' if num_classes != 1 else ''} was asked for; pass --phi and --num-classes to match the file"
        )
    training_model, prediction_model = model_lib.build_EfficientPose(
        phi, num_classes, score_threshold=score_threshold, original_bifpn_outputs=True,
        pose_heads=original.has_pose_heads(), **build_options)  # fmt: skip
    load_original_weights(training_model, path)
    return training_model, prediction_model


def converted_training_info(phi, num_classes, input_size, class_names=None, object_ids=None, symmetric=None,
                            models_info_path=None, source=None):  # fmt: skip
    """The run configuration of a converted model: the original's conventions throughout (its
    translation scale and score threshold are this project's defaults)."""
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


def _object_metadata(args):
    """class names, object ids, symmetry flags from the options and the original's conventions."""
    from generators.files import LINEMOD_OBJECT_NAMES, LINEMOD_SYMMETRIC_OBJECTS

    if args.object_ids:
        object_ids = [int(value) for value in args.object_ids.split(",")]
    elif args.dataset == "occlusion":
        object_ids = list(ORIGINAL_OCCLUSION_OBJECT_IDS)
    elif args.dataset == "linemod":
        object_ids = [args.object_id]
    else:
        object_ids = None
    if object_ids is not None and len(object_ids) != args.num_classes:
        raise WeightsFormatError(f"--object-ids: {len(object_ids)} ids for --num-classes {args.num_classes}")
    if args.class_names:
        class_names = args.class_names.split(",")
        if len(class_names) != args.num_classes:
            raise WeightsFormatError(f"--class-names: {len(class_names)} names for --num-classes {args.num_classes}")
    elif object_ids is not None:
        class_names = [LINEMOD_OBJECT_NAMES.get(object_id, f"object_{object_id}") for object_id in object_ids]
    else:
        class_names = None
    symmetric = [object_id in LINEMOD_SYMMETRIC_OBJECTS for object_id in object_ids] if object_ids else None
    return class_names, object_ids, symmetric


def build_parser():
    parser = argparse.ArgumentParser(
        description="Convert the original EfficientPose's Keras 2 .h5 weights to this port's .weights.h5 "
                    "(and write the training_info.json that evaluate.py, inference.py and export.py read).")  # fmt: skip
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    parser.add_argument("weights", help="the original's .h5 file (save_weights or whole-model layout)")
    parser.add_argument("--phi", type=int, required=True, choices=range(8), metavar="{0..7}",
                        help="φ the file was trained with (the published Linemod/Occlusion files are φ=0)")
    parser.add_argument("--num-classes", type=int, required=True,
                        help="class count of the file: 1 for a Linemod object, 8 for Occlusion")
    parser.add_argument("--output", required=True, help="the .weights.h5 to write; training_info.json goes beside it")
    parser.add_argument("--dataset", choices=("linemod", "occlusion"),
                        help="fill the object metadata from the original's conventions: Linemod (with --object-id) "
                             "or Occlusion (its 8 objects 1, 5, 6, 8, 9, 10, 11, 12 in its class order)")
    parser.add_argument("--object-id", type=int, help="Linemod object id of a --dataset linemod file, e.g. 8 (driller)")
    parser.add_argument("--object-ids", help="comma-separated dataset object ids, one per class, in class order")
    parser.add_argument("--class-names", help="comma-separated class names, one per class")
    parser.add_argument("--models-info", help="the dataset's models_info file (diameters, symmetries) for evaluation")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing --output (and its training_info.json) that this command did not write")
    return parser


def main(argv=None):
    """Command-line entry point; returns 0 on success."""
    args = build_parser().parse_args(argv)
    if args.dataset == "linemod" and args.object_id is None and not args.object_ids:
        raise SystemExit("--dataset linemod needs --object-id (the Linemod object the file was trained on)")
    if not args.output.endswith(".weights.h5"):
        raise SystemExit(f"--output {args.output}: must end with .weights.h5")
    import outputs

    try:
        outputs.check_output(args.output, overwrite=args.overwrite)
        info_path = os.path.join(os.path.dirname(os.path.abspath(args.output)), run_config.FILENAME)
        outputs.check_output(info_path, overwrite=args.overwrite, option="training_info.json beside --output")
        class_names, object_ids, symmetric = _object_metadata(args)
        original = read_original_weights(args.weights)
    except (outputs.OutputError, WeightsFormatError) as error:
        raise SystemExit(str(error)) from error
    layout = "whole-model" if original.whole_model else "save_weights"
    print(f"{args.weights}: original EfficientPose weights (Keras {original.keras_version}, {layout} layout), "
          f"{original.describe()}")  # fmt: skip
    try:
        training_model, _ = build_converted_model(args.weights, args.phi, args.num_classes)
    except WeightsFormatError as error:
        raise SystemExit(str(error)) from error
    input_size = int(training_model.inputs[0].shape[1])
    with outputs.atomic_output(args.output, overwrite=args.overwrite) as staged:
        training_model.save_weights(staged)
    info = converted_training_info(args.phi, args.num_classes, input_size, class_names, object_ids, symmetric,
                                   os.path.abspath(args.models_info) if args.models_info else None,
                                   os.path.abspath(args.weights))  # fmt: skip
    info.write(info_path)
    print(f"wrote {args.output} and {info_path}")
    return 0


if __name__ == "__main__":
    cli.run(main)
