"""One training step, number for number, against the original EfficientPose's own (issue 22).

``../shared/data/original_training/`` was written by the original code (its README documents every
array): the generator's targets for Linemod object 8, images 0003 and 0224, augmentation off; the
training-mode losses; the gradient of every trainable variable; the weights after one Adam step from
``../shared/data/original_weights/original_phi0_1class.h5``; two fixed 6D augmentations.
``debug.py --training-step`` computes the same from our pipeline (our generator, our network, the
paper recipe of train.py) and writes it in the original's layout; this file compares the two.
Everything skips when the fixture or ../shared/data/lmo_sample is absent.
"""
import json
import os
import pathlib

import numpy as np
import pytest

from tests.conftest import LMO_SAMPLE, ORIGINAL_WEIGHTS, REPO_ROOT
from weights.names import original_variable_names

FIXTURE = pathlib.Path(os.environ.get("ORIGINAL_TRAINING", REPO_ROOT.parent / "shared" / "data" / "original_training"))
WEIGHTS = ORIGINAL_WEIGHTS / "original_phi0_1class.h5"
LINEMOD = LMO_SAMPLE / "linemod_preprocessed"
LOSS_KEYS = ("loss_classification", "loss_regression", "loss_transformation", "loss_total")

LOSS_RTOL = 1e-5
GRADIENT_RTOL = 1e-4
STEP_ATOL = 1e-6
# The op_after_combine*/conv/bias of the 24 BiFPN node blocks feed a batch-statistics batch norm,
# which removes any per-channel constant: their gradient is zero in exact arithmetic, and what both
# codes compute is float32 residue (the fixture's norms are 3e-8 .. 1e-4, its graph and eager runs
# disagree by 18% .. 140%). Compared by size only.
NOISE_BIAS_MAX_NORM = 1e-3
# Adam's first step moves a weight by lr · g / (|g| + 3.2e-6) (after clipping), less than lr = 1e-4
# whatever g is, so two noise gradients give steps at most 2 · lr apart.
NOISE_BIAS_STEP_ATOL = 2e-4
# Gradients that float32 cannot pin down to 1e-4. The value is the relative L2 distance of the
# ORIGINAL's own float32 gradient (the fixture) from the exact one (the same computation in float64:
# our network, cast to float64, on the fixture's batch), measured once with the scratch study of
# issue 22: the reference itself is that far off. Ours is 2e-5 .. 8e-5 from float64 on these. Each
# gets 3x its measured noise as its bound; every other variable is held to GRADIENT_RTOL.
FIXTURE_FLOAT32_NOISE = {
    "fpn_cells/cell_1/fnode4/op_after_combine9/conv/depthwise_kernel:0": 1.09e-3,
    "fpn_cells/cell_1/fnode4/op_after_combine9/conv/pointwise_kernel:0": 9.7e-4,
    "fpn_cells/cell_1/fnode4/add/fpn_cells/cell_1/fnode4/add:0": 3.2e-4,
    "block3b_se_reduce/bias:0": 1.2e-4,
    "block3b_se_reduce/kernel:0": 1.2e-4,
    "fpn_cells/cell_0/fnode3/add/fpn_cells/cell_0/fnode3/add:0": 6.9e-5,
}
# Their one-step weights: where a gradient carries ~1e-3 of float32 noise, its elements with |g| near
# Adam's 3.2e-6 move by a visible fraction of lr (measured: at most 6.8e-6, op_after_combine9).
NOISY_GRADIENT_STEP_ATOL = 2e-5


def _is_noise_bias(name):
    return "/op_after_combine" in name and name.endswith("/conv/bias:0")


def _require_fixture():
    for path in (FIXTURE / "batch.npz", WEIGHTS, LINEMOD):
        if not path.exists():
            pytest.skip(f"{path} not found (the original EfficientPose's training fixture and the LM-O sample)")


@pytest.fixture(scope="module")
def step(tmp_path_factory):
    """The command of issue 22, run once (about a minute on 2 cores), and the fixture beside it."""
    _require_fixture()
    import debug

    out = tmp_path_factory.mktemp("training_step") / "step"
    debug.main(["--training-step", "--weights", str(WEIGHTS), "--images", "0003,0224", "--split", "train",
                "--no-augment", "--out", str(out), "linemod", str(LINEMOD), "--object-id", "8"])  # fmt: skip
    return {
        "targets": dict(np.load(out / "targets.npz")),
        "losses": json.loads((out / "losses.json").read_text()),
        "gradients": dict(np.load(out / "gradients.npz")),
        "after": dict(np.load(out / "after_one_step.npz")),
        "batch": dict(np.load(FIXTURE / "batch.npz")),
        "info": json.loads((FIXTURE / "fixture_info.json").read_text()),
    }


