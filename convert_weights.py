"""Converts the original EfficientPose's Keras 2 HDF5 weights (ybkscht/EfficientPose) to this port.

Usage::

    python convert_weights.py ORIGINAL.h5 --phi 0 --num-classes 1 --output phi_0_linemod_cat.weights.h5
        [--dataset linemod --object-id 6 | --dataset occlusion] [--class-names a,b] [--object-ids 1,5]
        [--models-info PATH/models_info.yml]

It writes our ``.weights.h5`` and, beside it, the ``training_info.json`` from which evaluate.py,
inference.py and export.py rebuild the same network: the original BiFPN wiring, φ's input size,
translation scale 1000 (the original predicts t_z in metres for data in mm), the score threshold
and the object metadata.

The reading and name mapping live in ``weights.original``, the strict loading in
``weights.loading`` and the network with the original's wiring in ``weights.convert``
(weights/README.md); this command only resolves the options and writes the two files.
"""
import argparse
import os

from core import cli

cli.quiet_logs()

from core import run_config
from weights.original import (
    ORIGINAL_OCCLUSION_OBJECT_IDS,
    WeightsFormatError,
    converted_training_info,
    read_original_weights,
)


def _object_metadata(args):
    """class names, object ids, symmetry flags from the options and the original's conventions."""
    from generators.files import LINEMOD_OBJECT_NAMES, LINEMOD_SYMMETRIC_OBJECTS

    if args.object_ids:
        object_ids = args.object_ids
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


def _id_list(text):
    """``--object-ids 1,5,6`` -> [1, 5, 6], each a positive integer."""
    try:
        ids = [int(value) for value in text.split(",")]
    except ValueError:
        ids = []
    if not ids or min(ids) < 1:
        raise argparse.ArgumentTypeError(f"expected comma-separated positive integer ids, got {text!r}")
    return ids


def build_parser():
    """The argument parser."""
    parser = cli.ArgumentParser(
        description="Convert the original EfficientPose's Keras 2 .h5 weights to this port's .weights.h5 "
                    "(and write the training_info.json that evaluate.py, inference.py and export.py read).")  # fmt: skip
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    parser.add_argument("weights", help="the original's .h5 file (save_weights or whole-model layout)")
    parser.add_argument("--phi", type=int, required=True, choices=range(8), metavar="{0..7}",
                        help="φ the file was trained with (the published Linemod/Occlusion files are φ=0)")
    parser.add_argument("--num-classes", type=cli.positive_int, required=True,
                        help="class count of the file: 1 for a Linemod object, 8 for Occlusion")
    parser.add_argument("--output", required=True, help="the .weights.h5 to write; training_info.json goes beside it")
    parser.add_argument("--dataset", choices=("linemod", "occlusion"),
                        help="fill the object metadata from the original's conventions: Linemod (with --object-id) "
                             "or Occlusion (its 8 objects 1, 5, 6, 8, 9, 10, 11, 12 in its class order)")
    parser.add_argument("--object-id", type=cli.positive_int, help="Linemod object id of a --dataset linemod file, e.g. 8 (driller)")
    parser.add_argument("--object-ids", type=_id_list, metavar="ID,ID",
                        help="comma-separated dataset object ids, one per class, in class order")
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
    from core import outputs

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
    from weights.convert import build_converted_model  # builds the network: Keras, after the checks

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
