"""Anchor coverage before training: can the anchors see the objects of every class?

An object is learned from the anchors that compute_targets makes positive for it. Every box gets at
least its best anchor (``core.anchors.assign_anchors``' fallback), even below IoU 0.5, but an object
that reaches no anchor at IoU >= 0.5 is learned from one poorly fitting anchor and is found badly at
test time. The anchor sizes are the paper's (32 px at P3 to 512 px at P7, times 2^0, 2^(1/3),
2^(2/3)) and are not configurable, so objects much smaller than 32 px in the network input are what
goes wrong in practice: a custom dataset rendered far away, or a small input size.

:func:`print_report` reads up to :data:`MAX_IMAGES` images of a generator through its own
``load_sample`` without augmentation (what the network is fed), and prints one line per class:

- the object size in the network input: sqrt(w * h) of the box compute_targets receives, in input
  pixels counted as the anchor IoU counts them (inclusive, +1); median and range;
- the share of instances that reach an anchor at IoU >= 0.5 (``POSITIVE_IOU``, the same inclusive
  float64 IoU as compute_targets), and the number that rely on the fallback anchor only;
- the positive anchors per instance (median), as compute_targets assigns them, fallback included;
- the median depth (``translations[:, 2]``, dataset unit).

A class with fewer than :data:`MIN_MATCHED_SHARE` of its instances matched gets a warning with the
two fixes and their numbers: the ``--input-size`` (a multiple of 128) at which its median object
would be :data:`TARGET_OBJECT_SIZE` px, and the depth up to which objects are that large at the
current input size (size is proportional to 1 / depth).

NumPy only (the generator brings its own imports); a few seconds for :data:`MAX_IMAGES` images.

Example:
    >>> from training import coverage  # doctest: +SKIP
    >>> stats, warnings = coverage.print_report(train_generator)  # doctest: +SKIP
"""
import math
import sys

import numpy as np

from core import anchors as anchor_lib
from core.cli import INPUT_SIZE_MULTIPLE
from generators.common import input_boxes

# Images read, evenly spread over the split when it has more: 10-50 ms each at 512 px (one to eight
# objects, 2 CPU cores), and enough instances per class for shares within a few percent.
MAX_IMAGES = 200
MIN_MATCHED_SHARE = 0.9  # below this share of instances matched at IoU >= 0.5, a class is warned about
# The median object size (px) the advice aims at: the smallest anchor is 32 px; a margin above it for
# boxes that are not square, or that a median hides (on the LM-O sample at input 256, classes of
# median 22-26 px had 30-58% matched, 33-34 px 77-100%, 40 px and more 100%).
TARGET_OBJECT_SIZE = 40.0
SMALLEST_ANCHOR = anchor_lib.ANCHOR_SIZES[0]
LARGEST_ANCHOR = anchor_lib.ANCHOR_SIZES[-1] * max(anchor_lib.ANCHOR_SCALES)
RECORD_KEYS = ("labels", "sizes", "best_iou", "positives", "depths")


def box_sizes(boxes):
    """sqrt(w * h) of inclusive boxes in pixels, +1 per side as the anchor IoU counts them."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.sqrt((boxes[:, 2] - boxes[:, 0] + 1.0) * (boxes[:, 3] - boxes[:, 1] + 1.0))


def image_instances(boxes, anchors, states=None):
    """Per instance of one image: size, best anchor IoU and positive anchors.

    Args:
        boxes (np.ndarray): (N, 4) inclusive input-pixel boxes (``generators.common.input_boxes``).
        anchors (np.ndarray): (A, 4) the generator's anchors.
        states (np.ndarray | None): (A,) the anchor states of the image's targets; None computes
            them as compute_targets does (``assign_anchors``).

    Returns:
        dict[str, np.ndarray]: ``sizes`` (N,) px, ``best_iou`` (N,) the highest IoU with any anchor,
        ``positives`` (N,) the positive anchors whose targets are this instance's (fallback included).
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if len(boxes) == 0:
        return {"sizes": np.zeros(0), "best_iou": np.zeros(0), "positives": np.zeros(0, dtype=np.int64)}
    iou = anchor_lib.compute_iou(boxes, anchors, dtype=np.float64, pixel_offset=1.0)
    matched, computed_states = anchor_lib.assign_anchors(iou)
    states = computed_states if states is None else np.asarray(states)
    # An anchor's targets are those of its best-IoU box (``matched``), fallback anchors included.
    positives = np.bincount(matched[states == anchor_lib.STATE_POSITIVE], minlength=len(boxes))
    return {"sizes": box_sizes(boxes), "best_iou": iou.max(axis=1), "positives": positives}


