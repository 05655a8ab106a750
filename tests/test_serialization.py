"""Saving and loading EfficientPose: .keras in safe mode, .weights.h5, transfer by name (issue 4)."""
import keras
import numpy as np
import pytest

import losses
import model

TINY = 128
NUM_CLASSES = 2


def _batch(training_model, seed=0):
    rng = np.random.default_rng(seed)
    image = rng.uniform(0, 255, (1, TINY, TINY, 3)).astype("float32")
    camera = np.array([[572.4, 573.6, 325.3, 242.0, 1000.0, 0.25]], "float32")
    num_anchors = training_model.output["classification"].shape[1]
    state = rng.choice([-1.0, 0.0, 1.0], size=(1, num_anchors), p=[0.05, 0.9, 0.05]).astype("float32")
    labels = np.zeros((1, num_anchors, NUM_CLASSES), "float32")
    labels[..., 1] = state == 1
    transformation = np.zeros((1, num_anchors, 11), "float32")
    transformation[..., 0:3] = rng.normal(0, 1, (1, num_anchors, 3))
    transformation[..., 3:6] = [0.0, 0.0, 800.0]
    transformation[..., 8] = rng.integers(0, 2, (1, num_anchors))
    transformation[..., 9] = 1
    transformation[..., 10] = state
    targets = {
        "classification": np.concatenate([labels, state[..., None]], -1),
        "regression": np.concatenate([rng.normal(0, 1, (1, num_anchors, 4)), state[..., None]], -1).astype("float32"),
        "transformation": transformation,
    }
    return [image, camera], targets


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A φ=0 model trained for one step, saved as .keras and .weights.h5."""
    training_model, prediction_model = model.build_EfficientPose(0, NUM_CLASSES, input_size=TINY, score_threshold=0.0)
    model_points = np.random.default_rng(1).normal(0, 30, (NUM_CLASSES, 50, 3)).astype("float32")
    loss, loss_weights = losses.efficientpose_losses(model_points)
    # One eager step: tracing the whole train graph for a single step costs a minute on 2 cores.
    training_model.compile(
        optimizer=keras.optimizers.Adam(1e-3), loss=loss, loss_weights=loss_weights, run_eagerly=True
    )
    inputs, targets = _batch(training_model)
    before = training_model.get_layer("class_net_conv0").get_weights()[0].copy()
    logs = training_model.train_on_batch(inputs, targets, return_dict=True)
    assert np.all(np.isfinite(list(logs.values())))
    assert not np.allclose(before, training_model.get_layer("class_net_conv0").get_weights()[0])
    directory = tmp_path_factory.mktemp("saved")
    training_model.save(directory / "training.keras")
    prediction_model.save(directory / "prediction.keras")
    training_model.save_weights(directory / "training.weights.h5")
    return training_model, prediction_model, inputs, directory


def _assert_same_outputs(a, b, inputs):
    outputs_a, outputs_b = a(inputs, training=False), b(inputs, training=False)
    assert sorted(outputs_a) == sorted(outputs_b)
    for key in outputs_a:
        np.testing.assert_allclose(np.asarray(outputs_a[key]), np.asarray(outputs_b[key]), rtol=1e-5, atol=1e-5)


def test_keras_round_trip_in_safe_mode(trained):
    training_model, prediction_model, inputs, directory = trained
    restored_training = keras.saving.load_model(directory / "training.keras", safe_mode=True)
    _assert_same_outputs(training_model, restored_training, inputs)
    restored_prediction = keras.saving.load_model(directory / "prediction.keras", safe_mode=True)
    _assert_same_outputs(prediction_model, restored_prediction, inputs)
    assert restored_training.loss["transformation"].get_config() == training_model.loss["transformation"].get_config()


def test_weights_h5_round_trip(trained):
    training_model, _, inputs, directory = trained
    fresh, _ = model.build_EfficientPose(0, NUM_CLASSES, input_size=TINY)
    fresh.load_weights(directory / "training.weights.h5")
    _assert_same_outputs(training_model, fresh, inputs)
    built_with_weights, _ = model.build_EfficientPose(
        0, NUM_CLASSES, input_size=TINY, weights=str(directory / "training.weights.h5")
    )
    _assert_same_outputs(training_model, built_with_weights, inputs)


@pytest.mark.parametrize("suffix", ["keras", "weights.h5"])
def test_transfer_between_class_counts(trained, suffix):
    training_model, _, _, directory = trained
    other, _ = model.build_EfficientPose(0, 5, input_size=TINY)
    skipped = model.load_weights_by_name(other, directory / f"training.{suffix}", skip_mismatch=True)
    if suffix == "keras":
        assert skipped == ["class_net_predict"]
    for name in ("bifpn1_node4_conv", "rotation_net_iter_predict", "translation_net_init_z", "stem_conv"):
        for a, b in zip(other.get_layer(name).get_weights(), training_model.get_layer(name).get_weights()):
            np.testing.assert_array_equal(a, b)
    assert other.get_layer("class_net_predict").get_weights()[1].shape[-1] == 5 * 9  # pointwise kernel
    with pytest.raises(ValueError, match="class_net_predict"):
        model.load_weights_by_name(other, directory / "training.keras", skip_mismatch=False)


def test_vanilla_model_takes_weights_of_the_pose_model_by_name(trained):
    training_model, _, _, directory = trained
    vanilla, _ = model.build_EfficientPose(0, NUM_CLASSES, input_size=TINY, pose_heads=False)
    assert model.load_weights_by_name(vanilla, directory / "training.keras") == []
    np.testing.assert_array_equal(
        vanilla.get_layer("box_net_predict").get_weights()[0], training_model.get_layer("box_net_predict").get_weights()[0]
    )


def test_missing_or_unknown_weights_file(tmp_path):
    training_model, _ = model.build_EfficientPose(0, 1, input_size=TINY, pose_heads=False)
    with pytest.raises(model.WeightsUnavailableError, match="not found"):
        model.load_weights_by_name(training_model, tmp_path / "none.keras")
    bogus = tmp_path / "weights.npz"
    bogus.write_bytes(b"")
    with pytest.raises(model.WeightsUnavailableError, match="expected"):
        model.load_weights_by_name(training_model, bogus)
