"""EfficientPose network: table, parameter counts, wiring and the inference graph (issue 4)."""
import keras
import numpy as np
import pytest
import tensorflow as tf

import model
from core.anchors import anchors_for_shape

# The original network (its own code, TF 2.21 + tf_keras, freeze_bn, 8 classes): total and
# non-trainable parameters (issue 4).
ORIGINAL_COUNTS = {
    0: (3_947_411, 91_200),
    1: (6_746_314, 137_280),
    2: (8_268_047, 154_592),
    3: (12_475_736, 213_248),
    4: (21_552_539, 309_536),
    5: (34_989_363, 422_528),
    6: (54_837_214, 574_816),
}
# keras.applications EfficientNet normalises in-graph: its Normalization layer holds mean (3),
# variance (3) and count (1), non-trainable; the original's EfficientNet had no such layer.
NORMALIZATION_WEIGHTS = 7
# The BiFPN op_after_combine batch norms the original's freeze_bn leaves trainable (and so does
# ours, for fidelity): per BiFPN layer 8 nodes x (gamma + beta) x W trainable parameters.
def unfrozen_bifpn_bn(phi):
    parameters = model.PHI_PARAMETERS[phi]
    return parameters.bifpn_depth * 8 * 2 * parameters.bifpn_width


TINY = 128
CAMERA = np.array([[572.4, 573.6, 325.3, 242.0, 1000.0, 0.25]], "float32")


def _counts(keras_model):
    non_trainable = sum(int(np.prod(w.shape)) for w in keras_model.non_trainable_weights)
    return keras_model.count_params(), non_trainable


@pytest.fixture(scope="module")
def tiny_models():
    return model.build_EfficientPose(0, num_classes=3, input_size=TINY, score_threshold=0.0)


def test_phi_table_follows_paper_formulas():
    assert sorted(model.PHI_PARAMETERS) == list(range(8))
    for phi, parameters in model.PHI_PARAMETERS.items():
        assert parameters.iteration_depth == 2 + phi // 3  # D_iter (paper Sec. 3.3)
        assert parameters.iteration_steps == 1 + phi // 3  # N_iter
        assert parameters.bifpn_width % parameters.num_groups_gn == 0
        assert abs(parameters.bifpn_width / parameters.num_groups_gn - 16) <= 6
        assert parameters.input_size % model.MAX_STRIDE == 0
    assert model.PHI_PARAMETERS[0].input_size == 512 and model.PHI_PARAMETERS[7].backbone == "EfficientNetB7"


def test_phi0_parameter_counts_match_original():
    counts = {}
    for label, kwargs in [("8 classes", {"num_classes": 8}), ("1 class", {"num_classes": 1}),
                          ("vanilla 1 class", {"num_classes": 1, "pose_heads": False})]:
        training_model, prediction_model = model.build_EfficientPose(0, freeze_bn=True, **kwargs)
        counts[label] = _counts(training_model)
        assert training_model.output["classification"].shape[1] == 49_104  # anchors at 512
        assert _counts(prediction_model) == counts[label]
        print(f"phi=0 {label}: total {counts[label][0]:,}, non-trainable {counts[label][1]:,}")
    # The original's own non-trainable count under freeze_bn (91,200) already excludes the
    # trainable BiFPN node gamma/beta (3,072 at φ=0).
    assert counts["8 classes"] == (3_947_411 + NORMALIZATION_WEIGHTS, 91_200 + NORMALIZATION_WEIGHTS)
    assert unfrozen_bifpn_bn(0) == 3_072
    assert counts["1 class"][0] == 3_943_316 + NORMALIZATION_WEIGHTS
    assert counts["vanilla 1 class"][0] == 3_875_138 + NORMALIZATION_WEIGHTS


@pytest.mark.large
@pytest.mark.parametrize("phi", range(8))
def test_every_phi_builds_with_original_counts(phi):
    training_model, prediction_model = model.build_EfficientPose(phi, 8, freeze_bn=True)
    total, non_trainable = _counts(training_model)
    print(f"phi={phi}: total {total:,}, non-trainable {non_trainable:,}")
    assert _counts(prediction_model) == (total, non_trainable)
    size = model.PHI_PARAMETERS[phi].input_size
    assert training_model.output["classification"].shape[1] == len(anchors_for_shape((size, size))[0])
    if phi in ORIGINAL_COUNTS:
        original_total, original_non_trainable = ORIGINAL_COUNTS[phi]
        assert abs(total - original_total) / original_total < 0.01
        assert total == original_total + NORMALIZATION_WEIGHTS
        assert non_trainable == original_non_trainable + NORMALIZATION_WEIGHTS


def test_anchor_counts():
    """49,104 anchors at 512 (checked in the count test above) and 76,725 at 640."""
    expected = 76_725
    training_model, prediction_model = model.build_EfficientPose(0, 2, input_size=640)
    assert training_model.output["classification"].shape == (None, expected, 2)
    assert training_model.output["regression"].shape == (None, expected, 4)
    assert training_model.output["transformation"].shape == (None, expected, 6)
    assert prediction_model.output["boxes"].shape == (None, model.efficientpose_layers.MAX_DETECTIONS, 4)


