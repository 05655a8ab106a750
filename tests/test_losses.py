"""Losses against independent NumPy / SciPy / OpenCV references (issue 4)."""
import cv2
import keras
import numpy as np
import pytest
import tensorflow as tf
from scipy.spatial import cKDTree

import losses


def _states(rng, shape):
    return rng.choice([-1.0, 0.0, 1.0], size=shape, p=[0.2, 0.5, 0.3])


def test_focal_matches_numpy():
    rng = np.random.default_rng(0)
    state = _states(rng, (2, 30))
    labels = np.zeros((2, 30, 3))
    positive = state == 1
    labels[positive, rng.integers(0, 3, positive.sum())] = 1
    y_true = np.concatenate([labels, state[..., None]], -1).astype("float32")
    y_pred = rng.uniform(0.01, 0.99, (2, 30, 3)).astype("float32")
    value = float(losses.focal(alpha=0.25, gamma=1.5)(y_true, y_pred))

    # The original's formula (Keras 2's binary_crossentropy): clip to [1e-7, 1 - 1e-7], then 1e-7
    # inside both logarithms.
    p = np.clip(y_pred.astype(np.float64), 1e-7, 1 - 1e-7)
    alpha = np.where(labels == 1, 0.25, 0.75)
    weight = alpha * np.where(labels == 1, 1 - p, p) ** 1.5
    bce = -(labels * np.log(p + 1e-7) + (1 - labels) * np.log(1 - p + 1e-7))
    expected = (weight * bce)[state != -1].sum() / max(1, positive.sum())
    assert value == pytest.approx(expected, rel=1e-6)


def test_focal_log_epsilon_on_saturated_scores():
    """By hand, in float32 as both codes run: a positive scored 0 is clipped to 1e-7 and costs
    0.25 · (1 − 1e-7)^1.5 · −log(1e-7 + 1e-7) = 0.25 · 15.42; a negative scored 1 is clipped to
    float32(1 − 1e-7) = 1 − 2^-23 and costs 0.75 · −log(2^-23 + 1e-7) = 0.75 · 15.33. Without the
    1e-7 inside the logs (Keras 3's binary cross-entropy) they would cost −log(1e-7) = 16.12 and
    −log(2^-23) = 15.94."""
    y_true = np.array([[[0.0, 0.0], [1.0, 1.0]]], "float32")  # a negative, then a positive
    y_pred = np.array([[[1.0], [0.0]]], "float32")
    value = float(losses.focal()(y_true, y_pred))
    negative = 0.75 * (1 - 2.0**-23) ** 1.5 * -np.log(2.0**-23 + 1e-7)
    positive = 0.25 * (1 - 1e-7) ** 1.5 * -np.log(2e-7)
    assert value == pytest.approx(negative + positive, rel=1e-5)


def test_smooth_l1_matches_numpy():
    rng = np.random.default_rng(1)
    state = _states(rng, (2, 40))
    targets = rng.normal(0, 0.3, (2, 40, 4))
    y_true = np.concatenate([targets, state[..., None]], -1).astype("float32")
    y_pred = rng.normal(0, 0.3, (2, 40, 4)).astype("float32")
    value = float(losses.smooth_l1(sigma=3.0)(y_true, y_pred))

    x = np.abs(y_pred - targets)
    per_value = np.where(x < 1 / 9, 4.5 * x**2, x - 0.5 / 9)
    expected = per_value[state == 1].sum() / max(1, (state == 1).sum())
    assert value == pytest.approx(expected, rel=1e-5)


def test_focal_and_smooth_l1_zero_positives_are_finite():
    y_true = np.zeros((1, 5, 3), "float32")  # all negative
    value = float(losses.focal()(y_true, np.full((1, 5, 2), 0.01, "float32")))
    assert np.isfinite(value) and value > 0
    assert float(losses.smooth_l1()(np.zeros((1, 5, 5), "float32"), np.ones((1, 5, 4), "float32"))) == 0.0


