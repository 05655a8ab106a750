"""runtime/records.py: one detections.jsonl record, checked field by field against OpenCV and by hand."""
import json

import cv2
import numpy as np

from runtime.catalog import ObjectCatalog
from runtime.records import RECORD_KEYS, detection_record

CATALOG = ObjectCatalog(["ape", "can"], [1, 5], [False, False], [None, None], [None, None])
K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def test_record_fields():
    detections = {
        "boxes": np.array([[-5.0, 10.0, 700.0, 500.0], [1.0, 2.0, 3.0, 4.0]]), "scores": np.array([0.9, 0.4]),
        "labels": np.array([1, 4]), "rotations": np.array([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0]]),
        "translations": np.array([[10.0, 20.0, 800.0], [0.0, 0.0, 500.0]]),
    }  # fmt: skip
    record = json.loads(json.dumps(detection_record("clip.mp4#7", detections, CATALOG, K, 7, (480, 640))))
    assert set(record) == {*RECORD_KEYS, "frame"} and record["frame"] == 7 and record["num_detections"] == 2
    # Boxes clipped to the 640x480 image.
    assert record["boxes"][0] == [0.0, 10.0, 640.0, 480.0] and record["boxes"][1] == [1.0, 2.0, 3.0, 4.0]
    assert record["class_names"] == ["can", "class_4"] and record["object_ids"] == [5, None]
    expected, _ = cv2.Rodrigues(np.array([0.1, -0.2, 0.3]))
    np.testing.assert_allclose(record["rotation_matrices"][0], expected, atol=1e-12)
    np.testing.assert_allclose(record["camera_matrix"], K)
    assert record["translations"][0] == [10.0, 20.0, 800.0] and record["scores"] == [0.9, 0.4]


def test_an_image_without_detections():
    empty = {"boxes": np.zeros((0, 4)), "scores": np.zeros(0), "labels": np.zeros(0, int),
             "rotations": np.zeros((0, 3)), "translations": np.zeros((0, 3))}  # fmt: skip
    record = detection_record("a.png", empty, CATALOG, K)
    assert "frame" not in record and record["num_detections"] == 0
    assert record["rotation_matrices"] == [] and record["boxes"] == []
