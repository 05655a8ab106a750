"""Shows what a generator feeds the network, and what one training step computes from it.

Images (the default): for every image two PNGs are written:

- ``IIII_raw.png``: the (6D-augmented) image at its own resolution with the ground-truth boxes
  from the mask and cuboids projected with the (augmented) pose;
- ``IIII_network.png``: the network input after preprocessing and colour augmentation, with
  everything decoded back from the training targets: positive anchors (thin), the boxes decoded
  from their regression targets, the centre points decoded from the translation targets and the
  cuboid projected with the targets' rotation and translation. If the target encoding is right,
  this image matches the raw one.

``--training-step``: one step of train.py's default (paper) recipe on the images named by
``--images`` (one batch, in that order), from the weights of ``--weights``, with drop-connect and
augmentation off so that it is deterministic. It writes, in the original EfficientPose's layout and
under the original's variable names (so that they compare with what its code computes):

- ``targets.npz``: ``image`` (the normalised network input), ``camera_parameters``,
  ``classification_target``, ``regression_target``, ``transformation_target`` (B, A, 9) = [r / π,
  t, is_symmetric, class, state], ``model_3d_points`` and ``image_path``;
- ``losses.json``: the three unweighted losses and the weighted total of the training-mode pass;
- ``gradients.npz``: d(total)/d(variable) of every trainable variable, before clipping;
- ``after_one_step.npz``: every variable after one optimiser step (trainable ones and the batch
  norms' moving statistics).

It is the tool for training that gives NaN or a stuck ADD: docs/training_step.md.

Command line::

    python debug.py [--out DIR] [--num-images K | --images ID,...] [--augment | --no-augment] [--seed S]
        linemod PATH --object-id N | occlusion PATH | bop PATH
    python debug.py --training-step --weights W --images ID,ID [--split train] [--out DIR]
        [--phi P] [--num-classes C] linemod PATH --object-id N | occlusion PATH | bop PATH

The options may also follow the dataset subcommand.
"""
import argparse
import collections
import json
import os
import sys

import cv2

from core import cli, outputs

cli.quiet_logs()

import numpy as np

import generators
from core import anchors as anchor_lib
from core.drawing import draw_box, draw_point, draw_pose, label_color
from core.geometry import cuboid_corners
from core.run_config import resolve_input_size
from weights.formats import check_model_file

# φ and the input size where neither the command line nor the training_info.json of --weights gives them.
SETTING_DEFAULTS = {"phi": 0, "num_classes": None, "input_size": lambda decided: resolve_input_size(decided["phi"])}
ANCHOR_COLOR = (200, 200, 200)
CENTER_COLOR = (255, 255, 0)

TRAINING_STEP_FILES = ("targets.npz", "losses.json", "gradients.npz", "after_one_step.npz")

WEIGHTS_HELP = ("--training-step: this project's .weights.h5 / .keras (φ and classes from the training_info.json "
                "beside it, or --phi / --num-classes) or the original's .h5")
TRAINING_STEP_HELP = ("write one training step of train.py's default (paper) recipe for the batch --images, from "
                      "--weights: targets.npz, losses.json, gradients.npz (before clipping) and after_one_step.npz, in "
                      "the original EfficientPose's layout and variable names; drop-connect and augmentation off. For "
                      "training that gives NaN or a stuck ADD (docs/training_step.md)")  # fmt: skip


def _add_options(parser, defaults=True):
    """The debug options; on subparsers without defaults so that they don't mask earlier values."""
    def default(value):
        return value if defaults else argparse.SUPPRESS

    parser.add_argument("--out", default=default("debug_output"),
                        help="output folder (default: debug_output); an existing one that this command did not "
                             "write is refused")
    parser.add_argument("--overwrite", action="store_true", default=default(False),
                        help="replace an existing --out folder whatever it holds")
    parser.add_argument("--num-images", type=cli.positive_int, default=default(5), help="images to write (default: 5)")
    parser.add_argument("--images", type=_image_ids, default=default(None), metavar="ID,ID,...",
                        help="image ids (the rgb/ file stems, e.g. 0003,0224; SCENE/STEM for BOP): the images "
                             "to draw instead of the first --num-images, or the batch of --training-step, in order")
    parser.add_argument("--augment", dest="augment", action="store_true", default=default(None),
                        help="apply 6D and colour augmentation (the default for the images, not for --training-step)")
    parser.add_argument("--no-augment", dest="augment", action="store_false", default=argparse.SUPPRESS,
                        help="no augmentation")
    parser.add_argument("--seed", type=cli.seed, default=default(0), help="augmentation seed (default: 0)")
    # φ and the input size set the network input of the images too; --weights and --num-classes are --training-step's.
    cli.add_model_options(parser, WEIGHTS_HELP, include=("weights", "phi", "num_classes", "input_size"),
                          required_weights=False, repeated=not defaults)  # fmt: skip
    parser.add_argument("--split", choices=("train", "test"), default=default("train"),
                        help="which split to read (default: train)")
    parser.add_argument("--training-step", action="store_true", default=default(False), help=TRAINING_STEP_HELP)


