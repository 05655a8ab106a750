"""training.models: compiling for training, BN momentum, and when the original's wiring is used."""
import argparse
import os
import types

import keras
import numpy as np
import pytest

from core import run_config
from core.config import ADAM_CLIPNORM, DEFAULT_LEARNING_RATE, LOSS_WEIGHTS
from training.models import compile_model, set_batch_norm_momentum, set_drop_connect_rate, uses_original_wiring
from training.optimizers import FusedAdam
from weights.original import converted_training_info


def _tiny_model():
    inputs = keras.Input((4,))
    hidden = keras.layers.BatchNormalization(name="norm")(keras.layers.Dense(3)(inputs))
    return keras.Model(inputs, {"classification": keras.layers.Dense(2)(hidden)})


def test_compile_model_keeps_xla_off_where_keras_would_turn_it_on(monkeypatch):
    """keras' jit_compile="auto" enables XLA when a GPU is visible; the train step must not use it."""
    import tensorflow as tf

    real = tf.config.list_physical_devices
    fake_gpu = types.SimpleNamespace(name="/physical_device:GPU:0", device_type="GPU")
    monkeypatch.setattr(tf.config, "list_physical_devices", lambda kind=None: real(kind) + [fake_gpu])

    reference = _tiny_model()
    reference.compile(optimizer="adam", loss="mse")
    assert reference.jit_compile is True  # what keras alone would do on this "GPU machine"

    generator = types.SimpleNamespace(model_points_array=lambda: np.zeros((1, 8, 3), "float32"))
    args = argparse.Namespace(lr=DEFAULT_LEARNING_RATE, loss_weights=dict(LOSS_WEIGHTS), run_eagerly=False)
    model = _tiny_model()
    compile_model(model, generator, args)
    assert model.jit_compile is False
    assert isinstance(model.optimizer, FusedAdam)
    assert model.optimizer.clipnorm == ADAM_CLIPNORM
    assert float(model.optimizer.learning_rate) == pytest.approx(DEFAULT_LEARNING_RATE)


def test_batch_norm_momentum_is_set_on_every_batch_norm_layer():
    model = _tiny_model()
    set_batch_norm_momentum(model, 0.9)
    assert model.get_layer("norm").momentum == 0.9
    with pytest.raises(SystemExit, match=r"--bn-momentum must be in \[0, 1\), got 1.0"):
        set_batch_norm_momentum(model, 1.0)


def test_drop_connect_rate_scales_keras_per_block_rates_and_zero_makes_training_deterministic():
    """Against keras' own EfficientNet built with that drop_connect_rate: the same rate per block."""
    from keras.src.applications import efficientnet

    def backbone(**kwargs):
        return efficientnet.EfficientNet(1.0, 1.0, 224, name="b0", include_top=False, weights=None,
                                         input_shape=(32, 32, 3), **kwargs)  # fmt: skip

    def rates(model):
        return {layer.name: layer.rate for layer in model.layers if layer.name.endswith("_drop")}

    model = backbone()
    assert set_drop_connect_rate(model, 0.1) == 9
    assert rates(model) == pytest.approx(rates(backbone(drop_connect_rate=0.1)))
    assert set_drop_connect_rate(model, 0.2) == 9  # scales keras' rates, not the last setting's
    assert rates(model) == pytest.approx(rates(backbone()))
    # 16 samples x 9 blocks of independent drops: two calls drop the same set with a chance of about 1e-6
    # (with 2 samples it was a few percent, and it happened once in CI).
    keras.utils.set_random_seed(0)
    images = np.random.default_rng(0).uniform(0, 255, (16, 32, 32, 3)).astype("float32")
    assert not np.allclose(model(images, training=True), model(images, training=True))  # branches dropped at random
    set_drop_connect_rate(model, 0.0)
    np.testing.assert_array_equal(model(images, training=True), model(images, training=True))
    with pytest.raises(SystemExit, match=r"--drop-connect-rate must be in \[0, 1\], got 1.5"):
        set_drop_connect_rate(model, 1.5)


