"""Writes images that show what a generator feeds the network, for eyeballing a dataset.

For every image two PNGs are written:

- ``IIII_raw.png``: the (6D-augmented) image at its own resolution with the ground-truth boxes
  from the mask and cuboids projected with the (augmented) pose;
- ``IIII_network.png``: the network input after preprocessing and colour augmentation, with
  everything decoded back from the training targets: positive anchors (thin), the boxes decoded
  from their regression targets, the centre points decoded from the translation targets and the
  cuboid projected with the targets' rotation and translation. If the target encoding is right,
  this image matches the raw one.

Command line::

    python debug.py [--out DIR] [--num-images K] [--augment | --no-augment] [--seed S]
        linemod PATH --object-id N | occlusion PATH | bop PATH

The options may also follow the dataset subcommand.
"""
import argparse
import os

import cv2

import cli
import outputs

cli.quiet_logs()

import numpy as np

import anchors as anchor_lib
import generators
from geometry import cuboid_corners
from visualization import draw_box, draw_point, draw_pose, label_color

ANCHOR_COLOR = (200, 200, 200)
CENTER_COLOR = (255, 255, 0)


def _add_options(parser, defaults=True):
    """The debug options; on subparsers without defaults so that they don't mask earlier values."""
    def default(value):
        return value if defaults else argparse.SUPPRESS

    parser.add_argument("--out", default=default("debug_output"),
                        help="output folder (default: debug_output); an existing one that this command did not "
                             "write is refused")
    parser.add_argument("--overwrite", action="store_true", default=default(False),
                        help="replace an existing --out folder whatever it holds")
    parser.add_argument("--num-images", type=int, default=default(5), help="images to write (default: 5)")
    parser.add_argument("--augment", dest="augment", action="store_true", default=default(True),
                        help="apply 6D and colour augmentation (default)")
    parser.add_argument("--no-augment", dest="augment", action="store_false", default=argparse.SUPPRESS,
                        help="show the data without augmentation")
    parser.add_argument("--seed", type=int, default=default(0), help="augmentation seed (default: 0)")
    parser.add_argument("--phi", type=int, default=default(0), choices=range(8), metavar="{0..7}",
                        help="EfficientPose φ: the input size (default: 0)")
    parser.add_argument("--input-size", type=int, default=default(None), help="explicit input size, overrides --phi")
    parser.add_argument("--split", choices=("train", "test"), default=default("train"),
                        help="which split to read (default: train)")


def build_parser():
    """The argument parser."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    _add_options(parser)
    subparsers = generators.add_dataset_subparsers(parser)
    for subparser in subparsers.choices.values():
        _add_options(subparser, defaults=False)
    return parser


def scaled_camera_matrix(camera_matrix, image_scale):
    """K of the resized image: focal lengths and principal point times image_scale."""
    return np.diag([image_scale, image_scale, 1.0]) @ np.asarray(camera_matrix, dtype=np.float64)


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
    camera_matrix = scaled_camera_matrix(sample["camera_matrix"], sample["image_scale"])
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


def main(argv=None):
    """Writes the debug images; returns the list of written paths.

    Args:
        argv (list[str] | None): command line (default: ``sys.argv[1:]``).
    """
    args = build_parser().parse_args(argv)
    outputs.check_output(args.out, is_previous_output, args.overwrite, option="--out")
    generator = generators.create_generator(
        args, train=args.split == "train", phi=args.phi, input_size=args.input_size, seed=args.seed,
        six_dof_augmentation=args.augment, color_augmentation=args.augment, shuffle=False,
    )  # fmt: skip
    # Written beside the target and moved into place when complete: a failed run keeps the old output.
    with outputs.atomic_output(args.out, is_previous_output, args.overwrite, option="--out") as folder:
        os.makedirs(folder)
        written = []
        for image_index in range(min(args.num_images, generator.size())):
            sample = generator.load_sample(image_index)
            raw_path = os.path.join(folder, f"{image_index:04d}_raw.png")
            network_path = os.path.join(folder, f"{image_index:04d}_network.png")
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


if __name__ == "__main__":
    cli.run(main)
