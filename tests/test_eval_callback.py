"""eval/callback.py: when the training callback evaluates, what it writes into the logs, its summary."""
import numpy as np
import pytest

from eval import evaluator
from eval.callback import Evaluate, format_summary
from runtime.predictors import Predictor

K = np.array([[500.0, 0.0, 32.0], [0.0, 500.0, 24.0], [0.0, 0.0, 1.0]])
CUBE = np.array([[x, y, z] for x in (-10.0, 10.0) for y in (-10.0, 10.0) for z in (-10.0, 10.0)])
TRUTH = {"labels": np.array([0]), "bboxes": np.array([[20.0, 14.0, 44.0, 34.0]]), "rotations": np.zeros((1, 3)),
         "translations": np.array([[0.0, 0.0, 500.0]])}  # fmt: skip


class _Reader:
    """Three identical 64x48 images of one cube at 0.5 m."""

    class_names, diameters, symmetric_labels, translation_scale = ["cube"], [34.64], [], 1000.0

    def size(self):
        return 3

    def num_classes(self):
        return 1

    def model_points_array(self):
        return CUBE[None]

    def load_image(self, index):
        return np.zeros((48, 64, 3), np.uint8)

    def load_annotations(self, index):
        return TRUTH

    def load_camera_matrix(self, index):
        return K


class _Answers(Predictor):
    """Detects the cube ``shift`` mm off its true place, padded with one empty row."""

    def __init__(self, shift):
        super().__init__("<answers>", 64)
        self.shift, self.images = shift, 0

    def _run(self, image, camera_parameters):
        self.images += len(image)
        translation = TRUTH["translations"][0] + [self.shift, 0.0, 0.0]
        return {"boxes": np.array([[TRUTH["bboxes"][0], np.zeros(4)]]), "scores": np.array([[0.9, -1.0]]),
                "labels": np.array([[0, -1]]), "rotations": np.zeros((1, 2, 3)),
                "translations": np.array([[translation, np.zeros(3)]])}  # fmt: skip


def test_evaluates_every_n_epochs_and_after_the_last():
    callback = Evaluate(_Reader(), _Answers(0.0), 64, every=3, last_epoch=5, verbose=False)
    assert [epoch for epoch in range(6) if callback.should_evaluate(epoch)] == [2, 4, 5]
    with pytest.raises(ValueError, match="every must be >= 1"):
        Evaluate(_Reader(), _Answers(0.0), 64, every=0)


def test_the_logs_get_the_original_metric_names(capsys):
    # 5 mm off on a cube of 34.6 mm diameter: ADD is 5 mm, above 10% of the diameter (a miss), and
    # within 5 cm 5° (a hit).
    model = _Answers(5.0)
    callback = Evaluate(_Reader(), model, 64, max_images=2)
    logs = {"loss": 1.0}
    callback.on_epoch_end(0, logs)
    assert model.images == 2 and logs["loss"] == 1.0
    assert set(evaluator.LOG_KEYS) <= set(logs)
    assert logs[evaluator.MIXED_ADD_KEY] == 0.0 and logs[evaluator.CM_DEGREE_KEY] == 1.0
    assert logs[evaluator.TRANSLATION_MEAN_KEY] == pytest.approx(5.0) and logs[evaluator.MEAN_AP_KEY] == 1.0
    assert callback.history == [{"epoch": 1, **{key: logs[key] for key in evaluator.LOG_KEYS}}]
    printed = capsys.readouterr().out
    assert "Evaluation after epoch 1:" in printed and "cube" in printed and "detected 2/2" in printed


def test_summary_says_n_a_for_an_undefined_distance():
    results = {"per_object": {0: {evaluator.NUM_INSTANCES_KEY: 0}},
               "average": dict.fromkeys(evaluator.LOG_KEYS, float("nan"))}  # fmt: skip
    lines = format_summary(4, results, {0: evaluator.ObjectInfo("cube", CUBE, 34.64, False)}).splitlines()
    assert lines[1] == "Evaluation after epoch 4:" and len(lines) == 3 and lines[2].endswith("mean distance n/a mm")