def test_the_original_wiring_follows_the_weights_or_the_resumed_run(tmp_path):
    fresh = argparse.Namespace(resume=None, weights=None)
    assert uses_original_wiring(fresh) is False
    assert uses_original_wiring(argparse.Namespace(resume=None, weights="imagenet")) is False
    converted_training_info(0, 1, 512).write(os.path.join(tmp_path, run_config.FILENAME))
    assert uses_original_wiring(argparse.Namespace(resume=str(tmp_path), weights=None)) is True
    assert uses_original_wiring(argparse.Namespace(resume=str(tmp_path / "no_info"), weights=None)) is False


def test_pose_prior_is_the_chordal_mean_rotation_and_the_mean_depth():
    """Rotations turned ±0.3 rad about x and about y from R0 average to R0 by symmetry (scipy's
    chordal mean); the depth is the mean t_z over translation_scale; an empty split is refused."""
    from scipy.spatial.transform import Rotation

    from training.models import heads_start_random, pose_prior

    base = Rotation.from_euler("xz", [115, 30], degrees=True)
    turns = Rotation.from_rotvec([[0.3, 0, 0], [-0.3, 0, 0], [0, 0.3, 0], [0, -0.3, 0]])
    rotations = (turns * base).as_rotvec()
    translations = np.array([[0, 0, 600.0], [10, 0, 700.0], [0, 5, 800.0], [0, 0, 900.0]])
    generator = types.SimpleNamespace(annotated_poses=lambda: (rotations, translations), translation_scale=1000.0)
    rotation_vector, depth, count = pose_prior(generator)
    np.testing.assert_allclose(rotation_vector, base.as_rotvec(), atol=1e-9)
    assert depth == pytest.approx(0.75) and count == 4
    generator.annotated_poses = lambda: (np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(SystemExit, match="no annotated object instance"):
        pose_prior(generator)
    # Only heads that start from random weights get the prior.
    assert heads_start_random(argparse.Namespace(resume=None, weights="imagenet"))
    assert not heads_start_random(argparse.Namespace(resume=None, weights="model.weights.h5"))
    assert not heads_start_random(argparse.Namespace(resume="run", weights=None))


def test_pose_prior_moves_what_the_anchors_predict_before_training():
    """set_pose_prior: a freshly built model predicts about the identity at depth 0; after it, the
    anchors' mean rotation and depth are the prior (component order kept: a permuted vector fails).
    The refinement reads the initial prediction, so the anchors scatter about it (~0.1 rad) and
    their mean is off by up to ~0.1 rad."""
    import model as model_lib
    from training.models import ROTATION_INIT_HEAD, set_pose_prior

    camera = np.array([[572.4, 573.6, 325.3, 242.0, 1000.0, 0.25]], "float32")  # translation scale 1000 mm
    keras.utils.set_random_seed(0)  # the margins below hold for a given initialisation, not for every one
    training_model, _ = model_lib.build_EfficientPose(0, num_classes=2, input_size=128)
    image = np.random.default_rng(3).uniform(0, 255, (1, 128, 128, 3)).astype("float32")
    before = np.asarray(training_model([image, camera])["transformation"])[0]
    np.testing.assert_allclose(before[:, :3].mean(axis=0), 0.0, atol=0.05)  # radians
    assert abs(before[:, 5].mean()) < 15.0  # mm
    prior = np.array([1.9, -0.5, 0.3])
    set_pose_prior(training_model, prior, 0.7)
    bias = np.asarray(training_model.get_layer(ROTATION_INIT_HEAD).bias).reshape(-1, 3)
    np.testing.assert_allclose(bias, np.broadcast_to(prior / np.pi, bias.shape), rtol=1e-6)
    after = np.asarray(training_model([image, camera])["transformation"])[0]
    np.testing.assert_allclose(after[:, :3].mean(axis=0), prior, atol=0.15)
    assert after[:, 5].mean() == pytest.approx(0.7 * camera[0, 4], abs=15.0)  # 0.7 network units x 1000 mm
    with pytest.raises(ValueError, match="finite"):
        set_pose_prior(training_model, [np.nan, 0, 0], 0.7)
    vanilla, _ = model_lib.build_EfficientPose(0, num_classes=2, input_size=128, pose_heads=False)
    with pytest.raises(ValueError, match="no pose heads"):
        set_pose_prior(vanilla, prior, 0.7)
