"""eval/bop/scoring.py and ``evaluate.py --score-bop-results``: BOP19 scoring of results files.

Hand-built BOP folders (a box, a plane; tests/bop_data.py) give scores worked out by hand;
synthetic BOP data with depth (synthesize.py) checks ground truth and symmetric equivalents at AR
1.0 on all three metrics; the real LM-O sample checks AR_MSSD = AR_MSPD = 1.0.
"""
import json
import pathlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import evaluate
import runtime
import synthesize
from eval.bop import results_io, scoring
from eval.bop.split import BopSplit
from generators.object_models import model_diameter
from tests.bop_data import (
    BOX,
    BOX_MODEL,
    BOX_POSE,
    PLANE,
    TURN_Z_180,
    four_by_four,
    outward_faces,
    write_dataset,
)
from tests.bop_data import estimate as _estimate
from tests.conftest import LMO_SAMPLE

LMO_BOP = LMO_SAMPLE / "bop"


def _score(root, estimates, targets_path=None, tmp_csv=None):
    """Writes the estimates as a CSV, reads it back and scores it (the round trip of the CLI)."""
    split = BopSplit(root, "test")
    path = tmp_csv or pathlib.Path(root) / "results.csv"
    results_io.write_results(path, estimates)
    return scoring.score_results(split, results_io.read_results(path, split), split.targets(targets_path))


# --- hand-worked scores on hand-built folders ------------------------------------------------


def test_shifted_poses_give_the_mssd_recall_worked_by_hand(tmp_path):
    diameter = model_diameter(BOX)  # 2·sqrt(30² + 20² + 10²)
    root = write_dataset(tmp_path, BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)], 1: [(1, *BOX_POSE, 1.0)]})
    rotation, translation = BOX_POSE
    shift = np.array([0.12 * diameter, 0.0, 0.0])  # MSSD = 0.12 of the diameter
    scores = _score(root, [_estimate(0, 1, rotation, np.add(translation, shift)), _estimate(1, 1, rotation, translation)])
    # Image 0 is correct from threshold 0.15 on (8 of 10), image 1 always: recalls 0.5, 0.5, then 1.
    assert scores["recalls"]["MSSD"] == pytest.approx([0.5, 0.5] + [1.0] * 8)
    assert scores["AR_MSSD"] == pytest.approx((0.5 * 2 + 8) / 10)
    assert scores["AR_VSD"] is None and scores["AR"] == pytest.approx((scores["AR_MSSD"] + scores["AR_MSPD"]) / 2)
    assert scores["per_object"]["1"]["num_targets"] == 2 and scores["num_estimates"] == 2


def test_a_missing_estimate_is_a_miss(tmp_path):
    root = write_dataset(tmp_path, BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)], 1: [(1, *BOX_POSE, 1.0)]})
    scores = _score(root, [_estimate(1, 1, *BOX_POSE)])
    assert scores["AR_MSSD"] == pytest.approx(0.5) and scores["AR_MSPD"] == pytest.approx(0.5)
    assert scores["num_targets"] == 2


def test_a_lower_scored_duplicate_does_not_rescue_a_miss(tmp_path):
    root = write_dataset(tmp_path, BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)]})
    rotation, translation = BOX_POSE
    wrong = np.add(translation, (200.0, 0.0, 0.0))
    # inst_count is 1: only the best-scored estimate counts.
    assert _score(root, [_estimate(0, 1, rotation, wrong, score=0.9),
                         _estimate(0, 1, rotation, translation, score=0.5)])["AR_MSSD"] == 0.0  # fmt: skip
    assert _score(root, [_estimate(0, 1, rotation, wrong, score=0.4),
                         _estimate(0, 1, rotation, translation, score=0.5)])["AR_MSSD"] == 1.0  # fmt: skip


def test_two_instances_match_greedily_and_non_targets_are_dropped(tmp_path):
    rotation, translation = BOX_POSE
    other = (rotation, np.add(translation, (120.0, 0.0, 0.0)))
    root = write_dataset(
        tmp_path, {1: BOX_MODEL[1], 2: (PLANE, None, {})},
        {0: [(1, rotation, translation, 0.9), (1, *other, 0.8), (2, np.eye(3), (0.0, 0.0, 500.0), 1.0)]},
        targets=[{"scene_id": 0, "im_id": 0, "obj_id": 1, "inst_count": 2}],
    )  # fmt: skip
    scores = _score(root, [_estimate(0, 1, *other, score=0.9), _estimate(0, 1, rotation, translation, score=0.8),
                           _estimate(0, 2, np.eye(3), (0.0, 0.0, 500.0))])  # fmt: skip
    assert scores["AR_MSSD"] == 1.0 and scores["num_targets"] == 2 and scores["num_estimates"] == 2
    assert list(scores["per_object"]) == ["1"]


