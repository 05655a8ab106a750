"""Anchor generation and per-anchor target assignment (NumPy, vectorised).

The column layout of the ``transformation`` target is shared with ``losses.py``; see
docs/CONVENTIONS.md.
"""
import numpy as np

# Columns of the per-anchor ``transformation`` target (docs/CONVENTIONS.md).
ROTATION_COLUMNS = slice(0, 3)
TRANSLATION_COLUMNS = slice(3, 6)
CENTER_OFFSET_COLUMNS = slice(6, 8)
SYMMETRIC_COLUMN = 8
CLASS_COLUMN = 9
STATE_COLUMN = 10
NUM_TRANSFORMATION_TARGET_COLUMNS = 11

# Pyramid levels P3..P7 (EfficientDet, Tan et al. 2020, Sec. 3), 9 anchors per location
# (RetinaNet, Lin et al. 2017, Sec. 4).
PYRAMID_LEVELS = (3, 4, 5, 6, 7)
ANCHOR_STRIDES = tuple(2**level for level in PYRAMID_LEVELS)
ANCHOR_SIZES = (32, 64, 128, 256, 512)
ANCHOR_RATIOS = (1.0, 0.5, 2.0)
ANCHOR_SCALES = (2.0**0.0, 2.0 ** (1.0 / 3.0), 2.0 ** (2.0 / 3.0))
NUM_ANCHORS_PER_LOCATION = len(ANCHOR_RATIOS) * len(ANCHOR_SCALES)

# Assignment thresholds (RetinaNet, Sec. 4), as the original's anchor targets: IoU >= 0.5 positive,
# <= 0.4 negative, else ignored; the IoU counts pixels inclusively (``compute_iou``'s pixel_offset).
POSITIVE_IOU = 0.5
NEGATIVE_IOU = 0.4
# Anchor states stored in the last column of every target.
STATE_POSITIVE = 1.0
STATE_NEGATIVE = 0.0
STATE_IGNORE = -1.0
# Added to box and anchor sizes before the division and log of the box encoding (the original's
# ``utils/anchors.bbox_transform``).
BOX_SIZE_EPSILON = 1e-7


