"""runtime.benchmarking: the threshold that keeps exactly k detections (hand-worked scores), the nearest
count when scores tie, and the int8 exporter's calibration batch. (A model's count control runs in
test_benchmark.py and test_export.py's fixture.)"""
import numpy as np
import pytest

from runtime.benchmarking import (
    CalibrationError,
    Int8Exporter,
    calibration_batch,
    nearest_count_threshold,
    threshold_for_count,
    widest_gap_count,
)


def test_threshold_for_count_keeps_exactly_k():
    kept = np.array([0.9, 0.7, 0.4, 0.35, -1.0, -1.0])
    assert threshold_for_count(kept, 1) == pytest.approx(0.8)
    assert threshold_for_count(kept, 3) == pytest.approx(0.375)
    for count in (1, 2, 3):
        assert int((kept >= threshold_for_count(kept, count)).sum()) == count
    with pytest.raises(CalibrationError, match="need more than 4"):
        threshold_for_count(kept, 4)
    with pytest.raises(CalibrationError, match="tie"):
        threshold_for_count(np.array([0.5, 0.5, 0.1]), 1)


def test_widest_gap_count():
    assert widest_gap_count(np.array([0.9, 0.85, 0.5, 0.45, 0.44]), 3) == (2, pytest.approx(0.35))


def test_nearest_count_threshold_when_scores_tie():
    # A trained model on noise: three detections saturate at 1.0, then 0.6 and 0.2.
    kept = np.array([1.0, 1.0, 1.0, 0.6, 0.2, -1.0])
    assert nearest_count_threshold(kept, 4) == (pytest.approx(0.4), 4)
    threshold, achieved = nearest_count_threshold(kept, 1)  # 1 and 2 are not separable: 3 is nearest
    assert achieved == 3 and int((kept >= threshold).sum()) == 3
    threshold, achieved = nearest_count_threshold(kept, 8)
    assert achieved == 5 and int((kept >= threshold).sum()) == 5


def test_calibration_batch_is_the_image_and_its_flips():
    image = np.arange(2 * 3 * 3, dtype=np.float32).reshape(1, 2, 3, 3)
    batch = calibration_batch(image)
    assert batch.shape == (4, 2, 3, 3)
    np.testing.assert_array_equal(batch[0], image[0])
    np.testing.assert_array_equal(batch[1], np.fliplr(image[0]))
    np.testing.assert_array_equal(batch[2], np.flipud(image[0]))
    np.testing.assert_array_equal(batch[3], np.flipud(np.fliplr(image[0])))
    exporter = Int8Exporter()
    exporter.calibrate_on(image, np.arange(6, dtype=np.float32)[None])
    images, cameras = exporter.calibration
    np.testing.assert_array_equal(images, batch)
    np.testing.assert_array_equal(cameras, np.tile(np.arange(6), (4, 1)))
