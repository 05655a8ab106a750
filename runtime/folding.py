"""Batch norms folded into the convolutions before them: the inference and export transform of a
trained model (``runtime.keras_predictors`` and ``runtime.export.saved_model`` run every Keras model
through it)."""
import keras

from weights.loading import set_layer_weights

_FOLDABLE_CONVOLUTIONS = (keras.layers.Conv2D, keras.layers.DepthwiseConv2D, keras.layers.SeparableConv2D)


def _foldable_pairs(model):
    """{convolution name: the BatchNormalization that alone consumes its output}.

    A pair folds only when the convolution is used once, is linear, feeds nothing but the batch
    norm, and both work on the last axis. The class and box subnets share their convolutions
    across levels with one batch norm per level, so those stay as they are.
    """
    pairs = {}
    for layer in model.layers:
        if not isinstance(layer, keras.layers.BatchNormalization) or len(layer._inbound_nodes) != 1:
            continue
        parents = layer._inbound_nodes[0].parent_nodes
        if len(parents) != 1 or layer.axis not in (-1, len(layer.input.shape) - 1):
            continue
        convolution = parents[0].operation
        if (
            isinstance(convolution, _FOLDABLE_CONVOLUTIONS)
            and len(convolution._inbound_nodes) == 1
            and len(convolution._outbound_nodes) == 1
            and convolution.get_config().get("activation") == "linear"
            and convolution.data_format == "channels_last"
        ):
            pairs[convolution.name] = layer
    return pairs


def _folded_weights(convolution, batch_norm):
    """Kernels and bias of ``convolution`` with the inference-mode ``batch_norm`` folded in."""
    mean = keras.ops.convert_to_numpy(batch_norm.moving_mean)
    variance = keras.ops.convert_to_numpy(batch_norm.moving_variance)
    gamma = keras.ops.convert_to_numpy(batch_norm.gamma) if batch_norm.scale else 1.0
    beta = keras.ops.convert_to_numpy(batch_norm.beta) if batch_norm.center else 0.0
    scale = gamma / (variance + batch_norm.epsilon) ** 0.5
    weights = convolution.get_weights()
    bias = weights.pop() if convolution.use_bias else 0.0
    if isinstance(convolution, keras.layers.SeparableConv2D):
        weights[1] = weights[1] * scale  # the pointwise kernel makes the output channels
    elif isinstance(convolution, keras.layers.DepthwiseConv2D):
        kernel = weights[0]  # (h, w, in, multiplier): output channel in * multiplier + m
        weights[0] = kernel * scale.reshape(kernel.shape[2], kernel.shape[3])
    else:
        weights[0] = weights[0] * scale
    return [*weights, (bias - mean) * scale + beta]


def fold_batch_normalization(model):
    """A copy of an inference model with each batch norm folded into the convolution before it.

    In inference mode a batch norm is an affine map per channel, so ``conv → BN`` equals one
    convolution with scaled kernels and a bias. Keras 3 runs batch norm as separate multiply and
    add passes over the feature map, while a convolution with a bias fuses with its activation in
    TensorFlow's CPU graph optimiser; at φ=0 this folds 78 of the 108 batch norms (the backbone's
    and the BiFPN's). ``tests/bench/bench_network.py`` measures the speed-up (the README quotes it).

    Use it for inference and export only: the copy does not share weights with ``model``, so it
    must be made after training. Outputs equal the original's up to float rounding.

    Args:
        model (keras.Model): a functional model, e.g. the prediction model of
            ``model.build_EfficientPose``.

    Returns:
        keras.Model: the folded copy (same inputs, outputs and layer names; folded batch norms
        become ``Identity`` layers).
    """
    pairs = _foldable_pairs(model)
    folded_norms = {batch_norm.name for batch_norm in pairs.values()}

    def clone(layer):
        if layer.name in folded_norms:
            return keras.layers.Identity(name=layer.name)
        config = layer.get_config()
        if layer.name in pairs:
            config["use_bias"] = True
        return layer.__class__.from_config(config)

    folded = keras.models.clone_model(model, clone_function=clone)
    for layer in model.layers:
        if layer.name in folded_norms or not layer.weights:
            continue
        weights = _folded_weights(layer, pairs[layer.name]) if layer.name in pairs else layer.get_weights()
        set_layer_weights(folded.get_layer(layer.name), weights)
    return folded
