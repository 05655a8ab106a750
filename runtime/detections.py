"""Detections after the NMS: the one filter, the one matcher, and the export parity checks.

Every predictor returns padded detections (label -1, score -1 where there is none, as
``FilterDetections`` pads). :func:`kept_detections` is the filter that inference, the evaluator and
the checks use; :func:`apply_score_threshold` raises the threshold of a batch while keeping its
padded shape. An export is compared with its Keras model by :func:`compare_outputs` (f32: the same
detections, values within ``PARITY_RTOL``) or :func:`detection_drift` (bf16, int8: the same
confident detections, the drift reported); both pair detections with :func:`match_detections`.

Example:
    >>> found = kept_detections(outputs, index=0, score_threshold=0.5)  # doctest: +SKIP
    >>> report = compare_outputs(keras_outputs, onnx_outputs, score_threshold=0.01)  # doctest: +SKIP
"""
import numpy as np

from core.anchors import compute_iou

# Detections a threshold removes become padding, as FilterDetections pads: label -1, score -1.
PADDING_LABEL = -1
PADDING_SCORE = -1.0
COMPARED_OUTPUTS = ("boxes", "scores", "rotations", "translations")
# Parity tolerance of an export against Keras: relative to the largest magnitude of each output
# (so a near-zero component is not held to an impossible relative bound).
PARITY_RTOL = 1e-3
# Scores closer than this to the NMS threshold are not compared (float noise between runtimes is
# ~1e-6 here; a trained model's scores rarely fall in such a band).
SCORE_TIE_MARGIN = 1e-5
# Parity of a low-precision export against Keras: detections scoring within this band above the
# threshold are not required on the other side (int8 moves scores by ~1e-2, far above f32 noise).
LOW_PRECISION_SCORE_MARGIN = 0.05
# A low-precision detection matches a Keras one of the same label when their boxes overlap this much.
LOW_PRECISION_MIN_IOU = 0.5


class ParityError(RuntimeError):
    """An export's detections differ from its Keras model's; the message says how."""


def apply_score_threshold(outputs, score_threshold):
    """Drops the detections scoring below ``score_threshold`` (they become padding).

    NMS run at a lower threshold keeps the same detections above a higher one, in the same order
    (greedy NMS never lets a lower-scored box suppress a higher one, and candidates are chosen
    before the threshold), so this gives an export the detections its graph would give at
    ``score_threshold``.

    Args:
        outputs (dict[str, np.ndarray]): batched predictor outputs (``scores`` (B, D) sorted
            descending per image, padded with label -1).
        score_threshold (float): minimum score kept.

    Returns:
        dict[str, np.ndarray]: the same keys and shapes.
    """
    keep = (np.asarray(outputs["labels"]) >= 0) & (np.asarray(outputs["scores"]) >= score_threshold)
    result = {}
    for name, value in outputs.items():
        value = np.asarray(value)
        if name == "labels":
            result[name] = np.where(keep, value, PADDING_LABEL).astype(value.dtype)
        elif name == "scores":
            result[name] = np.where(keep, value, PADDING_SCORE).astype(value.dtype)
        else:
            result[name] = value * keep.reshape(keep.shape + (1,) * (value.ndim - keep.ndim)).astype(value.dtype)
    return result


def kept_mask(outputs, index=0, score_threshold=None):
    """Which detections of one image are kept: not padding, and scoring at least ``score_threshold``.

    Returns:
        np.ndarray: (D,) bool.
    """
    keep = np.asarray(outputs["labels"][index]) >= 0
    if score_threshold is not None:
        keep &= np.asarray(outputs["scores"][index]) >= score_threshold
    return keep


def kept_detections(outputs, index=0, score_threshold=None):
    """The kept detections of one image of a prediction output (padding, label -1, dropped).

    The one detection filter: inference, the evaluator and the export checks all use it.

    Args:
        outputs (dict[str, np.ndarray]): a predictor's batched outputs.
        index (int): image in the batch.
        score_threshold (float | None): drop detections below it as well.

    Returns:
        dict[str, np.ndarray]: every output of that image, kept rows only (boxes (N, 4), scores (N,),
        labels (N,), rotations (N, 3), translations (N, 3)).
    """
    keep = kept_mask(outputs, index, score_threshold)
    return {name: np.asarray(value[index])[keep] for name, value in outputs.items()}


def _box_centres(boxes):
    return 0.5 * (boxes[..., :2] + boxes[..., 2:])