def _float32_ulps(actual, expected):
    """|actual − expected| in float32 ulps of the larger magnitude."""
    actual, expected = np.asarray(actual, np.float64), np.asarray(expected, np.float64)
    spacing = np.spacing(np.maximum(np.abs(actual), np.abs(expected)).astype(np.float32)).astype(np.float64)
    return np.abs(actual - expected) / spacing


def _relative_l2(actual, expected):
    actual, expected = np.asarray(actual, np.float64), np.asarray(expected, np.float64)
    return np.linalg.norm(actual - expected) / np.linalg.norm(expected)


def _original_weights(path):
    from weights.original import read_original_weights

    return {name: array for layer in read_original_weights(str(path)).layers.values() for name, array in layer}


def test_targets_states_labels_and_counts_are_exact(step):
    ours, fixture = step["targets"], step["batch"]
    for key in ("classification_target", "regression_target", "transformation_target", "camera_parameters"):
        assert ours[key].shape == fixture[key].shape, key
    states = fixture["classification_target"][..., -1]
    for key in ("classification_target", "regression_target", "transformation_target"):
        np.testing.assert_array_equal(ours[key][..., -1], states, err_msg=key)
    np.testing.assert_array_equal(ours["classification_target"][..., :-1], fixture["classification_target"][..., :-1])
    counts = {name: [int((image == state).sum()) for image in states]
              for name, state in (("positives", 1), ("ignored", -1), ("negatives", 0))}  # fmt: skip
    assert counts == {name: step["info"][f"{name}_per_image"] for name in counts}  # [32, 41], [66, 75], ...
    np.testing.assert_array_equal(ours["camera_parameters"], fixture["camera_parameters"])
    np.testing.assert_array_equal(ours["model_3d_points"], fixture["model_3d_points"])


def test_targets_positive_rows_to_float32_rounding(step):
    ours, fixture = step["targets"], step["batch"]
    positive = fixture["classification_target"][..., -1] == 1
    # Box deltas, and [r / π, t, is_symmetric, class]: our r is radians, divided by π on writing.
    assert _float32_ulps(ours["regression_target"][positive][:, :4], fixture["regression_target"][positive][:, :4]).max() <= 1
    assert _float32_ulps(ours["transformation_target"][positive][:, :8],
                         fixture["transformation_target"][positive][:, :8]).max() <= 2  # fmt: skip
    # The network input: ours is normalised in the graph, the original's in its generator (float32
    # rounding of the same (x / 255 − mean) / std).
    np.testing.assert_allclose(ours["image"], fixture["image"], rtol=0, atol=1e-6)


def test_losses_match(step):
    reference = dict(np.load(FIXTURE / "outputs_losses.npz"))
    for key in LOSS_KEYS:
        assert step["losses"][key] == pytest.approx(float(reference[key]), rel=LOSS_RTOL), key


def test_gradients_match(step):
    ours, fixture = step["gradients"], dict(np.load(FIXTURE / "gradients.npz"))
    assert sorted(ours) == sorted(fixture)  # the 440 trainable variables, under the original's names
    assert sum(map(_is_noise_bias, fixture)) == 24
    failures = []
    for name, expected in fixture.items():
        assert ours[name].shape == expected.shape, name
        if _is_noise_bias(name):
            if np.linalg.norm(ours[name].astype(np.float64)) > NOISE_BIAS_MAX_NORM:
                failures.append(f"{name}: norm {np.linalg.norm(ours[name]):.2e}")
            continue
        if not np.any(expected):
            # The 60 GroupNorm weights at levels without a positive anchor: exactly zero.
            if np.any(ours[name]):
                failures.append(f"{name}: not zero")
            continue
        bound = max(GRADIENT_RTOL, 3 * FIXTURE_FLOAT32_NOISE.get(name, 0.0))
        error = _relative_l2(ours[name], expected)
        if error > bound:
            failures.append(f"{name}: relative L2 {error:.2e} > {bound:.1e}")
    assert not failures, failures


def test_one_adam_step_matches(step):
    ours, before, after = step["after"], _original_weights(WEIGHTS), _original_weights(FIXTURE / "weights_after_one_step.h5")
    assert sorted(ours) == sorted(after)  # every variable: trainable ones and the moving statistics
    failures, moving_changed = [], 0
    for name, expected in after.items():
        difference = np.abs(ours[name].astype(np.float64) - expected).max()
        if "moving_" in name:
            changed = not np.array_equal(expected, before[name])
            moving_changed += changed
            # Frozen statistics stay bitwise; the unfrozen BiFPN ones move (unbiased variance).
            if (not changed and not np.array_equal(ours[name], expected)) or (changed and difference > STEP_ATOL):
                failures.append(f"{name}: {difference:.2e}")
            continue
        bound = (NOISE_BIAS_STEP_ATOL if _is_noise_bias(name)
                 else NOISY_GRADIENT_STEP_ATOL if name in FIXTURE_FLOAT32_NOISE else STEP_ATOL)  # fmt: skip
        if difference > bound:
            failures.append(f"{name}: {difference:.2e} > {bound:.0e}")
    assert moving_changed == 48  # the 24 unfrozen BiFPN node batch norms' mean and variance
    assert not failures, failures