def test_the_inst_count_most_visible_instances_are_the_targets(tmp_path):
    rotation, translation = BOX_POSE
    other = (rotation, np.add(translation, (120.0, 0.0, 0.0)))
    root = write_dataset(tmp_path, BOX_MODEL, {0: [(1, rotation, translation, 0.3), (1, *other, 0.7)]},
                          targets=[{"scene_id": 0, "im_id": 0, "obj_id": 1, "inst_count": 1}])  # fmt: skip
    # The more visible instance is the one to find; the other one is not a target.
    assert _score(root, [_estimate(0, 1, *other)])["AR_MSSD"] == 1.0
    assert _score(root, [_estimate(0, 1, rotation, translation)])["AR_MSSD"] == 0.0


def test_without_a_targets_file_every_visible_instance_counts(tmp_path):
    rotation, translation = BOX_POSE
    other = (rotation, np.add(translation, (120.0, 0.0, 0.0)))
    root = write_dataset(tmp_path, BOX_MODEL, {0: [(1, rotation, translation, 0.0), (1, *other, 0.4)]})
    scores = _score(root, [_estimate(0, 1, *other)])
    assert scores["num_targets"] == 1 and scores["AR_MSSD"] == 1.0


def test_mspd_is_scaled_by_640_over_the_image_width(tmp_path):
    # A fronto-parallel plane at 1 m shifted 14 mm sideways moves every vertex fx·14/1000 = 7 px.
    gt = (np.eye(3), (0.0, 0.0, 1000.0))
    estimate = _estimate(0, 1, np.eye(3), (14.0, 0.0, 1000.0))
    plane = {1: (PLANE, None, {})}
    wide = _score(write_dataset(tmp_path / "640", plane, {0: [(1, *gt, 1.0)]}, width=640, height=480), [estimate])
    narrow = _score(write_dataset(tmp_path / "320", plane, {0: [(1, *gt, 1.0)]}, width=320, height=240), [estimate])
    # 640 wide: 7 px is correct from 10 px on (9 of 10); 320 wide: it counts as 14 px (8 of 10).
    assert wide["recalls"]["MSPD"] == [0.0] + [1.0] * 9 and wide["AR_MSPD"] == pytest.approx(0.9)
    assert narrow["recalls"]["MSPD"] == [0.0, 0.0] + [1.0] * 8 and narrow["AR_MSPD"] == pytest.approx(0.8)


def test_discrete_symmetry_with_depth_scores_one_and_needs_the_symmetry(tmp_path):
    symmetric = {1: (BOX, outward_faces(BOX), {"symmetries_discrete": [four_by_four(TURN_Z_180)]})}
    rotation, translation = BOX_POSE
    turned = _estimate(0, 1, rotation @ TURN_Z_180, translation)
    scores = _score(write_dataset(tmp_path / "sym", symmetric, {0: [(1, *BOX_POSE, 1.0)]}, depth=True), [turned])
    assert (scores["AR_VSD"], scores["AR_MSSD"], scores["AR_MSPD"], scores["AR"]) == (1.0, 1.0, 1.0, 1.0)
    plain = _score(write_dataset(tmp_path / "plain", BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)]}, depth=True), [turned])
    assert plain["AR_MSSD"] < 1.0 and plain["AR_MSPD"] < 1.0
    # The box's depth render is the same turned by 180° (VSD needs no declared symmetry).
    assert plain["AR_VSD"] == 1.0


# --- synthetic BOP data with depth ------------------------------------------------------------


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """Three objects (object 5 symmetric about z) twice per image, 160x120, with depth."""
    root = tmp_path_factory.mktemp("bop") / "data"
    summary = synthesize.synthesize(root, layout="bop", num_objects=3, num_images=3, seed=3, width=160, height=120,
                                    train_fraction=0.34, instances_per_object=2, min_depth=450.0, max_depth=700.0,
                                    occlusion=0.5)  # fmt: skip
    return root, summary


def test_synthetic_data_has_depth_in_bop_units(synthetic):
    root, _ = synthetic
    split = BopSplit(root, "test")
    assert split.has_depth
    camera = json.loads((root / "test" / "000000" / "scene_camera.json").read_text())
    key = next(iter(split.images))
    assert camera[str(key[1])]["depth_scale"] == synthesize.BOP_DEPTH_SCALE
    depth = split.load_depth(key)
    image = split.images[key]
    # The nearest instance's centre depth lies within the objects' depth range (mm).
    assert depth[depth > 0].min() > 0 and depth.max() < 700.0 + 240.0
    assert depth.shape == (image.height, image.width)