def _pose_target(rvec, tvec, symmetric, class_index, state):
    row = np.zeros(11)
    row[0:3], row[3:6], row[6:8] = rvec, tvec, 0.0
    row[8], row[9], row[10] = symmetric, class_index, state
    return row


def _reference_distance(points, r_est, t_est, r_gt, t_gt, symmetric):
    estimated = points @ cv2.Rodrigues(np.asarray(r_est, np.float64))[0].T + t_est
    target = points @ cv2.Rodrigues(np.asarray(r_gt, np.float64))[0].T + t_gt
    if symmetric:
        return cKDTree(target).query(estimated, k=1)[0].mean()  # ADD-S (bop_toolkit style)
    return np.linalg.norm(estimated - target, axis=1).mean()  # ADD


def _hand_built_case(form="add"):
    """Eight anchors of 2 images; the expected loss by the NumPy reference, per ``form``: "add" the
    paper's ADD(-S), "separate" ADD(-S) of the rotation at the target translation + |t_est - t_gt|."""
    rng = np.random.default_rng(2)
    model_points = rng.normal(0, 40, (2, 60, 3)).astype("float32")
    rows, estimates, expected = [], [], []
    specs = [  # (state, symmetric, class)
        (1, 0, 0), (0, 0, 1), (1, 1, 1), (-1, 1, 0), (1, 1, 0), (1, 0, 1), (0, 1, 1), (1, 0, 0),
    ]
    for state, symmetric, class_index in specs:
        r_gt, t_gt = rng.normal(0, 1, 3), rng.normal([0, 0, 800], [50, 50, 100])
        r_est, t_est = r_gt + rng.normal(0, 0.3, 3), t_gt + rng.normal(0, 20, 3)
        rows.append(_pose_target(r_gt, t_gt, symmetric, class_index, state))
        estimates.append(np.concatenate([r_est, t_est]))
        if state == 1 and form == "add":
            expected.append(_reference_distance(model_points[class_index], r_est, t_est, r_gt, t_gt, symmetric))
        elif state == 1:
            expected.append(_reference_distance(model_points[class_index], r_est, t_gt, r_gt, t_gt, symmetric)
                            + np.linalg.norm(t_est - t_gt))
    y_true = np.array(rows, "float32").reshape(2, 4, 11)
    y_pred = np.array(estimates, "float32").reshape(2, 4, 6)
    return model_points, y_true, y_pred, float(np.mean(expected))


def test_transformation_loss_equals_numpy_add_and_adds():
    model_points, y_true, y_pred, expected = _hand_built_case()
    value = float(losses.transformation_loss(model_points)(y_true, y_pred))
    assert value == pytest.approx(expected, rel=1e-4)


def test_separate_form_equals_numpy_and_bounds_add_from_above():
    model_points, y_true, y_pred, expected = _hand_built_case("separate")
    value = float(losses.transformation_loss(model_points, form="separate")(y_true, y_pred))
    assert value == pytest.approx(expected, rel=1e-4)
    assert value > _hand_built_case("add")[3]  # the triangle inequality, strict for these random poses
    perfect = y_pred.copy()
    perfect[..., :6] = y_true[..., :6]
    assert float(losses.transformation_loss(model_points, form="separate")(y_true, perfect)) == pytest.approx(0.0, abs=1e-3)