def test_derived_variable_names_are_the_original_files(original_weights_fixture):
    """Without an original file to read them from, debug.py derives the names from the layers: the
    same 824 names, in the same order per layer, as the original's φ=0 file holds."""
    import model
    from weights.original import read_original_weights

    original = read_original_weights(str(original_weights_fixture / "original_phi0_1class.h5"))
    training_model, _ = model.build_EfficientPose(0, 1, input_size=128, original_bifpn_outputs=True)
    derived = [name for _, name in original_variable_names(training_model)]
    from_file = [name for _, name in original_variable_names(training_model, original)]
    assert len(derived) == 824 and derived == from_file


# --- 6D augmentation -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def augmentation():
    _require_fixture()
    return dict(np.load(FIXTURE / "augmentation_6dof.npz"))


def _boxes_inclusive(mask):
    from generators.files import boxes_from_mask

    boxes, present = boxes_from_mask(mask, np.array([255]))
    return boxes - [0, 0, 1, 1], present  # the original's boxes end on the last pixel


@pytest.mark.parametrize("case", [0, 1])
def test_6d_augmentation_matches_the_original(augmentation, case):
    """augment_6dof with the original's (angle, scale) passed straight in: image and mask bitwise,
    poses and boxes to float32 rounding."""
    from augmentor.six_dof import augment_6dof
    from core.geometry import matrix_to_axis_angle

    data, prefix = augmentation, f"case{case}_"
    image, mask, rotations, translations = augment_6dof(
        data["image_in"], data["mask_in"], data[prefix + "rotation_matrix_in"], data[prefix + "translation_in"],
        data["camera_matrix"], float(data[prefix + "angle_deg"]), float(data[prefix + "scale"]))  # fmt: skip
    np.testing.assert_array_equal(image, data[prefix + "image_out"])
    np.testing.assert_array_equal(mask, data[prefix + "mask_out"])
    rotation_vectors = matrix_to_axis_angle(rotations).reshape(-1, 3)
    assert _float32_ulps(rotation_vectors, data[prefix + "rotation_out"]).max() <= 4
    assert _float32_ulps(translations, data[prefix + "translation_out"]).max() <= 2
    boxes, present = _boxes_inclusive(mask[..., 0])
    np.testing.assert_array_equal(boxes, data[prefix + "bbox_out"])
    np.testing.assert_array_equal(present, data[prefix + "still_valid"])


class _FixedDraws:
    """A random stream that returns the given uniform draws (the generator draws angle, then scale)."""

    def __init__(self, *values):
        self.values = list(values)

    def uniform(self, low=0.0, high=1.0, size=None):
        return self.values.pop(0)


@pytest.mark.parametrize("case", [0, 1])
def test_generator_6d_augmentation_matches_the_original(augmentation, case):
    """The generator's own augmentation path with the fixture's draws gives the original's sample."""
    from generators.linemod import LinemodGenerator

    data, prefix = augmentation, f"case{case}_"
    generator = LinemodGenerator(LINEMOD, object_id=8, train=True, six_dof_augmentation=True,
                                 color_augmentation=False, shuffle=False)  # fmt: skip
    index = generator.image_ids.index(3)
    draws = _FixedDraws(float(data[prefix + "angle_deg"]), float(data[prefix + "scale"]))
    sample = generator.load_sample(index, rng=draws)
    assert sample["augmentation"] == {"angle": float(data[prefix + "angle_deg"]), "scale": float(data[prefix + "scale"])}
    np.testing.assert_array_equal(sample["raw_image"], data[prefix + "image_out"])
    np.testing.assert_array_equal(sample["mask"], data[prefix + "mask_out"][..., 0])  # Linemod: one channel
    annotations = sample["annotations"]
    np.testing.assert_array_equal(annotations["bboxes"] - [0, 0, 1, 1], data[prefix + "annotations_out_bboxes"])
    assert _float32_ulps(annotations["rotations"], data[prefix + "annotations_out_rotations"][:, :3]).max() <= 4
    assert _float32_ulps(annotations["translations"], data[prefix + "annotations_out_translations"]).max() <= 2
