"""Anchors, IoU and target assignment, against hand-computed numbers and independent loops."""
import numpy as np
import pytest

from core import anchors as anchor_lib


def _iou_reference(box, anchor, pixel_offset=0.0):
    """Plain-Python IoU of two x1, y1, x2, y2 boxes; pixel_offset 1 counts pixels inclusively."""
    width = max(0.0, min(box[2], anchor[2]) - max(box[0], anchor[0]) + pixel_offset)
    height = max(0.0, min(box[3], anchor[3]) - max(box[1], anchor[1]) + pixel_offset)
    intersection = width * height
    box_area = (box[2] - box[0] + pixel_offset) * (box[3] - box[1] + pixel_offset)
    anchor_area = (anchor[2] - anchor[0] + pixel_offset) * (anchor[3] - anchor[1] + pixel_offset)
    return intersection / (box_area + anchor_area - intersection)


@pytest.mark.parametrize("size, expected", [(512, 49104), (640, 76725), (256, 12276)])
def test_anchor_counts_match_efficientdet(size, expected):
    anchors, translation_anchors = anchor_lib.anchors_for_shape((size, size))
    assert anchors.shape == (expected, 4) and translation_anchors.shape == (expected, 3)
    assert anchors.dtype == np.float32 and translation_anchors.dtype == np.float32


def test_feature_maps_round_up():
    # 500 / 8 = 62.5 -> 63; 500 / 128 = 3.9 -> 4 (stride-2 'same' convolutions round up).
    assert anchor_lib.feature_map_shapes((500, 300)) == [(63, 38), (32, 19), (16, 10), (8, 5), (4, 3)]


def test_first_anchors_are_hand_computed():
    anchors, translation_anchors = anchor_lib.anchors_for_shape((64, 64))
    # Location (row 0, column 0) of P3: centre (4, 4), stride 8, size 32.
    np.testing.assert_allclose(anchors[0], [4 - 16, 4 - 16, 4 + 16, 4 + 16], atol=1e-5)
    # Scale-major, as the original: k = scale * 3 + ratio, ratios (1, 0.5, 2).
    # k = 1: ratio 0.5 (height / width), scale 1: area 32², w = 32 / sqrt(0.5), h = 32 * sqrt(0.5).
    half_w, half_h = 16 / np.sqrt(0.5), 16 * np.sqrt(0.5)
    np.testing.assert_allclose(anchors[1], [4 - half_w, 4 - half_h, 4 + half_w, 4 + half_h], atol=1e-4)
    # k = 6: ratio 1, scale 2^(2/3); k = 5: ratio 2, scale 2^(1/3): w = 32·2^(1/3) / sqrt(2), h = 2w.
    half = 16 * 2 ** (2 / 3)
    np.testing.assert_allclose(anchors[6], [4 - half, 4 - half, 4 + half, 4 + half], atol=1e-4)
    half_w = 16 * 2 ** (1 / 3) / np.sqrt(2)
    np.testing.assert_allclose(anchors[5], [4 - half_w, 4 - 2 * half_w, 4 + half_w, 4 + 2 * half_w], atol=1e-4)
    np.testing.assert_allclose(translation_anchors[:9], np.tile([4, 4, 8], (9, 1)))
    # Next location is one column to the right.
    np.testing.assert_allclose(translation_anchors[9], [12, 4, 8])
    # The last anchor is P7's bottom-right cell of a 64 x 64 input: centre (64, 64), stride 128.
    np.testing.assert_allclose(translation_anchors[-1], [64, 64, 128])


def test_iou_matches_reference_loop():
    rng = np.random.default_rng(0)
    corners = rng.uniform(0, 200, size=(5, 2))
    boxes = np.concatenate([corners, corners + rng.uniform(5, 80, size=(5, 2))], axis=1)
    corners = rng.uniform(0, 200, size=(40, 2))
    anchors = np.concatenate([corners, corners + rng.uniform(5, 80, size=(40, 2))], axis=1)
    expected = np.array([[_iou_reference(b, a) for a in anchors] for b in boxes])
    np.testing.assert_allclose(anchor_lib.compute_iou(boxes, anchors, dtype=np.float64), expected, atol=1e-12)
    np.testing.assert_allclose(anchor_lib.compute_iou(boxes, anchors), expected, atol=1e-6)
    inclusive = np.array([[_iou_reference(b, a, pixel_offset=1.0) for a in anchors] for b in boxes])
    np.testing.assert_allclose(anchor_lib.compute_iou(boxes, anchors, np.float64, pixel_offset=1.0), inclusive,
                               atol=1e-12)  # fmt: skip
    # By hand: a 10 x 10-pixel box [0, 0, 9, 9] against [0, 0, 9, 3.5]: 10 * 4.5 / 100.
    assert anchor_lib.compute_iou([[0, 0, 9, 9]], [[0, 0, 9, 3.5]], np.float64, 1.0)[0, 0] == pytest.approx(0.45)