def _image_ids(text):
    ids = [item.strip() for item in text.split(",")]
    if not ids or not all(ids):
        raise argparse.ArgumentTypeError(f"expected comma-separated image ids (rgb/ file stems), got {text!r}")
    return ids


def build_parser():
    """The argument parser."""
    parser = cli.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="Training gives NaN or a stuck ADD? Write out one step and look at it (docs/training_step.md): "
               "python debug.py --training-step --weights W --images 0003,0224 --split train --no-augment "
               "--out DIR linemod PATH --object-id 8",
    )  # fmt: skip
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    _add_options(parser)
    subparsers = generators.add_dataset_subparsers(parser)
    for subparser in subparsers.choices.values():
        _add_options(subparser, defaults=False)
    return parser


def parse_args(argv=None):
    """Parses and checks the command line (see :func:`build_parser`)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.training_step:
        missing = [option for option, value in (("--weights W", args.weights), ("--images ID,ID", args.images))
                   if not value]  # fmt: skip
        if missing:
            parser.error(f"--training-step needs {' and '.join(missing)}: the weights to start from and the "
                         "image ids (rgb/ file stems) of the batch")  # fmt: skip
    elif args.weights or args.num_classes is not None:
        parser.error("--weights and --num-classes are options of --training-step")
    if args.augment is None:
        args.augment = not args.training_step
    return args


def check_inputs(args):
    """The cheap checks before TensorFlow loads (--out, --weights, its training_info.json); returns the settings."""
    cli.check_dataset_root(args)
    if args.training_step:
        outputs.check_output(args.out, is_previous_training_step, args.overwrite, option="--out")
        cli.check_keras_weights(args.weights, "debug.py --training-step")
        check_model_file(args.weights)
        config = cli.model_config(args.weights)
    else:
        outputs.check_output(args.out, is_previous_output, args.overwrite, option="--out")
        config = None
    return cli.resolve_settings(args, config, SETTING_DEFAULTS, verbose=args.verbose)[0]


def warn_repeated_ids(generator):
    """Warns of image ids that the split file lists more than once (train.py reads each as often as listed)."""
    ids, folder = getattr(generator, "image_ids", None), getattr(generator, "folder", None)
    repeated = sorted(image_id for image_id, count in collections.Counter(ids or ()).items() if count > 1)
    if repeated and folder is not None:
        from generators.linemod import SPLIT_FILES  # TensorFlow: generators import Keras, loaded by now
        split_path = os.path.join(folder, SPLIT_FILES[generator.train])
        shown = ", ".join(f"{image_id:04d}" for image_id in repeated[:10]) + (", ..." if len(repeated) > 10 else "")
        print(f"warning: {split_path} lists {len(repeated)} image id(s) more than once ({shown}); train.py reads "
              "each as often as it is listed", file=sys.stderr)  # fmt: skip


def draw_raw(sample, generator):
    """The augmented original-resolution image with boxes and cuboids from the annotations."""
    image = np.ascontiguousarray(sample["raw_image"]).copy()
    annotations = sample["annotations"]
    for k, label in enumerate(annotations["labels"]):
        color = label_color(label)
        name = generator.label_to_name(label)
        draw_box(image, annotations["bboxes"][k], color, thickness=1)
        corners = cuboid_corners(generator.models_info[int(label)])
        draw_pose(image, annotations["rotations"][k], annotations["translations"][k], sample["camera_matrix"],
                  corners, color, name)
    return image


def draw_network(sample, generator):
    """The network input with positive anchors, boxes, centres and poses decoded from the targets."""
    image = np.clip(sample["image"], 0, 255).astype(np.uint8)
    targets = sample["targets"]
    positive = np.nonzero(targets["regression"][:, -1] == anchor_lib.STATE_POSITIVE)[0]
    transformation = targets["transformation"][positive]
    boxes = anchor_lib.decode_box_deltas(generator.anchors[positive], targets["regression"][positive, :4])
    centers = anchor_lib.decode_translation(generator.translation_anchors[positive],
                                            transformation[:, anchor_lib.CENTER_OFFSET_COLUMNS])
    for anchor in generator.anchors[positive]:
        draw_box(image, anchor, ANCHOR_COLOR, thickness=1)
    # K of the resized image: focal lengths and principal point times the image scale.
    scale = sample["image_scale"]
    camera_matrix = np.diag([scale, scale, 1.0]) @ np.asarray(sample["camera_matrix"], dtype=np.float64)
    seen = set()
    for k in range(len(positive)):
        label = int(transformation[k, anchor_lib.CLASS_COLUMN])
        color = label_color(label)
        draw_point(image, centers[k], CENTER_COLOR, radius=2)
        key = (label, *np.round(transformation[k, anchor_lib.TRANSLATION_COLUMNS], 3))
        if key in seen:
            continue  # one cuboid and box per object: all its anchors decode to the same pose
        seen.add(key)
        name = f"{generator.label_to_name(label)}{' (sym)' if transformation[k, anchor_lib.SYMMETRIC_COLUMN] else ''}"
        draw_box(image, boxes[k], color, thickness=1)
        draw_pose(image, transformation[k, anchor_lib.ROTATION_COLUMNS], transformation[k, anchor_lib.TRANSLATION_COLUMNS],
                  camera_matrix, cuboid_corners(generator.models_info[label]), color, name)
    return image, len(positive)


def write_rgb(path, image):
    """Writes an RGB image (cv2 writes BGR)."""
    if not cv2.imwrite(path, cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")


DEBUG_IMAGE_SUFFIXES = ("_raw.png", "_network.png")


def is_previous_output(path):
    """A folder this command wrote: nothing but its ``NNNN_raw.png`` / ``NNNN_network.png`` images."""
    return os.path.isdir(path) and all(name.endswith(DEBUG_IMAGE_SUFFIXES) for name in os.listdir(path))


def is_previous_training_step(path):
    """A folder ``--training-step`` wrote: nothing but its four files."""
    return os.path.isdir(path) and set(os.listdir(path)) <= set(TRAINING_STEP_FILES)


# ------------------------------------------------------------------------------------------- --training-step


def run_training_step(args):
    """``--training-step``: writes the four files into ``args.out``; returns their paths (after :func:`check_inputs`)."""
    # Deferred (a command): --help and argument errors must not wait for TensorFlow.
    from generators.common import collate
    from training.step import (
        build_training_step_model,
        compute_training_step,
        image_indices,
        network_settings,
        original_layout_targets,
        paper_recipe_options,
    )
    from weights.names import original_variable_names

    settings = network_settings(args)
    extra = {} if settings["translation_scale"] is None else {"translation_scale": settings["translation_scale"]}
    generator = generators.create_generator(
        args, train=args.split == "train", phi=settings["phi"], input_size=settings["input_size"], seed=args.seed,
        six_dof_augmentation=args.augment, color_augmentation=args.augment, shuffle=False, **extra,
    )  # fmt: skip
    if settings["num_classes"] is None:
        settings["num_classes"] = generator.num_classes()
    if settings["num_classes"] != generator.num_classes():
        raise ValueError(f"--weights {args.weights} has {settings['num_classes']} classes, the dataset "
                         f"{generator.num_classes()} ({', '.join(generator.class_names)})")  # fmt: skip
    warn_repeated_ids(generator)
    indices = image_indices(generator, args.images, args.split)
    inputs, targets = collate([generator.load_sample(index) for index in indices])
    options = paper_recipe_options()
    training_model = build_training_step_model(args, settings, generator, options)
    names = original_variable_names(training_model, settings["original_file"])
    losses, gradients, logs = compute_training_step(training_model, inputs, targets)
    name_of = {id(variable): name for variable, name in names}
    trainable = training_model.trainable_variables
    unnamed = [variable.path for variable in trainable if id(variable) not in name_of]
    if unnamed:
        raise ValueError(f"trainable variables without an original name: {', '.join(unnamed[:6])}")
    gradient_arrays = {name_of[id(variable)]: (np.zeros(variable.shape, np.float32) if gradient is None
                                               else np.asarray(gradient, np.float32))
                       for variable, gradient in zip(trainable, gradients)}  # fmt: skip
    after = {name: np.asarray(variable.numpy(), np.float32) for variable, name in names}
    states = targets["classification"][..., -1]
    positives = [int(count) for count in (states == anchor_lib.STATE_POSITIVE).sum(axis=1)]
    report = {**losses, "loss_weights": dict(options.loss_weights), "positive_anchors_per_image": positives,
              "images": [generator.image_path(index) for index in indices],
              "train_on_batch": {key: float(value) for key, value in logs.items()}}  # fmt: skip
    with outputs.atomic_output(args.out, is_previous_training_step, args.overwrite, option="--out") as folder:
        os.makedirs(folder)
        np.savez(os.path.join(folder, "targets.npz"), **original_layout_targets(inputs, targets, generator, indices))
        with open(os.path.join(folder, "losses.json"), "w", encoding="utf-8") as file:
            json.dump(report, file, indent=2)
        np.savez(os.path.join(folder, "gradients.npz"), **gradient_arrays)
        np.savez(os.path.join(folder, "after_one_step.npz"), **after)
    _print_training_step(report, gradient_arrays, args)
    return [os.path.join(args.out, name) for name in TRAINING_STEP_FILES]


def _print_training_step(report, gradients, args):
    """The summary a user reads first: losses, positives, and where gradients are large or broken."""
    print(f"training step on {len(report['images'])} images ({', '.join(args.images)}): "
          f"{' + '.join(map(str, report['positive_anchors_per_image']))} positive anchors")  # fmt: skip
    print("  losses (training mode, unweighted): " + ", ".join(
        f"{key[5:]} {report[key]:.6g}" for key in ("loss_classification", "loss_regression", "loss_transformation"))
        + f"; weighted total {report['loss_total']:.6g}")  # fmt: skip
    for image, count in zip(report["images"], report["positive_anchors_per_image"]):
        if count == 0:
            print(f"  warning: {image} has no positive anchor: no box or pose is learned from it")
    norms = {name: float(np.linalg.norm(gradient.astype(np.float64))) for name, gradient in gradients.items()}
    broken = [name for name, norm in norms.items() if not np.isfinite(norm)]
    zero = sum(norm == 0.0 for norm in norms.values())
    print(f"  gradients: {len(norms)} trainable variables, {len(broken)} non-finite, {zero} all zero"
          + (f" (first non-finite: {', '.join(broken[:3])})" if broken else ""))  # fmt: skip
    largest = sorted((norm, name) for name, norm in norms.items() if np.isfinite(norm))[-3:][::-1]
    print("  largest gradient norms: " + ", ".join(f"{name} {norm:.3g}" for norm, name in largest))
    print(f"  -> {', '.join(os.path.join(args.out, name) for name in TRAINING_STEP_FILES)}")


def write_images(args, settings):
    """The default mode: the raw and network images; returns their paths (after :func:`check_inputs`)."""
    generator = generators.create_generator(
        args, train=args.split == "train", phi=settings["phi"], input_size=settings["input_size"],
        seed=args.seed, six_dof_augmentation=args.augment, color_augmentation=args.augment, shuffle=False,
    )  # fmt: skip
    warn_repeated_ids(generator)
    if args.images:
        from training.step import image_indices
        indices = image_indices(generator, args.images, args.split)
    else:
        indices = range(min(args.num_images, generator.size()))
    from training import coverage  # Keras: loaded with the generator by now
    coverage.print_report(generator)  # can the anchors see the objects? (the split, without augmentation)
    # Written beside the target and moved into place when complete: a failed run keeps the old output.
    with outputs.atomic_output(args.out, is_previous_output, args.overwrite, option="--out") as folder:
        os.makedirs(folder)
        written = []
        for image_index in indices:
            sample = generator.load_sample(image_index)
            raw_path, network_path = (os.path.join(folder, f"{image_index:04d}{end}") for end in DEBUG_IMAGE_SUFFIXES)
            write_rgb(raw_path, draw_raw(sample, generator))
            network_image, num_positive = draw_network(sample, generator)
            write_rgb(network_path, network_image)
            augmentation = sample["augmentation"]
            detail = f"angle {augmentation['angle']:.1f}°, scale {augmentation['scale']:.2f}" if augmentation else "no 6D"
            print(f"{generator.image_path(image_index)}: {len(sample['annotations']['labels'])} objects, "
                  f"{num_positive} positive anchors, {detail} -> "
                  f"{os.path.join(args.out, os.path.basename(raw_path))}, {os.path.join(args.out, os.path.basename(network_path))}")
            written += [raw_path, network_path]
    return [os.path.join(args.out, os.path.basename(path)) for path in written]


def main(argv=None):
    """Writes the debug images (or with ``--training-step`` its files) for ``argv``; returns the written paths."""
    args = parse_args(argv)
    settings = check_inputs(args)
    return run_training_step(args) if args.training_step else write_images(args, settings)


if __name__ == "__main__":
    cli.run(main)