def test_separate_form_keeps_the_rotation_gradient_under_a_translation_error():
    """A centred model, a 2° rotation error and a 60 mm translation error: under ADD every point's
    gradient is nearly parallel to Δt and the rotation gradients of the points cancel (to first
    order); the separate form keeps the rotation's own gradient, as large as without Δt."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], "float32")[None] * 50
    y_true = np.array([[_pose_target([0.0, 0.0, 0.0], [0, 0, 800], 0, 0, 1)]], "float32")
    small = np.deg2rad(2.0)

    def rotation_gradient(form, translation_error):
        y_pred = tf.Variable(np.array([[[small, 0, 0, translation_error, 0, 800]]], "float32"))
        with tf.GradientTape() as tape:
            value = losses.transformation_loss(corners, form=form)(y_true, y_pred)
        return np.linalg.norm(tape.gradient(value, y_pred).numpy()[0, 0, :3])

    no_error = rotation_gradient("add", 0.0)
    assert rotation_gradient("separate", 60.0) == pytest.approx(no_error, rel=1e-3)
    assert rotation_gradient("add", 60.0) < 0.1 * no_error


def test_adds_is_below_add_for_symmetric_object():
    """A rotation of a symmetric cube by 90° costs 0 under ADD-S but not under ADD."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], "float32")[None] * 50
    quarter_turn = [0.0, 0.0, np.pi / 2]
    row_sym = _pose_target([0, 0, 0], [0, 0, 500], 1, 0, 1)
    row_add = _pose_target([0, 0, 0], [0, 0, 500], 0, 0, 1)
    y_pred = np.array([[quarter_turn + [0, 0, 500]]], "float32")
    loss = losses.transformation_loss(corners)
    assert float(loss(np.array([[row_sym]], "float32"), y_pred)) == pytest.approx(0.0, abs=1e-3)
    assert float(loss(np.array([[row_add]], "float32"), y_pred)) > 50.0


def test_transformation_loss_zero_positives_is_zero():
    model_points, y_true, y_pred, _ = _hand_built_case()
    y_true[..., 10] = np.where(y_true[..., 10] == 1, 0, y_true[..., 10])
    value = float(losses.transformation_loss(model_points)(y_true, y_pred))
    assert value == 0.0


@pytest.mark.parametrize("angle", [0.0, np.pi])
@pytest.mark.parametrize("symmetric", [0, 1])
def test_transformation_loss_gradients_finite(angle, symmetric):
    """Finite gradients at r = 0 and |r| = π, also when estimate and target coincide."""
    model_points = np.random.default_rng(3).normal(0, 30, (1, 20, 3)).astype("float32")
    rvec = np.array([angle, 0.0, 0.0])
    y_true = np.array([[_pose_target(rvec, [0, 0, 500], symmetric, 0, 1)] * 2], "float32")
    y_pred = tf.Variable(np.array([[[angle, 0, 0, 0, 0, 500], [angle, 0, 0, 5, 0, 500]]], "float32"))
    with tf.GradientTape() as tape:
        value = losses.transformation_loss(model_points)(y_true, y_pred)
    gradient = tape.gradient(value, y_pred).numpy()
    assert np.isfinite(float(value)) and np.all(np.isfinite(gradient))
    assert np.abs(gradient[0, 1, 3]) > 0  # the displaced anchor does get a gradient


def test_loss_configs_round_trip_and_weights():
    model_points = np.zeros((2, 4, 3), "float32")
    loss_dict, weights = losses.efficientpose_losses(model_points, alpha=0.3, gamma=2.0, sigma=2.0,
                                                     loss_weights={"transformation": 0.1})
    assert weights == {"classification": 1.0, "regression": 1.0, "transformation": 0.1}
    assert loss_dict["classification"].get_config()["alpha"] == 0.3
    assert loss_dict["classification"].get_config()["gamma"] == 2.0
    assert loss_dict["regression"].get_config()["sigma"] == 2.0
    for loss in loss_dict.values():
        restored = keras.saving.deserialize_keras_object(keras.saving.serialize_keras_object(loss))
        assert type(restored) is type(loss) and restored.get_config() == loss.get_config()
    assert losses.efficientpose_losses()[1] == {"classification": 1.0, "regression": 1.0}
    assert losses.LOSS_WEIGHTS["transformation"] == 0.02
    separate = losses.efficientpose_losses(model_points, transformation_form="separate")[0]["transformation"]
    assert keras.saving.deserialize_keras_object(keras.saving.serialize_keras_object(separate)).form == "separate"
    with pytest.raises(ValueError, match="form must be one of"):
        losses.transformation_loss(model_points, form="adds")
    with pytest.raises(ValueError, match="unknown loss_weights"):
        losses.efficientpose_losses(loss_weights={"rotation": 1.0})
    with pytest.raises(ValueError, match="model_points"):
        losses.transformation_loss(np.zeros((4, 3)))