def image_indices(num_images, max_images=MAX_IMAGES):
    """All images, or ``max_images`` of them evenly spread (deterministic)."""
    if num_images <= max_images:
        return np.arange(num_images)
    return np.unique(np.linspace(0, num_images - 1, max_images).round().astype(np.int64))


def collect(generator, max_images=MAX_IMAGES):
    """Every instance of up to ``max_images`` images, as the generator feeds them without augmentation.

    Returns:
        tuple[dict[str, np.ndarray], int]: the instances (``RECORD_KEYS``: ``labels``, ``sizes`` px,
        ``best_iou``, ``positives``, ``depths``) and the number of images read.
    """
    indices = image_indices(generator.size(), max_images)
    parts = {key: [] for key in RECORD_KEYS}
    for index in indices:
        sample = generator.load_sample(int(index), six_dof_augmentation=False, color_augmentation=False)
        annotations = sample["annotations"]
        boxes = input_boxes(annotations["bboxes"], sample["image_scale"])
        instances = image_instances(boxes, generator.anchors, sample["targets"]["regression"][:, -1])
        parts["labels"].append(np.asarray(annotations["labels"], dtype=np.int64).reshape(-1))
        parts["depths"].append(np.asarray(annotations["translations"], dtype=np.float64).reshape(-1, 3)[:, 2])
        for key in ("sizes", "best_iou", "positives"):
            parts[key].append(instances[key])
    records = {key: np.concatenate(values) if values else np.zeros(0) for key, values in parts.items()}
    records["labels"] = records["labels"].astype(np.int64)
    return records, len(indices)


def summarize(records, num_classes, positive_iou=anchor_lib.POSITIVE_IOU):
    """Per-class statistics of :func:`collect`'s instances.

    Returns:
        list[dict]: per class index: ``instances``, ``size_median``, ``size_min``, ``size_max`` (px),
        ``matched_share`` (share with an anchor at IoU >= ``positive_iou``), ``fallback_only``
        (count without one), ``positives_median``, ``depth_median``, and the arrays ``sizes``,
        ``depths``, ``matched`` of its instances (for the advice). None values for a class
        without instances.
    """
    stats = []
    for label in range(num_classes):
        chosen = records["labels"] == label
        sizes, depths = records["sizes"][chosen], records["depths"][chosen]
        matched = records["best_iou"][chosen] >= positive_iou
        count = int(chosen.sum())
        stats.append({
            "label": label, "instances": count, "sizes": sizes, "depths": depths, "matched": matched,
            "size_median": float(np.median(sizes)) if count else None,
            "size_min": float(sizes.min()) if count else None,
            "size_max": float(sizes.max()) if count else None,
            "matched_share": float(matched.mean()) if count else None,
            "fallback_only": int((~matched).sum()),
            "positives_median": float(np.median(records["positives"][chosen])) if count else None,
            "depth_median": float(np.median(depths)) if count else None,
        })  # fmt: skip
    return stats


def input_size_for(size, input_size, target=TARGET_OBJECT_SIZE):
    """The smallest input size (a multiple of 128) at which an object of ``size`` px at ``input_size`` is ``target`` px."""
    needed = input_size * target / size
    return max(INPUT_SIZE_MULTIPLE, math.ceil(needed / INPUT_SIZE_MULTIPLE - 1e-9) * INPUT_SIZE_MULTIPLE)


def depth_for(sizes, depths, target=TARGET_OBJECT_SIZE):
    """The depth at which these instances would be ``target`` px (median over them; size * depth is constant).

    None without positive depths.
    """
    valid = np.asarray(depths) > 0
    if not valid.any():
        return None
    return float(np.median(np.asarray(sizes)[valid] * np.asarray(depths)[valid]) / target)