def feature_map_shapes(image_shape, strides=ANCHOR_STRIDES):
    """Spatial sizes of the pyramid levels for an input image.

    Every stride-2 'same' convolution rounds up, so level P_k has ceil(S / 2^k) cells.

    Args:
        image_shape (tuple[int, int]): (height, width) of the network input.
        strides (tuple[int, ...]): stride of every level.

    Returns:
        list[tuple[int, int]]: (rows, columns) per level.
    """
    height, width = int(image_shape[0]), int(image_shape[1])
    return [(-(-height // stride), -(-width // stride)) for stride in strides]


def base_anchors(size, ratios=ANCHOR_RATIOS, scales=ANCHOR_SCALES):
    """The anchors of one location, centred on (0, 0).

    The area is (size * scale)^2 and the ratio is height / width. Scale-major order,
    k = scale_index * len(ratios) + ratio_index, as the original EfficientPose (its
    ``utils/anchors.generate_anchors``): the heads' output channels follow this order, so
    published weights only work with it.

    Args:
        size (float): base side length of the level.
        ratios (tuple[float, ...]): height / width ratios.
        scales (tuple[float, ...]): multipliers of ``size``.

    Returns:
        np.ndarray: (len(scales) * len(ratios), 4) x1, y1, x2, y2.
    """
    # As the original: scales and ratios rounded to float32 (its Keras floatx arrays), then float64
    # w = sqrt((size * scale)^2 / ratio), h = w * ratio. Unrounded float64 scales would move corners
    # by up to 6e-5 px, and the box targets by up to 1.5e-6.
    ratio = np.tile(np.asarray(ratios, dtype=np.float32), len(scales)).astype(np.float64)
    side = size * np.repeat(np.asarray(scales, dtype=np.float32), len(ratios)).astype(np.float64)
    widths = np.sqrt(side**2 / ratio)
    heights = widths * ratio
    return np.stack([-widths / 2, -heights / 2, widths / 2, heights / 2], axis=1)


def anchors_for_shape(
    image_shape, strides=ANCHOR_STRIDES, sizes=ANCHOR_SIZES, ratios=ANCHOR_RATIOS, scales=ANCHOR_SCALES
):
    """All anchors of an input image, levels concatenated, row-major locations.

    Anchor index = level offset + (row * columns + column) * anchors_per_location + k, which is
    the order in which the heads' outputs (B, H, W, anchors_per_location * n) are flattened.

    Args:
        image_shape (tuple[int, int]): (height, width) of the network input.
        strides (tuple[int, ...]): stride per level.
        sizes (tuple[float, ...]): base anchor size per level.
        ratios (tuple[float, ...]): height / width ratios.
        scales (tuple[float, ...]): size multipliers.

    Returns:
        tuple[np.ndarray, np.ndarray]: anchors (A, 4) x1, y1, x2, y2 float32 and
        translation_anchors (A, 3) = (centre x, centre y, stride) float32, in input pixels.

    Example:
        >>> anchors, translation_anchors = anchors_for_shape((512, 512))
        >>> anchors.shape, translation_anchors.shape
        ((49104, 4), (49104, 3))
    """
    all_anchors, all_translation_anchors = [], []
    for (rows, columns), stride, size in zip(feature_map_shapes(image_shape, strides), strides, sizes):
        centers_x = (np.arange(columns, dtype=np.float64) + 0.5) * stride
        centers_y = (np.arange(rows, dtype=np.float64) + 0.5) * stride
        grid_x, grid_y = np.meshgrid(centers_x, centers_y)
        centers = np.stack([grid_x.ravel(), grid_y.ravel()], axis=1)
        template = base_anchors(size, ratios, scales)
        shifts = np.concatenate([centers, centers], axis=1)
        all_anchors.append((shifts[:, None, :] + template[None, :, :]).reshape(-1, 4))
        per_anchor_centers = np.repeat(centers, len(template), axis=0)
        strides_column = np.full((len(per_anchor_centers), 1), float(stride))
        all_translation_anchors.append(np.concatenate([per_anchor_centers, strides_column], axis=1))
    return (
        np.concatenate(all_anchors).astype(np.float32),
        np.concatenate(all_translation_anchors).astype(np.float32),
    )


def compute_iou(boxes, anchors, dtype=np.float32, pixel_offset=0.0):
    """Intersection over union of every box with every anchor.

    The project's one IoU: the anchor targets use it with ``pixel_offset=1.0``; box AP
    (``eval.metrics``) and the detection matcher (``runtime.detections``) with the default 0 in
    float64.

    Args:
        boxes (np.ndarray): (N, 4) x1, y1, x2, y2.
        anchors (np.ndarray): (A, 4) x1, y1, x2, y2.
        dtype (np.dtype): working precision. float32 (the default) halves the memory traffic
            over ~50k anchors per sample; its ~1e-7 relative error is far below what could move
            an anchor across the 0.4 / 0.5 thresholds except at exact ties.
        pixel_offset (float): added to every width and height (intersection and areas): 1.0 is
            the inclusive-pixel convention of the original's ``compute_overlap``
            (iw = min(x2) - max(x1) + 1, area = (x2 - x1 + 1)(y2 - y1 + 1)), which the targets use.

    Returns:
        np.ndarray: (N, A) IoU in ``dtype``.
    """
    boxes = np.asarray(boxes, dtype=dtype).reshape(-1, 4)
    # Contiguous per-coordinate rows and in-place updates: temporaries and strided reads cost
    # more than the arithmetic here.
    x1, y1, x2, y2 = np.asarray(anchors, dtype=dtype).reshape(-1, 4).T.copy()
    width = np.minimum(boxes[:, 2:3], x2)
    width -= np.maximum(boxes[:, 0:1], x1)
    if pixel_offset:
        width += pixel_offset
    np.clip(width, 0.0, None, out=width)
    height = np.minimum(boxes[:, 3:4], y2)
    height -= np.maximum(boxes[:, 1:2], y1)
    if pixel_offset:
        height += pixel_offset
    np.clip(height, 0.0, None, out=height)
    intersection = width
    intersection *= height
    box_area = (boxes[:, 2] - boxes[:, 0] + pixel_offset) * (boxes[:, 3] - boxes[:, 1] + pixel_offset)
    union = box_area[:, None] + (x2 - x1 + pixel_offset) * (y2 - y1 + pixel_offset)
    union -= intersection
    np.maximum(union, np.finfo(dtype).tiny, out=union)
    return np.divide(intersection, union, out=intersection)


def encode_box_deltas(anchors, boxes):
    """Box regression targets in EfficientDet's encoding, as the original EfficientPose.

    (ty, tx, th, tw) = ((cy - cy_a) / h_a, (cx - cx_a) / w_a, log(h / h_a), log(w / w_a)), with
    ``BOX_SIZE_EPSILON`` added to every size (the original's guard against log(0)); no scaling.

    Args:
        anchors (np.ndarray): (A, 4) x1, y1, x2, y2.
        boxes (np.ndarray): (A, 4) matched ground-truth boxes.

    Returns:
        np.ndarray: (A, 4) float64 deltas (ty, tx, th, tw).
    """
    # As the original: the anchor quantities in the anchors' own precision (float32: there the
    # epsilon is a no-op), the box quantities and the deltas in float64.
    anchors = np.asarray(anchors)
    anchors = anchors if anchors.dtype == np.float32 else anchors.astype(np.float64)
    anchor_cx, anchor_cy, anchor_w, anchor_h = _centre_size(anchors, anchors.dtype)
    box_cx, box_cy, box_w, box_h = _centre_size(boxes)
    anchor_w = anchor_w + anchors.dtype.type(BOX_SIZE_EPSILON)
    anchor_h = anchor_h + anchors.dtype.type(BOX_SIZE_EPSILON)
    box_w, box_h = box_w + BOX_SIZE_EPSILON, box_h + BOX_SIZE_EPSILON
    return np.stack(
        [(box_cy - anchor_cy) / anchor_h, (box_cx - anchor_cx) / anchor_w, np.log(box_h / anchor_h),
         np.log(box_w / anchor_w)], axis=-1)  # fmt: skip


def decode_box_deltas(anchors, deltas):
    """Inverse of :func:`encode_box_deltas` (NumPy reference of the in-graph RegressBoxes).

    Args:
        anchors (np.ndarray): (..., A, 4) x1, y1, x2, y2.
        deltas (np.ndarray): (..., A, 4) (ty, tx, th, tw).

    Returns:
        np.ndarray: (..., A, 4) boxes x1, y1, x2, y2, float64.
    """
    anchor_cx, anchor_cy, anchor_w, anchor_h = _centre_size(anchors)
    deltas = np.asarray(deltas, dtype=np.float64)
    cy = deltas[..., 0] * anchor_h + anchor_cy
    cx = deltas[..., 1] * anchor_w + anchor_cx
    h = np.exp(deltas[..., 2]) * anchor_h
    w = np.exp(deltas[..., 3]) * anchor_w
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=-1)


def _centre_size(boxes, dtype=np.float64):
    boxes = np.asarray(boxes, dtype=dtype)
    width = boxes[..., 2] - boxes[..., 0]
    height = boxes[..., 3] - boxes[..., 1]
    return boxes[..., 0] + width / 2, boxes[..., 1] + height / 2, width, height


def encode_translation(translation_anchors, centers):
    """Stride-normalised offsets of object centres from anchor centres.

    Args:
        translation_anchors (np.ndarray): (A, 3) centre x, centre y, stride.
        centers (np.ndarray): (A, 2) matched object centres, input pixels.

    Returns:
        np.ndarray: (A, 2) float64.
    """
    translation_anchors = np.asarray(translation_anchors, dtype=np.float64)
    return (np.asarray(centers, dtype=np.float64) - translation_anchors[:, :2]) / translation_anchors[:, 2:3]


def decode_translation(translation_anchors, offsets):
    """Centre points from offsets (NumPy reference of the in-graph RegressTranslation).

    Args:
        translation_anchors (np.ndarray): (..., A, 3) centre x, centre y, stride.
        offsets (np.ndarray): (..., A, 2) stride-normalised offsets.

    Returns:
        np.ndarray: (..., A, 2) centres in input pixels, float64.
    """
    translation_anchors = np.asarray(translation_anchors, dtype=np.float64)
    offsets = np.asarray(offsets, dtype=np.float64)[..., :2]
    return translation_anchors[..., :2] + offsets * translation_anchors[..., 2:3]


def assign_anchors(iou, positive_iou=POSITIVE_IOU, negative_iou=NEGATIVE_IOU):
    """Matched ground truth and state of every anchor.

    Args:
        iou (np.ndarray): (N, A) IoU of every ground-truth box with every anchor, N >= 1.
        positive_iou (float): IoU at and above which an anchor is positive.
        negative_iou (float): IoU at and below which an anchor is negative.

    Returns:
        tuple[np.ndarray, np.ndarray]: (A,) index of the matched box (the best-IoU box of every
        anchor) and (A,) state (STATE_POSITIVE, STATE_NEGATIVE or STATE_IGNORE).
    """
    matched = np.argmax(iou, axis=0)
    best_iou = iou.max(axis=0)
    states = np.full(iou.shape[1], STATE_IGNORE)
    states[best_iou >= positive_iou] = STATE_POSITIVE
    # As the original (and keras-retinanet): ignored only strictly above negative_iou.
    states[best_iou <= negative_iou] = STATE_NEGATIVE
    # Small or oddly shaped boxes may reach no anchor at 0.5: each keeps its best anchor (the
    # first on ties) as a positive. As in the original, that anchor keeps the targets of ITS best
    # box (``matched``), which may be another box.
    valid = (iou.max(axis=1) > 0.0)
    best_anchor = np.argmax(iou, axis=1)[valid]
    states[best_anchor] = STATE_POSITIVE
    return matched, states


def compute_targets(
    anchors,
    translation_anchors,
    annotations,
    num_classes,
    symmetric_labels=(),
    positive_iou=POSITIVE_IOU,
    negative_iou=NEGATIVE_IOU,
):
    """Per-anchor training targets of one image (layout in docs/CONVENTIONS.md).

    Args:
        anchors (np.ndarray): (A, 4) from :func:`anchors_for_shape`.
        translation_anchors (np.ndarray): (A, 3) from :func:`anchors_for_shape`.
        annotations (dict): per object, in input (resized) pixels: ``labels`` (N,) class index,
            ``bboxes`` (N, 4) x1, y1, x2, y2 with x2, y2 on the last pixel (inclusive, the
            original's mask boxes; the generators convert), ``rotations`` (N, 3) axis-angle radians,
            ``translations`` (N, 3) dataset unit, ``centers`` (N, 2) projected object centres.
        num_classes (int): number of classes C.
        symmetric_labels (Iterable[int]): class indices whose targets carry is_symmetric = 1.
        positive_iou (float): positive threshold.
        negative_iou (float): negative threshold.

    Returns:
        dict[str, np.ndarray]: ``classification`` (A, C + 1), ``regression`` (A, 5),
        ``transformation`` (A, 11), float32; the last column of each is the anchor state.
        Box, pose and class columns are filled for positive anchors only (zero elsewhere).
    """
    num_anchors = len(anchors)
    classification = np.zeros((num_anchors, num_classes + 1), dtype=np.float32)
    regression = np.zeros((num_anchors, 5), dtype=np.float32)
    transformation = np.zeros((num_anchors, NUM_TRANSFORMATION_TARGET_COLUMNS), dtype=np.float32)
    boxes = np.asarray(annotations["bboxes"], dtype=np.float64).reshape(-1, 4)
    if len(boxes) == 0:
        return {"classification": classification, "regression": regression, "transformation": transformation}
    labels = np.asarray(annotations["labels"], dtype=np.int64).reshape(-1)
    if labels.min() < 0 or labels.max() >= num_classes:
        raise ValueError(f"compute_targets: labels {labels.tolist()} outside [0, {num_classes})")
    # float64 and the inclusive-pixel IoU (+1), as the original's compute_overlap: in float32 an
    # anchor at exactly IoU 0.4 or 0.5 could land on the other side of a threshold.
    iou = compute_iou(boxes, anchors, dtype=np.float64, pixel_offset=1.0)
    matched, states = assign_anchors(iou, positive_iou, negative_iou)
    # Only positive anchors carry box and pose targets: the losses mask everything else out, and
    # gathering 49k rows per image would dominate the cost of a sample.
    positive = np.nonzero(states == STATE_POSITIVE)[0]
    objects = matched[positive]
    classification[positive, labels[objects]] = 1.0
    classification[:, -1] = states
    regression[positive, :4] = encode_box_deltas(anchors[positive], boxes[objects])
    regression[:, 4] = states
    symmetric = np.isin(labels, np.asarray(sorted(symmetric_labels), dtype=np.int64))
    centers = np.asarray(annotations["centers"], dtype=np.float64).reshape(-1, 2)
    rotations = np.asarray(annotations["rotations"], dtype=np.float64).reshape(-1, 3)
    translations = np.asarray(annotations["translations"], dtype=np.float64).reshape(-1, 3)
    transformation[positive, ROTATION_COLUMNS] = rotations[objects]
    transformation[positive, TRANSLATION_COLUMNS] = translations[objects]
    transformation[positive, CENTER_OFFSET_COLUMNS] = encode_translation(
        translation_anchors[positive], centers[objects]
    )
    transformation[positive, SYMMETRIC_COLUMN] = symmetric[objects]
    transformation[positive, CLASS_COLUMN] = labels[objects]
    transformation[:, STATE_COLUMN] = states
    return {"classification": classification, "regression": regression, "transformation": transformation}
