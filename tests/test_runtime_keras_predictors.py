"""runtime.keras_predictors on a tiny Keras model with the prediction model's inputs and a real
FilterDetections: the detections a threshold keeps against a NumPy sort, and the threshold moved."""
import keras
import numpy as np
import pytest

from layers import FilterDetections
from runtime.keras_predictors import (
    KerasPredictor,
    LiveKerasPredictor,
    as_predictor,
    call_prediction_model,
    get_score_threshold,
    has_filter_layer,
    set_score_threshold,
)
from runtime.predictors import ModelLoadError

SIDE, CLASSES = 2, 3  # four anchors, three classes: the image's 12 values are the class scores
# Far-apart boxes, one per anchor: NMS never suppresses one by another.
ANCHOR_BOXES = np.array([[0, 0, 10, 10], [100, 0, 110, 10], [0, 100, 10, 110], [100, 100, 110, 110]], np.float32)


def _tiny_prediction_model(score_threshold=0.5):
    image = keras.Input((SIDE, SIDE, CLASSES), name="image")
    camera = keras.Input((6,), name="camera_parameters")
    scores = keras.layers.Reshape((SIDE * SIDE, CLASSES))(image)
    boxes = keras.layers.Lambda(lambda s: keras.ops.zeros_like(s[..., :1]) + ANCHOR_BOXES)(scores)
    rotations = keras.layers.Lambda(lambda s: s * 2.0)(scores)
    translations = keras.layers.Lambda(lambda pair: pair[0] + pair[1][:, None, 3:6])([scores, camera])
    detections = FilterDetections(score_threshold=score_threshold, max_detections=5, name="filtered")(
        [boxes, scores, rotations, translations])
    return keras.Model([image, camera], detections)


def _expected_scores(image, threshold, max_detections=5):
    values = np.sort(image.ravel())[::-1]
    return values[values >= threshold][:max_detections]


def test_keras_predictor_keeps_what_the_threshold_keeps_and_moves_it():
    model = _tiny_prediction_model(0.5)
    image = np.random.default_rng(0).uniform(0.0, 1.0, (1, SIDE, SIDE, CLASSES)).astype(np.float32)
    camera = np.array([[500.0, 500.0, 320.0, 240.0, 1000.0, 0.2]], np.float32)
    predictor = KerasPredictor(model, fold_batch_norm=False)
    assert predictor.input_size == SIDE and predictor.graph_score_threshold == 0.5
    outputs = predictor.predict(image, camera)
    kept = outputs["labels"][0] >= 0
    np.testing.assert_allclose(outputs["scores"][0][kept], _expected_scores(image, 0.5), rtol=1e-6)
    # Each kept detection is (anchor, class) = divmod of its score's index in the image.
    anchors, classes = np.divmod(np.argsort(image.ravel())[::-1][: kept.sum()], CLASSES)
    np.testing.assert_array_equal(outputs["labels"][0][kept], classes)
    np.testing.assert_allclose(outputs["boxes"][0][kept], ANCHOR_BOXES[anchors])
    predictor.request_score_threshold(0.8)  # into the model's own NMS, traced again
    assert get_score_threshold(predictor.model) == 0.8 == predictor.graph_score_threshold
    outputs = predictor.predict(image, camera)
    np.testing.assert_allclose(outputs["scores"][0][outputs["labels"][0] >= 0], _expected_scores(image, 0.8), rtol=1e-6)
    live = LiveKerasPredictor(model).predict(np.repeat(image, 2, axis=0), np.repeat(camera, 2, axis=0))
    np.testing.assert_allclose(live["scores"][1], outputs["scores"][0], rtol=1e-6)


def test_threshold_of_a_model_without_exactly_one_filter_layer():
    model = _tiny_prediction_model(0.25)
    assert has_filter_layer(model) and get_score_threshold(model) == 0.25
    set_score_threshold(model, 0.75)
    assert model.get_layer("filtered").score_threshold == 0.75
    plain = keras.Sequential([keras.Input((3,)), keras.layers.Dense(1)])
    assert not has_filter_layer(plain)
    with pytest.raises(ModelLoadError, match="expected one FilterDetections layer.*found 0"):
        get_score_threshold(plain)


def test_call_prediction_model_names_a_list_of_outputs_and_as_predictor_wraps_a_model():
    image = keras.Input((SIDE, SIDE, 3), name="image")
    camera = keras.Input((6,), name="camera_parameters")
    flat = keras.layers.Flatten()(image)
    model = keras.Model([image, camera], [flat[:, :4], flat[:, 4:5], camera[:, :1]])  # boxes, scores, labels
    values = np.arange(SIDE * SIDE * 3, dtype=np.float32).reshape(1, SIDE, SIDE, 3)
    named = call_prediction_model(model, values, np.ones((1, 6), np.float32))
    assert list(named) == ["boxes", "scores", "labels"]  # no pose heads: no rotations or translations
    np.testing.assert_array_equal(np.asarray(named["scores"]), [[4.0]])
    assert isinstance(as_predictor(model), LiveKerasPredictor)
    predictor = KerasPredictor(_tiny_prediction_model(), fold_batch_norm=False)
    assert as_predictor(predictor) is predictor
