"""EfficientPose training losses: focal, smooth L1 and the ADD / ADD-S transformation loss.

Each loss takes the target tensor of the output with the same name (docs/CONVENTIONS.md): the
last column of every target is the anchor state (1 positive, 0 negative, -1 ignore). All losses
are registered ``keras.losses.Loss`` subclasses, so compiled models save and load in safe mode.

Example:
    >>> import numpy as np
    >>> losses, loss_weights = efficientpose_losses(np.zeros((1, 8, 3)))
    >>> sorted(losses), loss_weights["transformation"]
    (['classification', 'regression', 'transformation'], 0.02)
"""
import keras
import numpy as np
import tensorflow as tf
from keras import ops

from core.anchors import (
    CLASS_COLUMN,
    ROTATION_COLUMNS,
    STATE_COLUMN,
    STATE_IGNORE,
    STATE_POSITIVE,
    SYMMETRIC_COLUMN,
    TRANSLATION_COLUMNS,
)
from core.config import LOSS_WEIGHTS, TRANSFORMATION_LOSS_FORMS  # paper eq. 12; the loss forms

PACKAGE = "EfficientPose"

# Focal loss (Lin et al. 2017, eq. 5) with EfficientPose's α and γ.
FOCAL_ALPHA = 0.25
FOCAL_GAMMA = 1.5
# Smooth L1 (Girshick 2015) with keras-retinanet's σ: quadratic below |x| < 1/σ².
SMOOTH_L1_SIGMA = 3.0
PROBABILITY_EPSILON = 1e-7

# Squared-angle threshold of axis_angle_to_matrix_ops: the series up to x^4 is exact to float32 below it.
SMALL_ANGLE_SQUARED_OPS = 1e-4


def axis_angle_to_matrix_ops(rvec):
    """Rodrigues' formula in ``keras.ops``, for the transformation loss (the graph twin of
    ``core.geometry.axis_angle_to_matrix``).

    Uses the same division-free form as ``core.geometry.axis_angle_to_matrix``. The norm is never taken
    of zero (a where-trick substitutes 1 in the unused branch) and both coefficients switch to
    their Taylor series near θ = 0, so values and gradients stay finite at r = 0 and at |r| = π.

    Args:
        rvec (Tensor): (..., 3) rotation vectors, radians.

    Returns:
        Tensor: (..., 3, 3) rotation matrices, dtype of ``rvec``.
    """
    rvec = ops.convert_to_tensor(rvec)
    x, y, z = rvec[..., 0], rvec[..., 1], rvec[..., 2]
    angle_squared = x * x + y * y + z * z
    small = angle_squared < SMALL_ANGLE_SQUARED_OPS
    safe_angle = ops.sqrt(ops.where(small, ops.ones_like(angle_squared), angle_squared))
    half = 0.5 * safe_angle
    first = ops.where(
        small,
        1.0 - angle_squared / 6.0 + angle_squared * angle_squared / 120.0,
        ops.sin(safe_angle) / safe_angle,
    )
    half_sinc = ops.where(
        small,
        1.0 - angle_squared / 24.0 + angle_squared * angle_squared / 1920.0,
        ops.sin(half) / half,
    )
    second = 0.5 * half_sinc * half_sinc
    # [r]x² = r·rᵀ − θ²·I
    rows = [
        [1.0 + second * (x * x - angle_squared), second * x * y - first * z, second * x * z + first * y],
        [second * x * y + first * z, 1.0 + second * (y * y - angle_squared), second * y * z - first * x],
        [second * x * z - first * y, second * y * z + first * x, 1.0 + second * (z * z - angle_squared)],
    ]
    return ops.stack([ops.stack(row, axis=-1) for row in rows], axis=-2)


def _num_positive(state):
    """Number of positive anchors, at least 1 so that empty batches give 0 instead of NaN."""
    return ops.maximum(ops.sum(ops.cast(ops.equal(state, STATE_POSITIVE), "float32")), 1.0)