def test_anchors_follow_the_original_float32_recipe():
    """The original's anchors: float32 scales and ratios, float64 w = sqrt((size·scale)² / ratio)."""
    anchors, _ = anchor_lib.anchors_for_shape((128, 128))
    scales = np.float32([1.0, 2 ** (1 / 3), 2 ** (2 / 3)]).astype(np.float64)
    ratios = np.float32([1.0, 0.5, 2.0]).astype(np.float64)
    expected = []
    for scale in scales:  # scale-major
        for ratio in ratios:
            width = np.sqrt((32 * scale) ** 2 / ratio)
            height = width * ratio
            expected.append([4 - width / 2, 4 - height / 2, 4 + width / 2, 4 + height / 2])
    np.testing.assert_array_equal(anchors[:9], np.float32(expected))


def test_hand_made_states():
    """The original's rules, worked by hand with its inclusive-pixel IoU (+1 on every side).

    gt 0 = [0, 0, 9, 9] (10 x 10 pixels); gt 1 = [100, 100, 109, 102] (10 x 3); gt 2 = [200, 200,
    239, 239] (40 x 40) and gt 3 = [200, 200, 204, 204] (5 x 5) inside it.
    """
    anchors = np.array(
        [
            [0, 0, 9, 9],  # IoU 1 with gt 0 -> positive
            [0, 0, 9, 3.5],  # IoU 10 * 4.5 / 100 = 0.45 -> ignored
            [0, 0, 9, 3.0],  # IoU 10 * 4 / 100 = 0.4 exactly -> negative (ignored only above 0.4)
            [100, 100, 109, 109],  # IoU 30 / 100 = 0.3 with gt 1, its best anchor -> forced positive
            [500, 500, 510, 510],  # no overlap -> negative
            [200, 200, 239, 239],  # IoU 1 with gt 2 -> positive
            # gt 3's best anchor: IoU 25 / 400 with gt 3, 400 / 1600 = 0.25 with gt 2. Forced positive,
            # but with the targets of ITS best box, gt 2 (the original's rule).
            [200, 200, 219, 219],
        ],
        dtype=np.float32,
    )
    translation_anchors = np.array([[4.5, 4.5, 8], [4.5, 1.75, 8], [4.5, 1.5, 8], [104.5, 104.5, 8], [505, 505, 8],
                                    [219.5, 219.5, 8], [209.5, 209.5, 8]], np.float32)  # fmt: skip
    annotations = {
        "labels": np.array([1, 0, 2, 3]),
        "bboxes": np.array([[0, 0, 9, 9], [100, 100, 109, 102], [200, 200, 239, 239], [200, 200, 204, 204]], np.float64),
        "rotations": np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 1.0], [0.5, 0.0, 0.0], [0.0, 0.7, 0.0]]),
        "translations": np.array([[10.0, 20.0, 1000.0], [0.0, 0.0, 500.0], [1.0, 2.0, 600.0], [3.0, 4.0, 700.0]]),
        "centers": np.array([[5.5, 4.5], [104.5, 100.5], [219.5, 219.5], [202.0, 202.0]]),
    }
    targets = anchor_lib.compute_targets(anchors, translation_anchors, annotations, num_classes=4, symmetric_labels={1})
    states = [1, -1, 0, 1, 0, 1, 1]
    for key in ("classification", "regression"):
        np.testing.assert_array_equal(targets[key][:, -1], states)
    np.testing.assert_array_equal(targets["transformation"][:, anchor_lib.STATE_COLUMN], states)
    expected_labels = np.zeros((7, 4))
    expected_labels[[0, 3, 5, 6], [1, 0, 2, 2]] = 1
    np.testing.assert_array_equal(targets["classification"][:, :4], expected_labels)
    transformation = targets["transformation"]
    np.testing.assert_allclose(transformation[0, anchor_lib.ROTATION_COLUMNS], [0.1, 0.2, 0.3], atol=1e-7)
    np.testing.assert_allclose(transformation[0, anchor_lib.TRANSLATION_COLUMNS], [10, 20, 1000])
    # The forced anchor of gt 3 carries gt 2's pose and box.
    np.testing.assert_allclose(transformation[6, anchor_lib.TRANSLATION_COLUMNS], [1, 2, 600])
    np.testing.assert_allclose(transformation[6, anchor_lib.ROTATION_COLUMNS], [0.5, 0, 0], atol=1e-7)
    # Offset = (centre - anchor centre) / stride, by hand: ((5.5 - 4.5) / 8, 0).
    np.testing.assert_allclose(transformation[0, anchor_lib.CENTER_OFFSET_COLUMNS], [0.125, 0.0])
    np.testing.assert_allclose(transformation[3, anchor_lib.CENTER_OFFSET_COLUMNS], [0.0, -0.5])
    np.testing.assert_allclose(transformation[6, anchor_lib.CENTER_OFFSET_COLUMNS], [10 / 8, 10 / 8])
    assert transformation[0, anchor_lib.SYMMETRIC_COLUMN] == 1 and transformation[3, anchor_lib.SYMMETRIC_COLUMN] == 0
    np.testing.assert_array_equal(transformation[[0, 3, 5, 6], anchor_lib.CLASS_COLUMN], [1, 0, 2, 2])
    # Box deltas (ty, tx, th, tw), by hand (EfficientDet encoding, no +1 in the sizes, as the original):
    # forced anchor of gt 1: anchor centre y 104.5, height 9; gt centre y 101, height 2.
    np.testing.assert_allclose(targets["regression"][3, :4], [-3.5 / 9, 0, np.log(2 / 9), 0], atol=1e-6)
    # Forced anchor of gt 3, encoded against gt 2: centres 209.5 -> 219.5, sizes 19 -> 39.
    np.testing.assert_allclose(targets["regression"][6, :4], [10 / 19, 10 / 19, np.log(39 / 19), np.log(39 / 19)],
                               atol=1e-6)  # fmt: skip


