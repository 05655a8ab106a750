"""runtime.timing: the benchmark image, interleaved rounds (every configuration once per round), and
the summaries of a configuration's times against hand-worked numbers."""
import cv2
import numpy as np
import pytest

from runtime.predictors import Predictor
from runtime.timing import (
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    LINEMOD_CAMERA,
    STAGES,
    benchmark_image,
    machine_description,
    summarise,
    summarise_record,
    time_interleaved,
)


class _CountingPredictor(Predictor):
    """Returns ``detections`` fixed detections per image and logs every call into ``calls``."""

    backend = "test"

    def __init__(self, name, calls, detections):
        super().__init__(name, 32)
        self.calls, self.detections = calls, detections

    def _run(self, image, camera_parameters):
        self.calls.append(self.path)
        labels = np.where(np.arange(4) < self.detections, 0, -1)
        batch = image.shape[0]
        return {"boxes": np.zeros((batch, 4, 4)), "scores": np.tile(np.where(labels >= 0, 0.9, -1.0), (batch, 1)),
                "labels": np.tile(labels, (batch, 1)), "rotations": np.zeros((batch, 4, 3)),
                "translations": np.zeros((batch, 4, 3))}  # fmt: skip


def test_rounds_interleave_the_configurations():
    calls = []
    predictors = {"a": _CountingPredictor("a", calls, 1), "b": _CountingPredictor("b", calls, 3)}
    records = time_interleaved(predictors, benchmark_image(), LINEMOD_CAMERA, runs=3, warmup=2, batch_sizes={"b": 2})
    assert calls == ["a", "a", "b", "b"] + ["a", "b"] * 3  # warm-up per configuration, then round robin
    assert records["a"]["detections"] == [1, 1, 1] and records["b"]["detections"] == [3] * 6  # per image
    assert records["b"]["batch_size"] == 2 and all(len(records["a"][stage]) == 3 for stage in STAGES)
    for pre, net, total in zip(*(records["b"][stage] for stage in STAGES)):
        assert pre >= 0 and net >= 0 and pre + net <= total + 1e-6


def test_summaries_by_hand():
    assert summarise([3.0, 1.0, 2.0, 10.0]) == {"median": 2.5, "min": 1.0, "max": 10.0}
    record = {"preprocessing": [1.0, 1.0, 2.0], "network": [8.0, 9.0, 10.0], "end_to_end": [10.0, 12.0, 20.0],
              "detections": [2, 2, 2, 2, 2, 2], "batch_size": 2}  # fmt: skip
    summary = summarise_record(record)
    assert summary["end_to_end"]["median"] == 12.0 and summary["runs"] == 3 and summary["detections"] == [2]
    assert summary["images_per_s"] == pytest.approx(2 * 1000.0 / 12.0) == summary["fps"]


def test_benchmark_image_is_640_by_480(tmp_path):
    noise = benchmark_image(seed=1)
    assert noise.shape == (IMAGE_HEIGHT, IMAGE_WIDTH, 3) and noise.dtype == np.uint8
    np.testing.assert_array_equal(noise, benchmark_image(seed=1))
    small = np.zeros((48, 64, 3), np.uint8)
    small[:, :32] = (0, 0, 255)  # red in BGR, on the left
    cv2.imwrite(str(tmp_path / "small.png"), small)
    image = benchmark_image(str(tmp_path / "small.png"))
    assert image.shape == (IMAGE_HEIGHT, IMAGE_WIDTH, 3) and tuple(image[10, 10]) == (255, 0, 0)  # RGB
    with pytest.raises(ValueError, match="unreadable image"):
        benchmark_image(str(tmp_path / "absent.png"))
    assert machine_description(2)["threads_requested"] == 2