def match_detections(source, target, min_iou=0.0, one_to_one=True):
    """Pairs each detection of ``source`` with the detection of ``target`` of its label that fits it best.

    The one matcher: the evaluator pairs detections with ground truth through it, the export
    checks an export's detections with Keras'. The best fit overlaps most (box IoU,
    :func:`core.anchors.compute_iou`); among equal overlaps (boxes that do not overlap at all) the
    nearest box centre wins, then the first row. Detections are taken in ``source`` order, so
    with ``one_to_one`` and ``source`` sorted by score a higher-scored detection chooses first.

    Args:
        source (dict[str, np.ndarray]): detections of one image (``boxes`` (N, 4) x1, y1, x2, y2,
            ``labels`` (N,)).
        target (dict[str, np.ndarray]): the same for the other side (M rows), e.g. the ground truth.
        min_iou (float): the least overlap of a pair; 0 accepts any detection of the label with a
            finite box.
        one_to_one (bool): a target detection pairs with at most one source detection.

    Returns:
        tuple[list[tuple[int, int]], list[int]]: (source row, target row) pairs, and the source
        rows without a match.

    Example:
        >>> boxes = np.array([[0.0, 0.0, 10.0, 10.0]])
        >>> match_detections({"labels": np.array([1]), "boxes": boxes}, {"labels": np.array([2, 1]),
        ...                  "boxes": np.concatenate([boxes, boxes + 5])})
        ([(0, 1)], [])
    """
    target_labels = np.asarray(target["labels"]).reshape(-1)
    target_boxes = np.asarray(target["boxes"], dtype=np.float64).reshape(-1, 4)
    target_centres = _box_centres(target_boxes)
    source_boxes = np.asarray(source["boxes"], dtype=np.float64).reshape(-1, 4)
    free = np.ones(len(target_labels), bool)
    pairs, unmatched = [], []
    for row, (label, box) in enumerate(zip(np.asarray(source["labels"]).reshape(-1), source_boxes)):
        candidates = np.flatnonzero((target_labels == label) & free)
        if len(candidates):
            overlaps = compute_iou(box[None], target_boxes[candidates], dtype=np.float64)[0]
            distances = np.linalg.norm(target_centres[candidates] - _box_centres(box), axis=1)
            # lexsort: the last key is the primary one -> the largest IoU first, then the nearest centre.
            best = int(np.lexsort((distances, -overlaps))[0])
            if overlaps[best] >= min_iou:  # a NaN box (a diverged model) overlaps nothing
                pairs.append((row, int(candidates[best])))
                free[candidates[best]] &= not one_to_one
                continue
        unmatched.append(row)
    return pairs, unmatched


def _paired_errors(reference, candidate, pairs):
    """Per output, the largest absolute and relative error over the matched pairs (0 without pairs).

    Relative errors are relative to the largest Keras magnitude of the output.
    """
    absolute, relative = {}, {}
    left = [source for source, _ in pairs]
    right = [target for _, target in pairs]
    for name in (name for name in COMPARED_OUTPUTS if name in reference):
        expected, actual = reference[name][left], candidate[name][right]
        absolute[name] = float(np.abs(actual - expected).max(initial=0.0))
        relative[name] = absolute[name] / max(float(np.abs(expected).max(initial=0.0)), 1e-6)
    return absolute, relative


def compare_outputs(reference, candidate, rtol=PARITY_RTOL, score_threshold=None, margin=SCORE_TIE_MARGIN):
    """Compares two prediction outputs: the same kept detections, geometry within ``rtol``.

    Two kept detections whose scores tie within float noise may come out in either order, so each
    reference detection is matched (:func:`match_detections`) to the export's detection of the same
    label. With ``score_threshold``, detections scoring within ``margin`` above it are left out on
    both sides: float noise between runtimes may put them on either side of the threshold.

    Args:
        reference (dict[str, np.ndarray]): Keras outputs (batch 1).
        candidate (dict[str, np.ndarray]): the export's outputs.
        rtol (float): error allowed relative to the largest magnitude of each output.
        score_threshold (float | None): the NMS threshold both were run with.
        margin (float): score band above the threshold that is not compared.

    Returns:
        dict: ``detections`` (kept count), ``max_relative_error`` per output.

    Raises:
        ParityError: a different number of kept detections, different labels, or an error above
            ``rtol``.
    """
    threshold = None if score_threshold is None else score_threshold + margin
    expected = kept_detections(reference, score_threshold=threshold)
    actual = kept_detections(candidate, score_threshold=threshold)
    if len(expected["labels"]) != len(actual["labels"]):
        raise ParityError(f"parity: Keras keeps {len(expected['labels'])} detections, the export {len(actual['labels'])}")
    pairs, unmatched = match_detections(expected, actual)
    if unmatched:
        label, box = expected["labels"][unmatched[0]], expected["boxes"][unmatched[0]]
        raise ParityError(f"parity: Keras detection of label {label} at {box.round(1)} has no match in the export")
    _, errors = _paired_errors(expected, actual, pairs)
    for name in (name for name in COMPARED_OUTPUTS if name in errors):
        if errors[name] > rtol:
            raise ParityError(f"parity: {name} differ by {errors[name]:.3g} relative (limit {rtol})")
    return {"detections": len(pairs), "max_relative_error": errors}


def _confident_unmatched(source, target, threshold, margin, min_iou):
    """Confident detections of ``source`` with no same-label, overlapping kept one in ``target``; and the pairs."""
    confident = kept_detections(source, score_threshold=None if threshold is None else threshold + margin)
    kept = kept_detections(target, score_threshold=threshold)
    pairs, unmatched = match_detections(confident, kept, min_iou=min_iou, one_to_one=False)
    missing = [(int(confident["labels"][row]), confident["boxes"][row].round(1)) for row in unmatched]
    return missing, pairs, confident, kept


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
        ParityError: a confident detection of either side has no match on the other.
    """
    missing, pairs, confident, kept = _confident_unmatched(reference, candidate, score_threshold, margin, min_iou)
    extra, *_ = _confident_unmatched(candidate, reference, score_threshold, margin, min_iou)
    if missing or extra:
        raise ParityError(f"parity: Keras detections {missing} have no match in the export, export "
                          f"detections {extra} none in Keras (label, box)")  # fmt: skip
    absolute, relative = _paired_errors(confident, kept, pairs)
    return {"detections": len(pairs), "max_relative_error": relative, "max_absolute_error": absolute}
