"""runtime.folding: batch norms folded into the convolutions, by hand and on the whole network."""
import keras
import numpy as np

import model
from runtime.folding import fold_batch_normalization

TINY = 128
CAMERA = np.array([[572.4, 573.6, 325.3, 242.0, 1000.0, 0.25]], "float32")


def _randomise_batch_norms(keras_model, seed=0):
    rng = np.random.default_rng(seed)
    for layer in keras_model.layers:
        if isinstance(layer, keras.layers.BatchNormalization):
            shape = layer.moving_mean.shape
            layer.moving_mean.assign(rng.normal(0.0, 0.2, shape))
            layer.moving_variance.assign(rng.uniform(0.5, 2.0, shape))
            layer.gamma.assign(rng.uniform(0.5, 1.5, shape))
            layer.beta.assign(rng.normal(0.0, 0.2, shape))


def test_fold_batch_normalization_on_hand_built_pairs():
    """Conv2D, DepthwiseConv2D (multiplier 2) and SeparableConv2D with a bias fold; a shared
    convolution (two batch norms) and one with an activation do not."""
    inputs = keras.Input((9, 9, 3))
    x = keras.layers.BatchNormalization(name="bn_conv")(keras.layers.Conv2D(4, 3, use_bias=False, name="conv")(inputs))
    x = keras.layers.DepthwiseConv2D(3, depth_multiplier=2, use_bias=False, padding="same", name="dw")(x)
    x = keras.layers.BatchNormalization(name="bn_dw")(x)
    x = keras.layers.SeparableConv2D(5, 3, padding="same", name="sep")(x)
    x = keras.layers.BatchNormalization(name="bn_sep")(x)
    shared = keras.layers.Conv2D(5, 1, name="shared")
    a = keras.layers.BatchNormalization(name="bn_shared_a")(shared(x))
    b = keras.layers.BatchNormalization(name="bn_shared_b")(shared(x))
    c = keras.layers.Conv2D(5, 1, activation="relu", name="relu_conv")(a + b)
    outputs = keras.layers.BatchNormalization(name="bn_relu")(c)
    toy = keras.Model(inputs, outputs)
    _randomise_batch_norms(toy)
    folded = fold_batch_normalization(toy)
    identities = {layer.name for layer in folded.layers if isinstance(layer, keras.layers.Identity)}
    assert identities == {"bn_conv", "bn_dw", "bn_sep"}
    assert folded.get_layer("conv").use_bias and not toy.get_layer("conv").use_bias
    x = np.random.default_rng(1).normal(0, 1, (2, 9, 9, 3)).astype("float32")
    np.testing.assert_allclose(folded(x), toy(x, training=False), rtol=1e-4, atol=1e-4)
    # By hand for the first pair: conv output scaled by γ/√(σ²+ε), shifted by β − μ·scale.
    bn = toy.get_layer("bn_conv")
    conv_out = np.asarray(toy.get_layer("conv")(x))
    scale = bn.gamma.numpy() / np.sqrt(bn.moving_variance.numpy() + bn.epsilon)
    expected = conv_out * scale + bn.beta.numpy() - bn.moving_mean.numpy() * scale
    np.testing.assert_allclose(folded.get_layer("conv")(x), expected, rtol=1e-4, atol=1e-5)


def test_fold_batch_normalization_keeps_efficientpose_outputs():
    training_model, _ = model.build_EfficientPose(0, num_classes=3, input_size=TINY)
    _randomise_batch_norms(training_model, seed=2)
    folded = fold_batch_normalization(training_model)
    num_norms = sum(isinstance(layer, keras.layers.BatchNormalization) for layer in training_model.layers)
    num_folded = sum(isinstance(layer, keras.layers.Identity) for layer in folded.layers)
    assert (num_norms, num_folded) == (108, 78)  # all but the 2 × 3 × 5 of the shared class/box convs
    image = np.random.default_rng(3).uniform(0, 255, (1, TINY, TINY, 3)).astype("float32")
    reference = training_model([image, CAMERA], training=False)
    outputs = folded([image, CAMERA], training=False)
    for name in reference:
        expected = np.asarray(reference[name])
        np.testing.assert_allclose(outputs[name], expected, rtol=1e-3, atol=1e-3 * np.abs(expected).max(), err_msg=name)