@keras.saving.register_keras_serializable(package=PACKAGE)
class FocalLoss(keras.losses.Loss):
    """Focal loss summed over non-ignored anchors, divided by the number of positive anchors.

    Args:
        alpha (float): weight of the positive class (0.25).
        gamma (float): focusing exponent (1.5).
        name (str): loss name.
        **kwargs: ``keras.losses.Loss`` arguments.

    Call args:
        y_true: (B, A, C + 1) one-hot classes and the anchor state.
        y_pred: (B, A, C) sigmoid scores.
    """

    def __init__(self, alpha=FOCAL_ALPHA, gamma=FOCAL_GAMMA, name="focal", **kwargs):
        super().__init__(name=name, **kwargs)
        self.alpha = float(alpha)
        self.gamma = float(gamma)

    def call(self, y_true, y_pred):
        labels, state = y_true[..., :-1], y_true[..., -1]
        probability = ops.clip(y_pred, PROBABILITY_EPSILON, 1.0 - PROBABILITY_EPSILON)
        is_object = ops.equal(labels, 1.0)
        alpha_factor = ops.where(is_object, self.alpha, 1.0 - self.alpha)
        focal_weight = alpha_factor * ops.where(is_object, 1.0 - probability, probability) ** self.gamma
        # Keras 2's binary_crossentropy on probabilities, which the original uses: clipped AND
        # PROBABILITY_EPSILON inside both logarithms (Keras 3's has no such term).
        cross_entropy = -(labels * ops.log(probability + PROBABILITY_EPSILON)
                          + (1.0 - labels) * ops.log(1.0 - probability + PROBABILITY_EPSILON))
        not_ignored = ops.cast(ops.not_equal(state, STATE_IGNORE), y_pred.dtype)[..., None]
        return ops.sum(focal_weight * cross_entropy * not_ignored) / _num_positive(state)

    def get_config(self):
        return {**super().get_config(), "alpha": self.alpha, "gamma": self.gamma}


@keras.saving.register_keras_serializable(package=PACKAGE)
class SmoothL1Loss(keras.losses.Loss):
    """Smooth L1 over the box deltas of positive anchors, divided by their number.

    Args:
        sigma (float): 3.0; the loss is quadratic for |x| < 1 / σ².
        name (str): loss name.
        **kwargs: ``keras.losses.Loss`` arguments.

    Call args:
        y_true: (B, A, 4 + 1) box deltas and the anchor state.
        y_pred: (B, A, 4) predicted deltas.
    """

    def __init__(self, sigma=SMOOTH_L1_SIGMA, name="smooth_l1", **kwargs):
        super().__init__(name=name, **kwargs)
        self.sigma = float(sigma)

    def call(self, y_true, y_pred):
        targets, state = y_true[..., :-1], y_true[..., -1]
        sigma_squared = self.sigma**2
        difference = ops.abs(y_pred - targets)
        per_value = ops.where(
            difference < 1.0 / sigma_squared,
            0.5 * sigma_squared * difference**2,
            difference - 0.5 / sigma_squared,
        )
        positive = ops.cast(ops.equal(state, STATE_POSITIVE), y_pred.dtype)[..., None]
        return ops.sum(per_value * positive) / _num_positive(state)

    def get_config(self):
        return {**super().get_config(), "sigma": self.sigma}


def _safe_norm(vectors):
    """Euclidean norm over the last axis with a zero (not NaN) gradient at the zero vector."""
    squared = ops.sum(vectors * vectors, axis=-1)
    nonzero = squared > 0.0
    return ops.where(nonzero, ops.sqrt(ops.where(nonzero, squared, 1.0)), 0.0)


def _nearest_point_indices(estimated_points, target_points):
    """For every estimated point, the index of the closest target point (ADD-S matching).

    One (M, M) distance matrix per anchor via ``tf.map_fn`` keeps memory at O(M²) instead of
    O(P·M²). The indices carry no gradient; the distance to the matched point does.
    """
    num_points = estimated_points.shape[1]

    def nearest(pair):
        estimated, target = pair
        squared = (
            ops.sum(estimated**2, axis=-1)[:, None]
            - 2.0 * ops.matmul(estimated, ops.transpose(target))
            + ops.sum(target**2, axis=-1)[None, :]
        )
        return ops.cast(ops.argmin(squared, axis=-1), "int32")

    return tf.map_fn(
        nearest,
        (tf.stop_gradient(estimated_points), tf.stop_gradient(target_points)),
        fn_output_signature=tf.TensorSpec((num_points,), tf.int32),
    )


