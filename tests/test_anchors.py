"""Anchors, IoU and target assignment, against hand-computed numbers and independent loops."""
import numpy as np
import pytest

import anchors as anchor_lib


def _iou_reference(box, anchor):
    """Plain-Python IoU of two x1, y1, x2, y2 boxes."""
    width = max(0.0, min(box[2], anchor[2]) - max(box[0], anchor[0]))
    height = max(0.0, min(box[3], anchor[3]) - max(box[1], anchor[1]))
    intersection = width * height
    union = (box[2] - box[0]) * (box[3] - box[1]) + (anchor[2] - anchor[0]) * (anchor[3] - anchor[1]) - intersection
    return intersection / union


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


def test_hand_made_states():
    # One gt box [0, 0, 10, 10]; anchors with IoU 1, 0.45, 0.3 (and nothing better for gt 2).
    anchors = np.array(
        [
            [0, 0, 10, 10],  # IoU 1 with gt 0 -> positive
            [0, 0, 10, 4.5],  # IoU 0.45 -> ignored
            [0, 0, 10, 3.0],  # IoU 0.3 -> negative
            [100, 100, 110, 110],  # IoU 0.3 with gt 1, its best -> forced positive
            [500, 500, 510, 510],  # no overlap -> negative
        ],
        dtype=np.float32,
    )
    translation_anchors = np.array([[5, 5, 8], [5, 2.25, 8], [5, 1.5, 8], [105, 105, 8], [505, 505, 8]], np.float32)
    annotations = {
        "labels": np.array([1, 0]),
        "bboxes": np.array([[0, 0, 10, 10], [100, 100, 110, 103]], dtype=np.float64),
        "rotations": np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 1.0]]),
        "translations": np.array([[10.0, 20.0, 1000.0], [0.0, 0.0, 500.0]]),
        "centers": np.array([[6.0, 5.0], [105.0, 101.0]]),
    }
    targets = anchor_lib.compute_targets(anchors, translation_anchors, annotations, num_classes=2, symmetric_labels={1})
    states = [1, -1, 0, 1, 0]
    for key in ("classification", "regression"):
        np.testing.assert_array_equal(targets[key][:, -1], states)
    np.testing.assert_array_equal(targets["transformation"][:, anchor_lib.STATE_COLUMN], states)
    np.testing.assert_array_equal(targets["classification"][:, :2], [[0, 1], [0, 0], [0, 0], [1, 0], [0, 0]])
    transformation = targets["transformation"]
    np.testing.assert_allclose(transformation[0, anchor_lib.ROTATION_COLUMNS], [0.1, 0.2, 0.3], atol=1e-7)
    np.testing.assert_allclose(transformation[0, anchor_lib.TRANSLATION_COLUMNS], [10, 20, 1000])
    # Offset = (centre - anchor centre) / stride, by hand: ((6 - 5) / 8, 0).
    np.testing.assert_allclose(transformation[0, anchor_lib.CENTER_OFFSET_COLUMNS], [0.125, 0.0])
    np.testing.assert_allclose(transformation[3, anchor_lib.CENTER_OFFSET_COLUMNS], [0.0, -0.5])
    assert transformation[0, anchor_lib.SYMMETRIC_COLUMN] == 1 and transformation[3, anchor_lib.SYMMETRIC_COLUMN] == 0
    assert transformation[0, anchor_lib.CLASS_COLUMN] == 1 and transformation[3, anchor_lib.CLASS_COLUMN] == 0
    # Box deltas (ty, tx, th, tw) of the forced anchor, by hand (EfficientDet encoding, as the original):
    # anchor centre y 105, height 10; gt centre y 101.5, height 3: ty = -3.5 / 10, th = log(3 / 10).
    np.testing.assert_allclose(targets["regression"][3, :4], [-0.35, 0, np.log(0.3), 0], atol=1e-6)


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
    # Every positive anchor overlaps its box at IoU >= 0.5 unless it is that box's best anchor.
    iou = anchor_lib.compute_iou(boxes, anchors[positive])[owner, np.arange(len(positive))]
    best = np.argmax(anchor_lib.compute_iou(boxes, anchors), axis=1)
    assert np.all((iou >= 0.5) | np.isin(positive, best))
