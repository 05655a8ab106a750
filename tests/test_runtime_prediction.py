"""runtime/prediction.py: the one preprocessing call and prediction loop, with a predictor that
returns known outputs (so every kept row, rotation matrix and time can be checked by hand)."""
import cv2
import numpy as np
import pytest

from core.geometry import LINEMOD_CAMERA_MATRIX
from core.preprocessing import camera_parameters_vector, preprocess_image
from runtime import prediction
from runtime.predictors import Predictor

INPUT_SIZE = 128


class _KnownOutputs(Predictor):
    """Two detections and one padding row per image; records what it was given."""

    backend = "keras"

    def __init__(self):
        super().__init__("<known>", INPUT_SIZE)
        self.calls = []

    def _run(self, image, camera_parameters):
        self.calls.append((image.copy(), camera_parameters.copy()))
        batch = len(image)
        rows = lambda values: np.repeat(np.asarray(values, np.float32)[None], batch, axis=0)
        return {
            "boxes": rows([[1, 2, 3, 4], [5, 6, 7, 8], [0, 0, 0, 0]]), "scores": rows([0.9, 0.3, -1.0]),
            "labels": rows([2, 0, -1]).astype(np.int32), "rotations": rows([[0.1, 0.2, 0.3], [0, 0, 0], [0, 0, 0]]),
            "translations": rows([[1, 2, 500], [3, 4, 600], [0, 0, 0]]),
        }  # fmt: skip


def _image(seed=1):
    return np.random.default_rng(seed).integers(0, 256, (480, 640, 3), dtype=np.uint8)


def test_prepare_inputs_is_the_training_preprocessing():
    image = _image()
    batch, camera = prediction.prepare_inputs(image, LINEMOD_CAMERA_MATRIX, INPUT_SIZE, 1000.0)
    expected, scale = preprocess_image(image, INPUT_SIZE)
    np.testing.assert_array_equal(batch[0], expected)
    np.testing.assert_array_equal(camera[0], camera_parameters_vector(LINEMOD_CAMERA_MATRIX, scale, 1000.0))
    assert scale == pytest.approx(INPUT_SIZE / 640)


def test_kept_detections_carry_their_rotation_matrices():
    predictor = _KnownOutputs()
    (found,), seconds = prediction.timed_prediction(predictor, [_image()], [LINEMOD_CAMERA_MATRIX], 1000.0)
    np.testing.assert_array_equal(found["labels"], [2, 0])
    np.testing.assert_allclose(found["rotation_matrices"][0], cv2.Rodrigues(np.array([0.1, 0.2, 0.3]))[0], atol=1e-6)
    np.testing.assert_allclose(found["rotation_matrices"][1], np.eye(3))
    preprocess, network, total = seconds
    assert 0 < preprocess <= total and 0 < network <= total
    (higher,), _ = prediction.timed_prediction(predictor, [_image()], [LINEMOD_CAMERA_MATRIX], 1000.0, 0.5)
    np.testing.assert_array_equal(higher["scores"], np.float32([0.9]))


def test_several_images_go_in_one_batch_and_padding_can_be_kept():
    predictor = _KnownOutputs()
    first, second = _image(1), _image(2)
    found, _ = prediction.timed_prediction(predictor, [first, second], [LINEMOD_CAMERA_MATRIX] * 2, 1000.0,
                                           keep_padding=True)  # fmt: skip
    (images, cameras), = predictor.calls
    np.testing.assert_array_equal(images[1], preprocess_image(second, INPUT_SIZE)[0])
    assert cameras.shape == (2, 6) and cameras[0, 4] == 1000.0
    assert [len(rows["labels"]) for rows in found] == [3, 3] and found[1]["labels"][-1] == -1
    # None: the default translation scale, as the training's camera vector has it.
    record = prediction.predict_image(predictor, first, LINEMOD_CAMERA_MATRIX)
    assert predictor.calls[-1][1][0, 4] == 1000.0 and record["rotation_matrices"].shape == (3, 3, 3)


def test_the_loop_keeps_each_frames_tag_and_warms_up_once():
    predictor = _KnownOutputs()
    frames = [prediction.Frame(_image(seed), LINEMOD_CAMERA_MATRIX, tag=f"frame {seed}") for seed in range(3)]
    results = list(prediction.predict_frames(predictor, iter(frames), 1000.0, warm_up=True))
    assert [frame.tag for frame, _, _ in results] == ["frame 0", "frame 1", "frame 2"]
    assert len(predictor.calls) == 4  # the first frame twice: once untimed
    assert all(len(found["scores"]) == 2 and len(seconds) == 3 for _, found, seconds in results)


def test_stage_times_summary_by_hand():
    times = prediction.StageTimes()
    assert times.summary() == {"images": 0}
    for preprocess, network, total in ((0.001, 0.010, 0.020), (0.003, 0.030, 0.040), (0.002, 0.020, 0.030)):
        times.add(preprocess, network, total)
    summary = times.summary()
    assert summary["images"] == 3
    assert summary["median_ms"] == pytest.approx({"preprocess": 2.0, "network": 20.0, "total": 30.0})
    assert summary["fps"] == pytest.approx(3 / 0.09) and summary["network_fps"] == pytest.approx(50.0)