def test_freeze_bn_freezes_what_the_original_freezes():
    """freeze_bn leaves exactly the BiFPN node batch norms trainable (8 per BiFPN layer: the original's
    op_after_combine*/bn, which its freeze_bn misses), with their gamma/beta the only trainable BN weights."""
    phi = 0
    depth = model.PHI_PARAMETERS[phi].bifpn_depth
    training_model, _ = model.build_EfficientPose(phi, 2, input_size=TINY, freeze_bn=True, freeze_backbone=True)
    batch_norms = [l for l in training_model.layers if isinstance(l, keras.layers.BatchNormalization)]
    trainable = sorted(l.name for l in batch_norms if l.trainable)
    assert trainable == sorted(f"bifpn{c}_node{n}_bn" for c in range(depth) for n in range(8))
    assert all(isinstance(training_model.get_layer(name), model.efficientpose_layers.BatchNormalization)
               for name in trainable)  # fmt: skip
    assert not any(l.trainable for l in training_model.layers if l.name.startswith(("block", "stem", "top")))
    assert any(l.trainable for l in training_model.layers if isinstance(l, keras.layers.GroupNormalization))
    trainable_bn_weights = sum(int(np.prod(w.shape)) for l in batch_norms for w in l.trainable_weights)
    assert trainable_bn_weights == unfrozen_bifpn_bn(phi)
    unfrozen, _ = model.build_EfficientPose(phi, 2, input_size=TINY)
    assert all(l.trainable for l in unfrozen.layers if isinstance(l, keras.layers.BatchNormalization))


def test_bifpn_original_wiring_option_same_count():
    paper, _ = model.build_EfficientPose(0, 2, input_size=TINY, pose_heads=False)
    original, _ = model.build_EfficientPose(0, 2, input_size=TINY, pose_heads=False, original_bifpn_outputs=True)
    assert paper.count_params() == original.count_params()
    image = np.random.default_rng(0).uniform(0, 255, (1, TINY, TINY, 3)).astype("float32")
    for layer in paper.layers:
        original.get_layer(layer.name).set_weights(layer.get_weights())
    a = np.asarray(paper([image, CAMERA])["regression"])
    b = np.asarray(original([image, CAMERA])["regression"])
    # Same weights, different wiring (top-down vs bottom-up P4..P6): different outputs.
    assert np.abs(a - b).max() > 1e-3 * np.abs(a).max()


def test_prediction_model_consistent_with_training_model(tiny_models):
    training_model, prediction_model = tiny_models
    image = np.random.default_rng(1).uniform(0, 255, (1, TINY, TINY, 3)).astype("float32")
    train_out = {k: np.asarray(v)[0] for k, v in training_model([image, CAMERA]).items()}
    predicted = {k: np.asarray(v)[0] for k, v in prediction_model([image, CAMERA]).items()}
    assert predicted["labels"].dtype == np.int32
    assert predicted["rotations"].shape == (100, 3) and predicted["translations"].shape == (100, 3)
    valid = predicted["labels"] >= 0
    assert valid.sum() > 0
    transformation = train_out["transformation"]
    for rotation, translation, label, score in zip(
        predicted["rotations"][valid], predicted["translations"][valid], predicted["labels"][valid], predicted["scores"][valid]
    ):
        anchor = np.argmin(np.abs(transformation - np.concatenate([rotation, translation])).sum(-1))
        np.testing.assert_allclose(transformation[anchor], np.concatenate([rotation, translation]), rtol=1e-5, atol=1e-4)
        assert train_out["classification"][anchor, label] == pytest.approx(score, rel=1e-5)
    # Boxes come back in original-image pixels: input pixels / image_scale, clipped to the input.
    assert predicted["boxes"][valid].max() <= (TINY - 1) / CAMERA[0, 5] + 1e-3
    assert np.all(predicted["scores"][~valid] == -1)


def test_rotation_head_is_scaled_by_pi(tiny_models):
    training_model, _ = tiny_models
    layer = training_model.get_layer("rotation")
    assert layer.get_config()["factor"] == pytest.approx(np.pi)


def test_prediction_graph_does_not_retrace(tiny_models):
    _, prediction_model = tiny_models
    signature = [tf.TensorSpec((None, TINY, TINY, 3), tf.float32), tf.TensorSpec((None, 6), tf.float32)]

    @tf.function(input_signature=signature)
    def predict(image, camera):
        return prediction_model([image, camera], training=False)

    rng = np.random.default_rng(2)
    for batch in (1, 2, 1, 3):
        image = rng.uniform(0, 255, (batch, TINY, TINY, 3)).astype("float32")
        outputs = predict(image, np.repeat(CAMERA, batch, axis=0))
        assert outputs["boxes"].shape == (batch, 100, 4)
    assert predict.experimental_get_tracing_count() == 1


def test_bad_arguments_raise_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="phi"):
        model.build_EfficientPose(8, 1)
    with pytest.raises(ValueError, match="multiple of 128"):
        model.build_EfficientPose(0, 1, input_size=200)
    with pytest.raises(ValueError, match="num_classes"):
        model.build_EfficientPose(0, 0)
    with pytest.raises(model.WeightsUnavailableError, match="not found"):
        model.build_EfficientPose(0, 1, input_size=TINY, weights=str(tmp_path / "missing.h5"))
