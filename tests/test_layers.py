"""Custom layers against independent NumPy references (issue 4)."""
import numpy as np
import pytest

import layers
from core import anchors as anchor_lib
from core.anchors import anchors_for_shape
from tests.layer_testing import run_layer_test

INPUT_SIZE = (128, 128)


@pytest.fixture(scope="module")
def tiny_anchors():
    return anchors_for_shape(INPUT_SIZE)


def test_wbifpn_add_fast_normalised_fusion(tmp_path):
    rng = np.random.default_rng(0)
    inputs = [rng.normal(size=(2, 4, 4, 3)).astype("float32") for _ in range(3)]
    run_layer_test(layers.wBiFPNAdd, {"epsilon": 1e-3}, inputs, tmp_path, expected_output_shape=(2, 4, 4, 3))

    layer = layers.wBiFPNAdd(epsilon=1e-4)
    layer(inputs)
    np.testing.assert_allclose(layer.get_weights()[0], [1 / 3] * 3, rtol=1e-6)
    layer.set_weights([np.array([2.0, -1.0, 0.5], "float32")])
    # ReLU drops the negative weight: (2 a + 0.5 c) / (2.5 + ε)
    expected = (2.0 * inputs[0] + 0.5 * inputs[2]) / (2.5 + 1e-4)
    np.testing.assert_allclose(np.asarray(layer(inputs)), expected, rtol=1e-5, atol=1e-6)