def test_no_annotations_gives_all_negative():
    anchors, translation_anchors = anchor_lib.anchors_for_shape((128, 128))
    empty = {k: np.zeros((0, n)) for k, n in (("bboxes", 4), ("rotations", 3), ("translations", 3), ("centers", 2))}
    targets = anchor_lib.compute_targets(anchors, translation_anchors, {**empty, "labels": np.zeros(0)}, 3)
    assert np.all(targets["classification"] == 0) and np.all(targets["transformation"] == 0)


def test_decoding_targets_recovers_ground_truth():
    anchors, translation_anchors = anchor_lib.anchors_for_shape((256, 256))
    rng = np.random.default_rng(3)
    num_objects = 6
    corners = rng.uniform(0, 180, size=(num_objects, 2))
    boxes = np.concatenate([corners, corners + rng.uniform(12, 120, size=(num_objects, 2))], axis=1)
    annotations = {
        "labels": rng.integers(0, 4, num_objects),
        "bboxes": boxes,
        "rotations": rng.uniform(-2, 2, size=(num_objects, 3)),
        "translations": np.column_stack([rng.uniform(-200, 200, (num_objects, 2)), rng.uniform(400, 1500, num_objects)]),
        "centers": (boxes[:, :2] + boxes[:, 2:]) / 2 + rng.uniform(-5, 5, size=(num_objects, 2)),
    }
    targets = anchor_lib.compute_targets(anchors, translation_anchors, annotations, 4, symmetric_labels={2})
    positive = np.nonzero(targets["regression"][:, -1] == 1)[0]
    transformation = targets["transformation"][positive]
    decoded_boxes = anchor_lib.decode_box_deltas(anchors[positive], targets["regression"][positive])
    centers = anchor_lib.decode_translation(translation_anchors[positive], transformation[:, 6:8])
    # Each positive anchor belongs to the gt box it decodes to; find it independently by box.
    owner = np.argmin(np.abs(decoded_boxes[:, None, :] - boxes[None]).sum(-1), axis=1)
    assert set(owner) == set(range(num_objects)), "every gt box keeps at least one positive anchor"
    np.testing.assert_allclose(decoded_boxes, boxes[owner], atol=1e-3)
    np.testing.assert_allclose(centers, annotations["centers"][owner], atol=1e-4)
    np.testing.assert_allclose(transformation[:, 0:3], annotations["rotations"][owner], atol=1e-4)
    np.testing.assert_allclose(transformation[:, 5], annotations["translations"][owner, 2], atol=1e-4)
    np.testing.assert_allclose(transformation[:, 3:5], annotations["translations"][owner, :2], atol=1e-4)
    np.testing.assert_array_equal(transformation[:, 9], annotations["labels"][owner])
    np.testing.assert_array_equal(transformation[:, 8], annotations["labels"][owner] == 2)
    classification = targets["classification"][positive]
    np.testing.assert_array_equal(np.argmax(classification[:, :4], axis=1), annotations["labels"][owner])
    # Every positive anchor overlaps its box at IoU >= 0.5 (inclusive pixels) unless it is some
    # box's best anchor.
    iou = anchor_lib.compute_iou(boxes, anchors[positive], np.float64, 1.0)[owner, np.arange(len(positive))]
    best = np.argmax(anchor_lib.compute_iou(boxes, anchors, np.float64, 1.0), axis=1)
    assert np.all((iou >= 0.5) | np.isin(positive, best))


def test_iou_of_box_ap_and_matching_by_hand():
    """pixel_offset 0, as eval.metrics and runtime.detections use it: continuous coordinates, on paper."""
    others = [[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 5, 5], [3, 3, 3, 3], [10, 0, 20, 10], [2, 4, 6, 12]]
    # Same box: 1; half-shifted: 50 / (100 + 100 - 50); disjoint: 0; inside: 25 / 100; empty: 0;
    # touching edges: 0; partial: 4 x 6 = 24 over 100 + 32 - 24 = 108.
    expected = [1.0, 1.0 / 3.0, 0.0, 0.25, 0.0, 0.0, 24.0 / 108.0]
    np.testing.assert_allclose(anchor_lib.compute_iou([[0, 0, 10, 10]], others, np.float64)[0], expected, atol=1e-12)
    # Two empty boxes at the same place overlap nothing (0, not NaN).
    assert anchor_lib.compute_iou([[3, 3, 3, 3]], [[3, 3, 3, 3]], np.float64)[0, 0] == 0.0