@keras.saving.register_keras_serializable(package=PACKAGE)
class TransformationLoss(keras.losses.Loss):
    """Mean point distance of the class's model points under the estimated and target poses.

    ADD (paper eq. 9): mean over the M points of |(R̂ p + t̂) − (R p + t)|.
    ADD-S (eq. 10), for anchors flagged symmetric: each transformed point is matched to the
    closest target point instead. Both are in the dataset unit and averaged over the positive
    anchors; negative and ignored anchors are gathered away first, so nothing of size A·M is
    built, and with no positives the loss is 0. With ``form="separate"`` the estimated points take
    the target translation, and |t̂ − t| is added (``core.config.TRANSFORMATION_LOSS_FORMS``).

    Args:
        model_points (np.ndarray | list): (C, M, 3) model points per class, dataset unit.
        form (str): one of :data:`TRANSFORMATION_LOSS_FORMS` ("add", the paper's, by default).
        name (str): loss name.
        **kwargs: ``keras.losses.Loss`` arguments.

    Call args:
        y_true: (B, A, 11) transformation target (columns as in ``core/anchors.py``).
        y_pred: (B, A, 6) axis-angle (radians) then translation (dataset unit).
    """

    def __init__(self, model_points, form="add", name="transformation", **kwargs):
        super().__init__(name=name, **kwargs)
        if form not in TRANSFORMATION_LOSS_FORMS:
            raise ValueError(f"TransformationLoss: form must be one of {TRANSFORMATION_LOSS_FORMS}, got {form!r}")
        self.form = form
        points = np.asarray(model_points, dtype=np.float32)
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"TransformationLoss: model_points must be (C, M, 3), got {points.shape}")
        self.model_points = points

    def call(self, y_true, y_pred):
        targets = ops.reshape(y_true, (-1, ops.shape(y_true)[-1]))
        estimates = ops.reshape(y_pred, (-1, ops.shape(y_pred)[-1]))
        # Dynamic-size gathers: keras.ops has no boolean mask, so tf.where supplies the indices.
        positive = tf.where(ops.equal(targets[:, STATE_COLUMN], STATE_POSITIVE))[:, 0]
        targets = ops.take(targets, positive, axis=0)
        estimates = ops.take(estimates, positive, axis=0)

        classes = ops.cast(targets[:, CLASS_COLUMN], "int32")
        points = ops.take(ops.convert_to_tensor(self.model_points, dtype=y_pred.dtype), classes, axis=0)
        separate = self.form == "separate"
        target_translations = targets[:, TRANSLATION_COLUMNS]
        estimated = self._transform(points, estimates[:, 0:3], target_translations if separate else estimates[:, 3:6])
        target = self._transform(points, targets[:, ROTATION_COLUMNS], target_translations)

        symmetric = tf.where(ops.equal(targets[:, SYMMETRIC_COLUMN], 1.0))[:, 0]
        symmetric_target = ops.take(target, symmetric, axis=0)
        nearest = _nearest_point_indices(ops.take(estimated, symmetric, axis=0), symmetric_target)
        matched = tf.gather(symmetric_target, nearest, batch_dims=1)
        target = tf.tensor_scatter_nd_update(target, symmetric[:, None], matched)

        per_anchor = ops.mean(_safe_norm(estimated - target), axis=-1)
        if separate:
            per_anchor = per_anchor + _safe_norm(estimates[:, 3:6] - target_translations)
        num_positive = ops.maximum(ops.cast(ops.shape(per_anchor)[0], y_pred.dtype), 1.0)
        return ops.sum(per_anchor) / num_positive

    @staticmethod
    def _transform(points, rotation_vectors, translations):
        rotations = axis_angle_to_matrix_ops(rotation_vectors)
        return ops.einsum("pij,pmj->pmi", rotations, points) + translations[:, None, :]

    def get_config(self):
        return {**super().get_config(), "model_points": self.model_points.tolist(), "form": self.form}


def focal(alpha=FOCAL_ALPHA, gamma=FOCAL_GAMMA):
    """Focal classification loss (α 0.25, γ 1.5), normalised by the positive anchors."""
    return FocalLoss(alpha=alpha, gamma=gamma)


def smooth_l1(sigma=SMOOTH_L1_SIGMA):
    """Smooth L1 box-regression loss (σ 3) over the positive anchors."""
    return SmoothL1Loss(sigma=sigma)


def transformation_loss(model_points, form="add"):
    """ADD / ADD-S transformation loss for (C, M, 3) model points (``form``: see TransformationLoss)."""
    return TransformationLoss(model_points, form=form)


def efficientpose_losses(model_points=None, alpha=FOCAL_ALPHA, gamma=FOCAL_GAMMA, sigma=SMOOTH_L1_SIGMA,
                         loss_weights=None, transformation_form="add"):
    """Losses and weights to ``compile`` a training model with.

    Args:
        model_points (np.ndarray | None): (C, M, 3) model points; None for the vanilla
            EfficientDet (no transformation loss).
        alpha (float): focal α.
        gamma (float): focal γ.
        sigma (float): smooth-L1 σ.
        loss_weights (dict | None): overrides of ``LOSS_WEIGHTS`` (paper eq. 12).
        transformation_form (str): "add" (the paper's) or "separate" (:data:`TRANSFORMATION_LOSS_FORMS`).

    Returns:
        tuple[dict, dict]: ``loss`` and ``loss_weights`` keyed by the training model's outputs.

    Example:
        >>> losses, weights = efficientpose_losses(model_points)  # doctest: +SKIP
        >>> training_model.compile(optimizer="adam", loss=losses, loss_weights=weights)  # doctest: +SKIP
    """
    losses = {"classification": focal(alpha, gamma), "regression": smooth_l1(sigma)}
    if model_points is not None:
        losses["transformation"] = transformation_loss(model_points, transformation_form)
    weights = {**LOSS_WEIGHTS, **(loss_weights or {})}
    unknown = set(weights) - set(LOSS_WEIGHTS)
    if unknown:
        raise ValueError(f"efficientpose_losses: unknown loss_weights keys {sorted(unknown)}")
    return losses, {key: float(weights[key]) for key in losses}