def test_regress_boxes_matches_numpy(tmp_path, tiny_anchors):
    anchors, _ = tiny_anchors
    deltas = np.random.default_rng(1).normal(size=(2, len(anchors), 4)).astype("float32")
    kwargs = {"input_size": [128, 128]}
    output = run_layer_test(layers.RegressBoxes, kwargs, deltas, tmp_path)
    # The original's bbox_transform_inv, written out: deltas are (ty, tx, th, tw).
    a = anchors.astype(np.float64)
    width, height = a[:, 2] - a[:, 0], a[:, 3] - a[:, 1]
    cx, cy = a[:, 0] + width / 2, a[:, 1] + height / 2
    d = deltas.astype(np.float64)
    new_cx, new_cy = cx + d[..., 1] * width, cy + d[..., 0] * height
    new_w, new_h = np.exp(d[..., 3]) * width, np.exp(d[..., 2]) * height
    expected = np.stack([new_cx - new_w / 2, new_cy - new_h / 2, new_cx + new_w / 2, new_cy + new_h / 2], axis=-1)
    np.testing.assert_allclose(output, expected, rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(output, anchor_lib.decode_box_deltas(anchors, deltas), rtol=1e-5, atol=1e-3)


def test_regress_boxes_inverts_anchor_encoding(tiny_anchors):
    """Zero deltas give back the anchors themselves (ties the layer to anchors.py's layout)."""
    anchors, _ = tiny_anchors
    output = np.asarray(layers.RegressBoxes(INPUT_SIZE)(np.zeros((1, len(anchors), 4), "float32")))
    np.testing.assert_allclose(output[0], anchors, atol=1e-4)


def test_clip_boxes(tmp_path):
    image = np.zeros((2, 40, 60, 3), "float32")
    boxes = np.random.default_rng(2).uniform(-50, 120, (2, 7, 4)).astype("float32")
    output = run_layer_test(layers.ClipBoxes, {}, [image, boxes], tmp_path, expected_output_shape=(2, 7, 4))
    upper = np.array([59.0, 39.0, 59.0, 39.0])
    np.testing.assert_allclose(output, np.clip(boxes, 0.0, upper), rtol=0, atol=0)


def test_regress_translation_matches_numpy(tmp_path, tiny_anchors):
    _, translation_anchors = tiny_anchors
    raw = np.random.default_rng(3).normal(size=(2, len(translation_anchors), 3)).astype("float32")
    output = run_layer_test(layers.RegressTranslation, {"input_size": [128, 128]}, raw, tmp_path)
    t = translation_anchors.astype(np.float64)
    expected_x = t[:, 0] + raw[..., 0] * t[:, 2]
    expected_y = t[:, 1] + raw[..., 1] * t[:, 2]
    expected = np.stack([expected_x, expected_y, raw[..., 2]], axis=-1)
    np.testing.assert_allclose(output, expected, rtol=1e-4, atol=1e-4)


def test_calculate_txty_matches_numpy(tmp_path):
    rng = np.random.default_rng(4)
    center_tz = np.concatenate(
        [rng.uniform(0, 512, (3, 50, 2)), rng.uniform(0.2, 2.0, (3, 50, 1))], axis=-1
    ).astype("float32")
    camera = np.stack(
        [
            rng.uniform(400, 700, 3),  # fx
            rng.uniform(400, 700, 3),  # fy
            rng.uniform(200, 400, 3),  # px
            rng.uniform(150, 300, 3),  # py
            np.array([1000.0, 1.0, 10.0]),  # translation_scale
            rng.uniform(0.5, 1.5, 3),  # image_scale
        ],
        axis=-1,
    ).astype("float32")
    output = run_layer_test(layers.CalculateTxTy, {}, [center_tz, camera], tmp_path, expected_output_shape=(3, 50, 3))
    expected = np.zeros((3, 50, 3))
    for b in range(3):
        fx, fy, px, py, translation_scale, image_scale = camera[b].astype(np.float64)
        tz = center_tz[b, :, 2] * translation_scale
        expected[b, :, 0] = (center_tz[b, :, 0] / image_scale - px) * tz / fx
        expected[b, :, 1] = (center_tz[b, :, 1] / image_scale - py) * tz / fy
        expected[b, :, 2] = tz
    relative = np.abs(output - expected) / np.maximum(np.abs(expected), 1e-3)
    assert relative.max() < 1e-4


def test_calculate_txty_reprojects_with_opencv():
    """The recovered translation projects back onto the centre (cv2.projectPoints)."""
    cv2 = pytest.importorskip("cv2")
    K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    image_scale = 0.8
    center_input = np.array([[[300.0, 180.0, 0.9]]], "float32")
    camera = np.array([[K[0, 0], K[1, 1], K[0, 2], K[1, 2], 1000.0, image_scale]], "float32")
    translation = np.asarray(layers.CalculateTxTy()([center_input, camera]))[0, 0].astype(np.float64)
    projected, _ = cv2.projectPoints(translation[None], np.zeros(3), np.zeros(3), K, None)
    np.testing.assert_allclose(projected[0, 0], center_input[0, 0, :2] / image_scale, rtol=1e-5)
    assert translation[2] == pytest.approx(900.0, rel=1e-6)


def test_scale_rotation_and_rescale_boxes(tmp_path):
    rotation = np.random.default_rng(5).normal(size=(2, 5, 3)).astype("float32")
    output = run_layer_test(layers.ScaleRotation, {"factor": 2.5}, rotation, tmp_path)
    np.testing.assert_allclose(output, rotation * 2.5, rtol=1e-6)

    boxes = np.random.default_rng(6).uniform(0, 100, (2, 4, 4)).astype("float32")
    labels = np.array([[0, 1, -1, -1], [2, -1, -1, -1]], "int32")
    camera = np.array([[1, 1, 0, 0, 1000, 0.5], [1, 1, 0, 0, 1000, 2.0]], "float32")
    output = run_layer_test(layers.RescaleBoxes, {}, [boxes, labels, camera], tmp_path)
    expected = boxes / camera[:, 5, None, None] * (labels >= 0)[..., None]
    np.testing.assert_allclose(output, expected, rtol=1e-6)


def _hand_made_detections():
    """Six anchors, two classes; expected survivors by hand (IoU 0.5, threshold 0.5)."""
    boxes = np.array(
        [
            [0, 0, 10, 10],  # 0: class 0, 0.9 -> kept
            [1, 1, 11, 11],  # 1: class 0, 0.8, IoU 0.68 with 0 -> suppressed
            [1, 1, 11, 11],  # 2: class 1, 0.7, overlaps 0 but other class -> kept
            [50, 50, 60, 60],  # 3: class 0, 0.6 -> kept
            [0, 0, 10, 10],  # 4: class 0, 0.3 -> below threshold
            [100, 100, 110, 110],  # 5: class 1 0.55 and class 0 0.52 -> both kept
        ],
        "float32",
    )
    scores = np.array(
        [[0.9, 0.1], [0.8, 0.2], [0.1, 0.7], [0.6, 0.0], [0.3, 0.1], [0.52, 0.55]], "float32"
    )
    rotation = np.arange(18, dtype="float32").reshape(6, 3)
    translation = 100 + np.arange(18, dtype="float32").reshape(6, 3)
    expected = [(0, 0, 0.9), (2, 1, 0.7), (3, 0, 0.6), (5, 1, 0.55), (5, 0, 0.52)]
    return boxes, scores, rotation, translation, expected


def test_filter_detections_hand_made_case(tmp_path):
    boxes, scores, rotation, translation, expected = _hand_made_detections()
    inputs = [boxes[None], scores[None], rotation[None], translation[None]]
    kwargs = {"score_threshold": 0.5, "nms_threshold": 0.5, "max_detections": 7, "pre_nms_top_k": 12}
    output = run_layer_test(layers.FilterDetections, kwargs, inputs, tmp_path)
    assert output["labels"].dtype == np.int32
    anchors_kept = [anchor for anchor, _, _ in expected]
    np.testing.assert_array_equal(output["labels"][0], [label for _, label, _ in expected] + [-1, -1])
    np.testing.assert_allclose(output["scores"][0], [score for _, _, score in expected] + [-1, -1], rtol=1e-6)
    np.testing.assert_allclose(output["boxes"][0, :5], boxes[anchors_kept])
    np.testing.assert_allclose(output["rotations"][0, :5], rotation[anchors_kept])
    np.testing.assert_allclose(output["translations"][0, :5], translation[anchors_kept])
    np.testing.assert_array_equal(output["boxes"][0, 5:], 0.0)


def test_decoding_runs_in_float32_under_mixed_float16():
    """Under mixed_float16 the decoding layers still compute in float32 and give the hand-made result.

    A t_z of 1234.5 mm has no float16 value (spacing 1 above 1024): only float32 decoding keeps it.
    """
    import keras

    boxes, scores, rotation, translation, expected = _hand_made_detections()
    translation[:, 2] = 1234.5
    keras.mixed_precision.set_global_policy("mixed_float16")
    try:
        layer = layers.FilterDetections(score_threshold=0.5, nms_threshold=0.5, max_detections=7)
        regress = layers.RegressTranslation(INPUT_SIZE)
    finally:
        keras.mixed_precision.set_global_policy("float32")
    assert layer.compute_dtype == regress.compute_dtype == "float32"
    output = layer([boxes[None], scores[None], rotation[None], translation[None]])
    np.testing.assert_array_equal(np.asarray(output["labels"])[0, :5], [label for _, label, _ in expected])
    np.testing.assert_array_equal(np.asarray(output["translations"])[0, :5, 2], 1234.5)
    assert np.asarray(output["boxes"]).dtype == np.float32


def test_filter_detections_batched_and_vanilla():
    """Batch items are independent; without pose inputs only boxes, scores, labels come out."""
    boxes, scores, _, _, expected = _hand_made_detections()
    batch_boxes = np.stack([boxes, boxes])
    batch_scores = np.stack([scores, np.zeros_like(scores)])
    output = layers.FilterDetections(max_detections=6)([batch_boxes, batch_scores])
    assert sorted(output) == ["boxes", "labels", "scores"]
    labels = np.asarray(output["labels"])
    assert (labels[0] >= 0).sum() == len(expected)
    assert (labels[1] == -1).all()


def test_filter_detections_top_k_keeps_best_candidates():
    """With pre_nms_top_k smaller than the candidates, the best-scoring ones survive."""
    rng = np.random.default_rng(7)
    corners = rng.uniform(0, 400, (200, 2)).astype("float32")
    boxes = np.concatenate([corners, corners + 1.0], axis=-1)  # tiny, non-overlapping
    scores = rng.uniform(0.6, 1.0, (200, 1)).astype("float32")
    output = layers.FilterDetections(max_detections=100, pre_nms_top_k=50)([boxes[None], scores[None]])
    kept = np.asarray(output["scores"])[0]
    np.testing.assert_allclose(kept[:50], np.sort(scores[:, 0])[::-1][:50], rtol=1e-6)
    assert (kept[50:] == -1).all()



def test_filter_detections_padded_and_unrolled_nms_agree():
    """A free batch size runs the padded NMS, a fixed one the unrolled per-image NMS: same result."""
    import tensorflow as tf

    rng = np.random.default_rng(3)
    corners = rng.uniform(0, 200, (2, 300, 2)).astype("float32")
    boxes = np.concatenate([corners, corners + rng.uniform(5, 60, (2, 300, 2)).astype("float32")], axis=-1)
    scores = rng.uniform(0, 1, (2, 300, 3)).astype("float32")
    rotation = rng.normal(0, 1, (2, 300, 3)).astype("float32")
    translation = rng.normal(0, 1, (2, 300, 3)).astype("float32")
    layer = layers.FilterDetections(score_threshold=0.3, max_detections=40, pre_nms_top_k=500)

    def traced(batch_size):
        specs = [tf.TensorSpec((batch_size, 300, size)) for size in (4, 3, 3, 3)]
        return tf.function(lambda *inputs: layer(list(inputs)), input_signature=specs)

    free = traced(None)
    fixed = traced(2)
    graph_ops = {op.type for op in free.get_concrete_function().graph.get_operations()}
    assert "NonMaxSuppressionV4" not in graph_ops
    fixed_ops = {op.type for op in fixed.get_concrete_function().graph.get_operations()}
    assert "NonMaxSuppressionV4" in fixed_ops
    padded = free(boxes, scores, rotation, translation)
    unrolled = fixed(boxes, scores, rotation, translation)
    assert (np.asarray(padded["labels"]) >= 0).sum() > 20  # a real case: many survivors
    for name in padded:
        np.testing.assert_allclose(np.asarray(padded[name]), np.asarray(unrolled[name]), rtol=1e-6, err_msg=name)


def _numpy_group_norm(x, groups, gamma, beta, epsilon):
    """Wu & He 2018, eq. 1-3, written on a (B, ..., G, C/G) view in float64."""
    shape = x.shape
    grouped = x.astype(np.float64).reshape(shape[0], -1, groups, shape[-1] // groups)
    mean = grouped.mean(axis=(1, 3), keepdims=True)
    variance = grouped.var(axis=(1, 3), keepdims=True)
    normalised = ((grouped - mean) / np.sqrt(variance + epsilon)).reshape(shape)
    return normalised * gamma + beta


@pytest.mark.parametrize("shape", [(2, 5, 7, 16), (3, 11, 12)])
def test_group_normalization_matches_numpy_and_keras(tmp_path, shape):
    import keras
    import tensorflow as tf

    rng = np.random.default_rng(9)
    # A large mean against a small spread checks the variance is not E[x²] − E[x]² cancelled.
    x = (rng.normal(size=shape) * rng.uniform(0.1, 3.0, shape[-1]) + rng.uniform(-20, 20, shape[-1])).astype("float32")
    kwargs = {"groups": 4, "epsilon": 1e-3}
    output = run_layer_test(layers.GroupNormalization, kwargs, x, tmp_path)
    layer = layers.GroupNormalization(**kwargs)
    reference = keras.layers.GroupNormalization(**kwargs)
    gamma = rng.uniform(0.5, 1.5, shape[-1]).astype("float32")
    beta = rng.normal(size=shape[-1]).astype("float32")
    for norm in (layer, reference):
        norm.build(x.shape)
        norm.set_weights([gamma, beta])
    np.testing.assert_allclose(output, _numpy_group_norm(x, 4, 1.0, 0.0, 1e-3), rtol=1e-4, atol=2e-5)
    np.testing.assert_allclose(np.asarray(layer(x)), _numpy_group_norm(x, 4, gamma, beta, 1e-3), rtol=1e-4, atol=2e-5)

    # Gradients with respect to the input and both weights agree with keras' own layer.
    inputs, weight = tf.constant(x), tf.constant(rng.normal(size=shape).astype("float32"))

    def gradients(norm):
        with tf.GradientTape() as tape:
            tape.watch(inputs)
            loss = tf.reduce_sum(tf.sin(norm(inputs)) * weight)
        return tape.gradient(loss, [inputs, norm.gamma, norm.beta])

    for ours, theirs in zip(gradients(layer), gradients(reference)):
        np.testing.assert_allclose(ours.numpy(), theirs.numpy(), rtol=1e-3, atol=1e-4)


def test_batch_normalization_updates_moving_variance_unbiased(tmp_path):
    """Training mode: batch mean and biased variance normalise; the moving variance follows the
    UNBIASED batch variance (Keras 2's fused batch norm, which the original trained with)."""
    import keras

    rng = np.random.default_rng(4)
    shape = (2, 3, 4, 5)  # n = 2 * 3 * 4 = 24 values per channel
    x = (rng.normal(size=shape) * rng.uniform(0.5, 2.0, 5) + rng.uniform(-3, 3, 5)).astype("float32")
    kwargs = {"momentum": 0.997, "epsilon": 1e-4}
    run_layer_test(layers.BatchNormalization, kwargs, x, tmp_path)  # config and safe-mode save / load
    layer = layers.BatchNormalization(**kwargs)
    layer.build(shape)
    gamma, beta = rng.uniform(0.5, 1.5, 5).astype("float32"), rng.normal(size=5).astype("float32")
    moving_mean, moving_variance = rng.normal(size=5).astype("float32"), rng.uniform(0.5, 2, 5).astype("float32")
    layer.set_weights([gamma, beta, moving_mean, moving_variance])

    values = x.astype(np.float64).reshape(-1, 5)
    mean, biased = values.mean(axis=0), values.var(axis=0)
    expected = (x - mean) / np.sqrt(biased + 1e-4) * gamma + beta
    np.testing.assert_allclose(np.asarray(layer(x, training=True)), expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(layer.moving_mean.numpy(), 0.997 * moving_mean + 0.003 * mean, rtol=1e-6, atol=1e-7)
    unbiased = values.var(axis=0, ddof=1)  # = biased * 24 / 23
    np.testing.assert_allclose(layer.moving_variance.numpy(), 0.997 * moving_variance + 0.003 * unbiased, rtol=1e-6)
    # Keras 3's own layer uses the biased variance there: the difference this layer exists for.
    reference = keras.layers.BatchNormalization(**kwargs)
    reference.build(shape)
    reference.set_weights([gamma, beta, moving_mean, moving_variance])
    np.testing.assert_allclose(np.asarray(reference(x, training=True)), expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(reference.moving_variance.numpy(), 0.997 * moving_variance + 0.003 * biased, rtol=1e-6)
    # Inference mode and frozen layers normalise with the moving statistics and change nothing.
    frozen = layer.moving_variance.numpy().copy()
    inference = (x - layer.moving_mean.numpy()) / np.sqrt(frozen + 1e-4) * gamma + beta
    np.testing.assert_allclose(np.asarray(layer(x, training=False)), inference, rtol=1e-5, atol=1e-5)
    layer.trainable = False
    np.testing.assert_allclose(np.asarray(layer(x, training=True)), inference, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(layer.moving_variance.numpy(), frozen)


def test_batch_normalization_training_gradients_match_the_unfused_formula():
    """The fused training-mode kernel: output and gradients (input, gamma, beta) equal those of the
    textbook formula with the batch mean and biased variance, differentiated by TensorFlow."""
    import tensorflow as tf

    rng = np.random.default_rng(7)
    shape = (3, 4, 5, 6)
    x = tf.constant((rng.normal(size=shape) * 2 + 1).astype("float32"))
    upstream = tf.constant(rng.normal(size=shape).astype("float32"))
    layer = layers.BatchNormalization(momentum=0.9, epsilon=1e-3)
    layer.build(shape)
    gamma, beta = rng.uniform(0.5, 1.5, 6).astype("float32"), rng.normal(size=6).astype("float32")
    layer.set_weights([gamma, beta, np.zeros(6, "float32"), np.ones(6, "float32")])
    with tf.GradientTape() as tape:
        tape.watch(x)
        ours = tf.reduce_sum(layer(x, training=True) * upstream)
    ours_grads = tape.gradient(ours, [x, layer.gamma.value, layer.beta.value])

    g, b = tf.constant(gamma), tf.constant(beta)
    with tf.GradientTape() as tape:
        tape.watch([x, g, b])
        mean = tf.reduce_mean(x, axis=[0, 1, 2])
        variance = tf.reduce_mean(tf.square(x - mean), axis=[0, 1, 2])
        formula = tf.reduce_sum(((x - mean) / tf.sqrt(variance + 1e-3) * g + b) * upstream)
    formula_grads = tape.gradient(formula, [x, g, b])
    np.testing.assert_allclose(ours.numpy(), formula.numpy(), rtol=1e-5)
    for got, want in zip(ours_grads, formula_grads):
        np.testing.assert_allclose(got.numpy(), want.numpy(), rtol=1e-4, atol=1e-5)