def class_warning(name, stat, input_size, min_share=MIN_MATCHED_SHARE):
    """The warning of one class (None when at least ``min_share`` of its instances are matched)."""
    if not stat["instances"] or stat["matched_share"] >= min_share:
        return None
    share, count = stat["matched_share"], stat["instances"]
    head = (f"warning: class '{name}': {share:.0%} of {count} instances reach an anchor at IoU ≥ "
            f"{anchor_lib.POSITIVE_IOU:g} (median {stat['size_median']:.0f} px "
            f"[{stat['size_min']:.0f}–{stat['size_max']:.0f}] in the {input_size} px input; the smallest anchor "
            f"is {SMALLEST_ANCHOR} px (P3), anchor sizes are fixed)")  # fmt: skip
    if stat["size_median"] < TARGET_OBJECT_SIZE:  # the class is small: move its median
        reference = stat["size_median"]
        new_size = input_size_for(reference, input_size)
        depth = depth_for(stat["sizes"], stat["depths"])
        advice = f"use --input-size {new_size} (median {reference * new_size / input_size:.0f} px)"
        if depth is not None:
            advice += (f" or bring the objects closer: render at depths ≤ {depth:.0f} mm (synthesize.py "
                       "--max-depth) or crop the images closer")  # fmt: skip
        return f"{head} — {advice}"
    unmatched = ~stat["matched"]
    reference = float(np.median(stat["sizes"][unmatched]))
    if reference < TARGET_OBJECT_SIZE:  # a small part of the class: far away or mostly occluded
        depth = depth_for(stat["sizes"][unmatched], stat["depths"][unmatched])
        closer = "" if depth is None else f" or depths ≤ {depth:.0f} mm"
        return (f"{head} — the median is fine, but the {int(unmatched.sum())} unmatched instances are "
                f"{reference:.0f} px (median; far away or mostly occluded): they need --input-size "
                f"{input_size_for(reference, input_size)}{closer}")  # fmt: skip
    if reference > LARGEST_ANCHOR:
        new_size = max(INPUT_SIZE_MULTIPLE, int(input_size * LARGEST_ANCHOR / reference) // INPUT_SIZE_MULTIPLE
                       * INPUT_SIZE_MULTIPLE)  # fmt: skip
        return (f"{head} — the unmatched instances ({reference:.0f} px, median) are larger than the largest anchor "
                f"({LARGEST_ANCHOR:.0f} px): use --input-size {new_size}")  # fmt: skip
    ratios = ", ".join(f"{ratio:g}" for ratio in sorted(anchor_lib.ANCHOR_RATIOS))
    return (f"{head} — the unmatched instances are {reference:.0f} px (median), so their boxes' shapes are the "
            f"problem: the anchors' height / width ratios are {ratios} only")


def format_table(stats, names):
    """The report's lines, a header and one line per class."""
    width = max([5, *(len(name) for name in names)])
    titles = ("instances", "size px median [min–max]", f"IoU≥{anchor_lib.POSITIVE_IOU:g}", "fallback only",
              "positives/instance", "depth (median)")  # fmt: skip
    lines = ["  " + "  ".join([f"{'class':<{width}}", *(f"{title:>9}" for title in titles)])]
    for name, stat in zip(names, stats):
        if not stat["instances"]:
            lines.append(f"  {name:<{width}}  {0:>9}  (no instances)")
            continue
        cells = (stat["instances"], f"{stat['size_median']:.0f} [{stat['size_min']:.0f}–{stat['size_max']:.0f}]",
                 f"{stat['matched_share']:.0%}", stat["fallback_only"], f"{stat['positives_median']:g}",
                 f"{stat['depth_median']:.0f}")  # fmt: skip
        lines.append("  " + "  ".join([f"{name:<{width}}", *(f"{cell:>{len(t)}}" for cell, t in zip(cells, titles))]))
    return lines


def print_report(generator, max_images=MAX_IMAGES, file=None, warning_file=None):
    """Prints the coverage table of a generator's split and a warning per poorly covered class.

    Args:
        generator (generators.common.Generator): the dataset (its split, input size and anchors).
        max_images (int): images read at most, evenly spread.
        file: where the table goes (default: stdout).
        warning_file: where the warnings go (default: stderr).

    Returns:
        tuple[list[dict], list[str]]: :func:`summarize`'s statistics and the warnings printed.
    """
    file = sys.stdout if file is None else file
    warning_file = sys.stderr if warning_file is None else warning_file
    records, num_read = collect(generator, max_images)
    names = [generator.label_to_name(label) for label in range(generator.num_classes())]
    stats = summarize(records, generator.num_classes())
    split = "training" if generator.train else "test"
    print(f"Anchor coverage ({split} split, {num_read} of {generator.size()} images, input {generator.input_size} px, "
          f"no augmentation; size = sqrt(w·h) in input px, depth in dataset units):", file=file)  # fmt: skip
    for line in format_table(stats, names):
        print(line, file=file)
    warnings = [w for w in (class_warning(n, s, generator.input_size) for n, s in zip(names, stats)) if w]
    for warning in warnings:
        print(warning, file=warning_file)
    return stats, warnings