def test_ground_truth_as_results_scores_one_on_all_three_through_the_command_line(synthetic, tmp_path):
    root, _ = synthetic
    split = BopSplit(root, "test")
    csv = tmp_path / "efficientpose_synthetic-test.csv"
    results_io.write_results(csv, results_io.ground_truth_estimates(split, split.targets(), time=0.125))
    output = tmp_path / "scores.json"
    scores = evaluate.main(["--score-bop-results", str(csv), "bop", str(root), "--test-split", "test",
                            "--output", str(output)])  # fmt: skip
    written = json.loads(output.read_text())
    assert {"AR_MSSD", "AR_MSPD", "AR_VSD", "AR", "per_object"} <= set(written)
    assert (written["AR_VSD"], written["AR_MSSD"], written["AR_MSPD"], written["AR"]) == (1.0, 1.0, 1.0, 1.0)
    assert sorted(written["per_object"]) == ["1", "5", "6"] and scores["average_time_per_image"] == 0.125
    assert written["num_targets"] == 6 * len(BopSplit(root, "test").images)


def test_continuous_symmetric_equivalent_scores_one(synthetic):
    root, summary = synthetic
    assert summary["symmetric_ids"] == [5]
    split = BopSplit(root, "test")
    # 36° is a whole number of the mesh's 9° segments, so even the polygonal render is unchanged.
    turn = Rotation.from_euler("z", 36, degrees=True).as_matrix()
    estimates = results_io.ground_truth_estimates(split, split.targets())
    for estimate in estimates:
        if estimate.obj_id == 5:
            estimate.rotation = estimate.rotation @ turn
    scores = scoring.score_results(split, estimates, split.targets())
    assert scores["per_object"]["5"]["AR_MSSD"] == 1.0 and scores["per_object"]["5"]["AR_MSPD"] == 1.0
    assert scores["per_object"]["5"]["AR_VSD"] == 1.0 and scores["AR"] == 1.0


def test_scoring_the_same_file_twice_gives_the_same_numbers(synthetic, tmp_path):
    root, _ = synthetic
    split = BopSplit(root, "test")
    rng = np.random.default_rng(0)
    estimates = results_io.ground_truth_estimates(split, split.targets())
    for estimate in estimates:
        estimate.translation = estimate.translation + rng.normal(0, 6.0, 3)
    results_io.write_results(tmp_path / "noisy.csv", estimates)
    first, second = (scoring.score_results(split, results_io.read_results(tmp_path / "noisy.csv", split),
                                               split.targets()) for _ in range(2))  # fmt: skip
    assert first == second and 0.0 < first["AR_MSSD"] < 1.0


# --- the real LM-O sample --------------------------------------------------------------------


@pytest.mark.lmo
def test_lmo_sample_ground_truth_scores_one(tmp_path):
    if not LMO_BOP.is_dir():
        pytest.skip(f"LM-O sample not found at {LMO_BOP}")
    split = BopSplit(LMO_BOP, "test")
    targets = split.targets()
    scores = _score(LMO_BOP, results_io.ground_truth_estimates(split, targets), tmp_csv=tmp_path / "gt.csv")
    assert scores["AR_MSSD"] == 1.0 and scores["AR_MSPD"] == 1.0 and scores["AR_VSD"] is None
    assert scores["num_targets"] == sum(sum(objects.values()) for objects in targets.values())


# --- a model's results file (evaluate.py --weights ... --bop-results) -------------------------


class _GroundTruthModel(runtime.Predictor):
    """Stands in for the model (a runtime.Predictor): returns each image's ground truth as its detections."""

    backend = "keras"

    def __init__(self, reader, input_size, padding=3):
        from core.preprocessing import preprocess_image

        super().__init__("<ground truth>", input_size)
        self.answers = {}
        for index in range(reader.size()):
            network_image, _ = preprocess_image(reader.load_image(index), input_size)
            truth = reader.load_annotations(index)
            count = len(truth["labels"])
            rotations = np.asarray(truth["rotations"], dtype=np.float64).reshape(-1, 3)  # axis-angle
            pad = lambda array, value: np.concatenate([array, np.full((padding,) + array.shape[1:], value)])[None]
            self.answers[network_image.tobytes()] = [
                pad(np.asarray(truth["bboxes"], np.float32), 0.0), pad(np.linspace(0.9, 0.8, count), 0.0),
                pad(np.asarray(truth["labels"]), -1), pad(rotations, 0.0), pad(np.asarray(truth["translations"]), 0.0),
            ]  # fmt: skip

    def _run(self, image, camera_parameters):
        answer = self.answers[np.asarray(image[0]).tobytes()]
        return dict(zip(("boxes", "scores", "labels", "rotations", "translations"), answer))


