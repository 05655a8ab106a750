"""Optimisers of the training: keras' Adam with TensorFlow's fused update kernel.

Example:
    >>> optimizer = FusedAdam(learning_rate=1e-4, clipnorm=0.001)  # doctest: +SKIP
"""
import keras
import tensorflow as tf


@keras.saving.register_keras_serializable(package="EfficientPose")
class FusedAdam(keras.optimizers.Adam):
    """``keras.optimizers.Adam``, whose per-variable update is TensorFlow's ``ResourceApplyAdam``.

    The same algorithm, hyperparameters, variables (so checkpoints and ``--resume`` are those of
    keras' Adam) and the same handling of clipnorm, weight decay and distribution, which keras
    does outside ``update_step``. keras writes the update as ~15 graph ops per variable; at φ=0
    that is some 6,000 ops per train step for 392 variables. The fused kernel does the moment and
    weight updates in one op:

        m ← β₁ m + (1 − β₁) g,    v ← β₂ v + (1 − β₂) g²,
        θ ← θ − lr · sqrt(1 − β₂ᵗ) / (1 − β₁ᵗ) · m / (sqrt(v) + ε),

    which is keras' update (tests/test_training_optimizers.py checks both against NumPy). The
    smaller graph takes less time and memory to build and run (tests/bench/bench_train.py measures
    the step). AMSGrad and other backends fall back to keras' code.
    """

    def update_step(self, gradient, variable, learning_rate):
        if self.amsgrad or keras.backend.backend() != "tensorflow":
            return super().update_step(gradient, variable, learning_rate)
        dtype = variable.dtype
        local_step = tf.cast(self.iterations + 1, dtype)
        index = self._get_variable_index(variable)
        return tf.raw_ops.ResourceApplyAdam(
            var=variable.handle,
            m=self._momentums[index].handle,
            v=self._velocities[index].handle,
            beta1_power=tf.pow(tf.cast(self.beta_1, dtype), local_step),
            beta2_power=tf.pow(tf.cast(self.beta_2, dtype), local_step),
            lr=tf.cast(learning_rate, dtype),
            beta1=tf.cast(self.beta_1, dtype),
            beta2=tf.cast(self.beta_2, dtype),
            epsilon=tf.cast(self.epsilon, dtype),
            grad=tf.cast(gradient, dtype),
        )
