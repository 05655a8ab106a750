"""training.optimizers: FusedAdam against Kingma & Ba's algorithm in NumPy and against keras' Adam."""
import numpy as np
import pytest

from training.optimizers import FusedAdam


def _numpy_adam(weights, gradients, lr, beta_1=0.9, beta_2=0.999, epsilon=1e-7, clipnorm=None):
    """Kingma & Ba 2015, Algorithm 1, with keras' per-tensor clipnorm; returns the weights after each step."""
    m, v, trajectory = np.zeros_like(weights), np.zeros_like(weights), []
    for t, g in enumerate(gradients, start=1):
        if clipnorm is not None:
            g = g * min(1.0, clipnorm / np.linalg.norm(g))
        m = beta_1 * m + (1 - beta_1) * g
        v = beta_2 * v + (1 - beta_2) * g * g
        weights = weights - lr * np.sqrt(1 - beta_2**t) / (1 - beta_1**t) * m / (np.sqrt(v) + epsilon)
        trajectory.append(weights)
    return trajectory


def _graph_step(optimizer, variable):
    import tensorflow as tf

    @tf.function
    def step(gradient):
        optimizer.apply([gradient], [variable])

    return step


@pytest.mark.parametrize("clipnorm", [None, 0.05])
def test_fused_adam_matches_numpy_and_keras_adam(clipnorm):
    import keras
    import tensorflow as tf

    rng = np.random.default_rng(3)
    initial = rng.normal(size=(4, 3)).astype("float32")
    gradients = [rng.normal(size=(4, 3)).astype("float32") for _ in range(5)]
    expected = _numpy_adam(initial.astype(np.float64), gradients, 0.01, clipnorm=clipnorm)
    paths = []
    for optimizer in (FusedAdam(0.01, clipnorm=clipnorm), keras.optimizers.Adam(0.01, clipnorm=clipnorm)):
        variable = keras.Variable(initial, name="kernel")
        optimizer.build([variable])
        step = _graph_step(optimizer, variable)
        for gradient, weights in zip(gradients, expected):
            step(tf.constant(gradient))
            np.testing.assert_allclose(variable.numpy(), weights, rtol=1e-5, atol=1e-6)
        assert int(optimizer.iterations.numpy()) == len(gradients)
        paths.append([(v.path.split("/", 1)[1], tuple(v.shape)) for v in optimizer.variables])
    # The same optimiser variables as keras' Adam (weight files store them by position).
    assert paths[0] == paths[1] and len(paths[0]) == 4