def test_bop_results_of_a_perfect_model_round_trip_to_ar_one(synthetic, tmp_path, monkeypatch):
    from generators.bop import BOPGenerator

    root, _ = synthetic
    reader = BOPGenerator(str(root), train=False, split="test", input_size=128, six_dof_augmentation=False,
                          color_augmentation=False, shuffle=False)  # fmt: skip
    model = _GroundTruthModel(reader, 128)
    monkeypatch.setattr(evaluate, "load_prediction_model", lambda *args, **kwargs: model)
    monkeypatch.setattr(evaluate, "check_model_file", lambda path, expected=None: "hdf5")  # the weights are a stand-in
    weights = tmp_path / "fake.weights.h5"
    weights.write_bytes(b"")
    out_dir = tmp_path / "results"
    out_dir.mkdir()
    output = tmp_path / "metrics.json"
    evaluate.main(["--weights", str(weights), "--input-size", "128", "--bop-results", str(out_dir), "--no-progress",
                   "--output", str(output), "bop", str(root), "--test-split", "test"])  # fmt: skip
    csv = out_dir / "efficientpose_data-test.csv"
    assert csv.is_file()
    written = json.loads(output.read_text())["bop19"]
    assert (written["AR_VSD"], written["AR_MSSD"], written["AR_MSPD"]) == (1.0, 1.0, 1.0)
    split = BopSplit(root, "test")
    estimates = results_io.read_results(csv, split)
    # One time per image, identical on its rows (read_results checks), and positive.
    assert len(estimates) == written["num_targets"] and all(estimate.time > 0 for estimate in estimates)
    rescored = [evaluate.main(["--score-bop-results", str(csv), "bop", str(root)]) for _ in range(2)]
    assert rescored[0]["AR"] == rescored[1]["AR"] == 1.0


def test_bop_results_predict_only_the_target_images(synthetic, tmp_path, monkeypatch):
    from generators.bop import BOPGenerator

    root, _ = synthetic
    reader = BOPGenerator(str(root), train=False, split="test", input_size=128, six_dof_augmentation=False,
                          color_augmentation=False, shuffle=False)  # fmt: skip
    monkeypatch.setattr(evaluate, "load_prediction_model", lambda *args, **kwargs: _GroundTruthModel(reader, 128))
    monkeypatch.setattr(evaluate, "check_model_file", lambda path, expected=None: "hdf5")  # the weights are a stand-in
    weights = tmp_path / "fake.weights.h5"
    weights.write_bytes(b"")
    first = min(BopSplit(root, "test").images)
    targets = tmp_path / "targets.json"
    targets.write_text(json.dumps([{"scene_id": first[0], "im_id": first[1], "obj_id": 6, "inst_count": 1}]))
    csv = tmp_path / "mine.csv"
    evaluate.main(["--weights", str(weights), "--input-size", "128", "--bop-results", str(csv), "--no-progress",
                   "bop", str(root), "--targets", str(targets)])  # fmt: skip
    rows = results_io.read_results(csv)
    assert [(row.scene_id, row.im_id, row.obj_id) for row in rows] == [first + (6,)]
    scores = evaluate.main(["--score-bop-results", str(csv), "bop", str(root), "--targets", str(targets)])
    assert scores["AR"] == 1.0 and scores["num_targets"] == 1


def test_models_eval_is_preferred_as_in_bop_toolkit(tmp_path):
    root = write_dataset(tmp_path, BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)]})
    rotation, translation = BOX_POSE
    shifted = [_estimate(0, 1, rotation, np.add(translation, (0.12 * model_diameter(BOX), 0.0, 0.0)))]
    assert _score(root, shifted)["AR_MSSD"] == pytest.approx(0.8)
    # An evaluation model folder whose diameter is ten times larger: the same shift is 0.012 of it.
    (root / "models_eval").mkdir()
    info = json.loads((root / "models" / "models_info.json").read_text())
    info["1"]["diameter"] *= 10
    (root / "models_eval" / "models_info.json").write_text(json.dumps(info))
    (root / "models_eval" / "obj_000001.ply").write_bytes((root / "models" / "obj_000001.ply").read_bytes())
    assert BopSplit(root, "test").models_dir == str(root / "models_eval")
    assert _score(root, shifted)["AR_MSSD"] == 1.0
