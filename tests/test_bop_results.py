"""eval/bop_results.py and ``evaluate.py --score-bop-results``: BOP19 scoring of results files.

Hand-built BOP folders (a box, a plane) give scores worked out by hand; synthetic BOP data with
depth (synthesize.py) checks ground truth and symmetric equivalents at AR 1.0 on all three
metrics; the real LM-O sample checks AR_MSSD = AR_MSPD = 1.0.
"""
import json
import pathlib

import numpy as np
import pytest
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

import evaluate
import runtime
import synthesize
from eval import bop_results
from generators.object_models import model_diameter, write_ply
from tests.conftest import LMO_SAMPLE

LMO_BOP = LMO_SAMPLE / "bop"
BOX = np.array([[x, y, z] for x in (-30.0, 30.0) for y in (-20.0, 20.0) for z in (-10.0, 10.0)])
PLANE = np.array([[x, y, 0.0] for x in (-40.0, 40.0) for y in (-40.0, 40.0)])
CAMERA = (500.0, 500.0, 160.0, 120.0)
WIDTH, HEIGHT = 320, 240
TURN_Z_180 = Rotation.from_euler("z", 180, degrees=True).as_matrix()


def _outward_faces(points):
    """Triangles of the convex hull, wound counter-clockwise seen from outside."""
    hull = ConvexHull(points)
    faces = hull.simplices.copy()
    centre = points.mean(axis=0)
    corners = points[faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    inward = np.einsum("fk,fk->f", normals, corners[:, 0] - centre) < 0
    faces[inward] = faces[inward][:, ::-1]
    return faces


def _write_dataset(root, objects, images, width=WIDTH, height=HEIGHT, camera=CAMERA, depth=False, targets=None):
    """A one-scene BOP test split.

    Args:
        objects: {obj_id: (points, faces or None, extra models_info keys)}.
        images: {im_id: [(obj_id, R, t, visib_fract), ...]}.
        depth: render depth/ images of the ground truth with the project's rasteriser.
        targets: list of target dicts written as test_targets_bop19.json.
    """
    root = pathlib.Path(root)
    (root / "models").mkdir(parents=True)
    info = {}
    for obj_id, (points, faces, extra) in objects.items():
        write_ply(root / "models" / f"obj_{obj_id:06d}.ply", points, faces)
        minimum, size = points.min(0), points.max(0) - points.min(0)
        info[str(obj_id)] = {"diameter": model_diameter(points), "min_x": minimum[0], "min_y": minimum[1],
                             "min_z": minimum[2], "size_x": size[0], "size_y": size[1], "size_z": size[2], **extra}  # fmt: skip
    (root / "models" / "models_info.json").write_text(json.dumps(info))
    fx, fy, cx, cy = camera
    camera_file = {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": width, "height": height, "depth_scale": 1.0}
    (root / "camera.json").write_text(json.dumps(camera_file))
    scene = root / "test" / "000000"
    scene.mkdir(parents=True)
    matrix = synthesize.camera_matrix_for(width, height, camera)
    gt, cameras, gt_info = {}, {}, {}
    for im_id, instances in images.items():
        gt[str(im_id)] = [{"cam_R_m2c": np.asarray(R).reshape(-1).tolist(), "cam_t_m2c": list(t), "obj_id": o}
                          for o, R, t, _ in instances]  # fmt: skip
        cameras[str(im_id)] = {"cam_K": matrix.reshape(-1).tolist(), "depth_scale": 1.0}
        gt_info[str(im_id)] = [{"visib_fract": v} for *_, v in instances]
        if depth:
            import cv2

            (scene / "depth").mkdir(exist_ok=True)
            renders = [synthesize.render_depth(objects[o][0], objects[o][1], R, t, matrix, width, height)
                       for o, R, t, _ in instances]  # fmt: skip
            stacked = np.where(np.stack(renders) > 0, np.stack(renders), np.inf).min(axis=0)
            image = np.where(np.isfinite(stacked), np.rint(stacked), 0).astype(np.uint16)
            cv2.imwrite(str(scene / "depth" / f"{im_id:06d}.png"), image)
    for name, content in (("scene_gt", gt), ("scene_camera", cameras), ("scene_gt_info", gt_info)):
        (scene / f"{name}.json").write_text(json.dumps(content))
    if targets is not None:
        (root / "test_targets_bop19.json").write_text(json.dumps(targets))
    return root


def _estimate(im_id, obj_id, rotation, translation, score=1.0, time=0.25):
    return bop_results.Estimate(0, im_id, obj_id, score, np.asarray(rotation, float), np.asarray(translation, float), time)


def _score(root, estimates, targets_path=None, tmp_csv=None):
    """Writes the estimates as a CSV, reads it back and scores it (the round trip of the CLI)."""
    split = bop_results.BopSplit(root, "test")
    path = tmp_csv or pathlib.Path(root) / "results.csv"
    bop_results.write_results(path, estimates)
    return bop_results.score_results(split, bop_results.read_results(path, split), split.targets(targets_path))


BOX_MODEL = {1: (BOX, _outward_faces(BOX), {})}
BOX_POSE = (Rotation.from_euler("xyz", [20, -30, 40], degrees=True).as_matrix(), (10.0, -5.0, 600.0))


# --- hand-worked scores on hand-built folders ------------------------------------------------


def test_shifted_poses_give_the_mssd_recall_worked_by_hand(tmp_path):
    diameter = model_diameter(BOX)  # 2·sqrt(30² + 20² + 10²)
    root = _write_dataset(tmp_path, BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)], 1: [(1, *BOX_POSE, 1.0)]})
    rotation, translation = BOX_POSE
    shift = np.array([0.12 * diameter, 0.0, 0.0])  # MSSD = 0.12 of the diameter
    scores = _score(root, [_estimate(0, 1, rotation, np.add(translation, shift)), _estimate(1, 1, rotation, translation)])
    # Image 0 is correct from threshold 0.15 on (8 of 10), image 1 always: recalls 0.5, 0.5, then 1.
    assert scores["recalls"]["MSSD"] == pytest.approx([0.5, 0.5] + [1.0] * 8)
    assert scores["AR_MSSD"] == pytest.approx((0.5 * 2 + 8) / 10)
    assert scores["AR_VSD"] is None and scores["AR"] == pytest.approx((scores["AR_MSSD"] + scores["AR_MSPD"]) / 2)
    assert scores["per_object"]["1"]["num_targets"] == 2 and scores["num_estimates"] == 2


def test_a_missing_estimate_is_a_miss(tmp_path):
    root = _write_dataset(tmp_path, BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)], 1: [(1, *BOX_POSE, 1.0)]})
    scores = _score(root, [_estimate(1, 1, *BOX_POSE)])
    assert scores["AR_MSSD"] == pytest.approx(0.5) and scores["AR_MSPD"] == pytest.approx(0.5)
    assert scores["num_targets"] == 2


def test_a_lower_scored_duplicate_does_not_rescue_a_miss(tmp_path):
    root = _write_dataset(tmp_path, BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)]})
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
    root = _write_dataset(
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
    root = _write_dataset(tmp_path, BOX_MODEL, {0: [(1, rotation, translation, 0.3), (1, *other, 0.7)]},
                          targets=[{"scene_id": 0, "im_id": 0, "obj_id": 1, "inst_count": 1}])  # fmt: skip
    # The more visible instance is the one to find; the other one is not a target.
    assert _score(root, [_estimate(0, 1, *other)])["AR_MSSD"] == 1.0
    assert _score(root, [_estimate(0, 1, rotation, translation)])["AR_MSSD"] == 0.0


def test_without_a_targets_file_every_visible_instance_counts(tmp_path):
    rotation, translation = BOX_POSE
    other = (rotation, np.add(translation, (120.0, 0.0, 0.0)))
    root = _write_dataset(tmp_path, BOX_MODEL, {0: [(1, rotation, translation, 0.0), (1, *other, 0.4)]})
    scores = _score(root, [_estimate(0, 1, *other)])
    assert scores["num_targets"] == 1 and scores["AR_MSSD"] == 1.0


def test_mspd_is_scaled_by_640_over_the_image_width(tmp_path):
    # A fronto-parallel plane at 1 m shifted 14 mm sideways moves every vertex fx·14/1000 = 7 px.
    gt = (np.eye(3), (0.0, 0.0, 1000.0))
    estimate = _estimate(0, 1, np.eye(3), (14.0, 0.0, 1000.0))
    plane = {1: (PLANE, None, {})}
    wide = _score(_write_dataset(tmp_path / "640", plane, {0: [(1, *gt, 1.0)]}, width=640, height=480), [estimate])
    narrow = _score(_write_dataset(tmp_path / "320", plane, {0: [(1, *gt, 1.0)]}, width=320, height=240), [estimate])
    # 640 wide: 7 px is correct from 10 px on (9 of 10); 320 wide: it counts as 14 px (8 of 10).
    assert wide["recalls"]["MSPD"] == [0.0] + [1.0] * 9 and wide["AR_MSPD"] == pytest.approx(0.9)
    assert narrow["recalls"]["MSPD"] == [0.0, 0.0] + [1.0] * 8 and narrow["AR_MSPD"] == pytest.approx(0.8)


def test_discrete_symmetry_with_depth_scores_one_and_needs_the_symmetry(tmp_path):
    symmetric = {1: (BOX, _outward_faces(BOX), {"symmetries_discrete": [_four_by_four(TURN_Z_180)]})}
    rotation, translation = BOX_POSE
    turned = _estimate(0, 1, rotation @ TURN_Z_180, translation)
    scores = _score(_write_dataset(tmp_path / "sym", symmetric, {0: [(1, *BOX_POSE, 1.0)]}, depth=True), [turned])
    assert (scores["AR_VSD"], scores["AR_MSSD"], scores["AR_MSPD"], scores["AR"]) == (1.0, 1.0, 1.0, 1.0)
    plain = _score(_write_dataset(tmp_path / "plain", BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)]}, depth=True), [turned])
    assert plain["AR_MSSD"] < 1.0 and plain["AR_MSPD"] < 1.0
    # The box's depth render is the same turned by 180° (VSD needs no declared symmetry).
    assert plain["AR_VSD"] == 1.0


def _four_by_four(rotation):
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    return matrix.reshape(-1).tolist()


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
    split = bop_results.BopSplit(root, "test")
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
    split = bop_results.BopSplit(root, "test")
    csv = tmp_path / "efficientpose_synthetic-test.csv"
    bop_results.write_results(csv, bop_results.ground_truth_estimates(split, split.targets(), time=0.125))
    output = tmp_path / "scores.json"
    scores = evaluate.main(["--score-bop-results", str(csv), "bop", str(root), "--test-split", "test",
                            "--output", str(output)])  # fmt: skip
    written = json.loads(output.read_text())
    assert {"AR_MSSD", "AR_MSPD", "AR_VSD", "AR", "per_object"} <= set(written)
    assert (written["AR_VSD"], written["AR_MSSD"], written["AR_MSPD"], written["AR"]) == (1.0, 1.0, 1.0, 1.0)
    assert sorted(written["per_object"]) == ["1", "5", "6"] and scores["average_time_per_image"] == 0.125
    assert written["num_targets"] == 6 * len(bop_results.BopSplit(root, "test").images)


def test_continuous_symmetric_equivalent_scores_one(synthetic):
    root, summary = synthetic
    assert summary["symmetric_ids"] == [5]
    split = bop_results.BopSplit(root, "test")
    # 36° is a whole number of the mesh's 9° segments, so even the polygonal render is unchanged.
    turn = Rotation.from_euler("z", 36, degrees=True).as_matrix()
    estimates = bop_results.ground_truth_estimates(split, split.targets())
    for estimate in estimates:
        if estimate.obj_id == 5:
            estimate.rotation = estimate.rotation @ turn
    scores = bop_results.score_results(split, estimates, split.targets())
    assert scores["per_object"]["5"]["AR_MSSD"] == 1.0 and scores["per_object"]["5"]["AR_MSPD"] == 1.0
    assert scores["per_object"]["5"]["AR_VSD"] == 1.0 and scores["AR"] == 1.0


def test_scoring_the_same_file_twice_gives_the_same_numbers(synthetic, tmp_path):
    root, _ = synthetic
    split = bop_results.BopSplit(root, "test")
    rng = np.random.default_rng(0)
    estimates = bop_results.ground_truth_estimates(split, split.targets())
    for estimate in estimates:
        estimate.translation = estimate.translation + rng.normal(0, 6.0, 3)
    bop_results.write_results(tmp_path / "noisy.csv", estimates)
    first, second = (bop_results.score_results(split, bop_results.read_results(tmp_path / "noisy.csv", split),
                                               split.targets()) for _ in range(2))  # fmt: skip
    assert first == second and 0.0 < first["AR_MSSD"] < 1.0


# --- the real LM-O sample --------------------------------------------------------------------


@pytest.mark.lmo
def test_lmo_sample_ground_truth_scores_one(tmp_path):
    if not LMO_BOP.is_dir():
        pytest.skip(f"LM-O sample not found at {LMO_BOP}")
    split = bop_results.BopSplit(LMO_BOP, "test")
    targets = split.targets()
    scores = _score(LMO_BOP, bop_results.ground_truth_estimates(split, targets), tmp_csv=tmp_path / "gt.csv")
    assert scores["AR_MSSD"] == 1.0 and scores["AR_MSPD"] == 1.0 and scores["AR_VSD"] is None
    assert scores["num_targets"] == sum(sum(objects.values()) for objects in targets.values())


# --- bad input ---------------------------------------------------------------------------------

GOOD_ROW = "0,0,1,0.9,1 0 0 0 1 0 0 0 1,10 -5 600,0.2"


@pytest.fixture()
def box_split(tmp_path):
    return bop_results.BopSplit(_write_dataset(tmp_path / "data", BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)]}), "test")


def _bad(tmp_path, split, lines, match):
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(bop_results.BopResultsError, match=match) as error:
        bop_results.read_results(path, split)
    assert str(path) in str(error.value)
    return error


HEADER = "scene_id,im_id,obj_id,score,R,t,time"


def test_wrong_header(tmp_path, box_split):
    _bad(tmp_path, box_split, ["scene_id,im_id,obj_id,score,R,t", GOOD_ROW], "line 1: header must be")


def test_r_not_nine_numbers(tmp_path, box_split):
    _bad(tmp_path, box_split, [HEADER, GOOD_ROW, "0,0,1,0.8,1 0 0 0 1 0 0 0,10 -5 600,0.2"],
         "line 3: field R must be 9 finite numbers, got 8")  # fmt: skip


def test_r_not_a_rotation(tmp_path, box_split):
    _bad(tmp_path, box_split, [HEADER, "0,0,1,0.8,2 0 0 0 2 0 0 0 2,10 -5 600,0.2"], "line 2: field R is not a rotation")
    _bad(tmp_path, box_split, [HEADER, "0,0,1,0.8,-1 0 0 0 1 0 0 0 1,10 -5 600,0.2"], "line 2: field R is not a rotation")


def test_t_in_metres_warns(tmp_path, box_split):
    path = tmp_path / "metres.csv"
    path.write_text(f"{HEADER}\n0,0,1,0.9,1 0 0 0 1 0 0 0 1,0.01 -0.005 0.6,0.2\n")
    with pytest.warns(UserWarning, match="metres"):
        bop_results.read_results(path, box_split)


def test_unknown_obj_id(tmp_path, box_split):
    _bad(tmp_path, box_split, [HEADER, "0,0,7,0.9,1 0 0 0 1 0 0 0 1,10 -5 600,0.2"],
         "line 2: obj_id 7 is not in .*models_info.json")  # fmt: skip


def test_image_not_in_split(tmp_path, box_split):
    _bad(tmp_path, box_split, [HEADER, GOOD_ROW, "0,4,1,0.9,1 0 0 0 1 0 0 0 1,10 -5 600,0.2"],
         "line 3: scene 0 image 4 is not in the split")  # fmt: skip


def test_differing_time_within_one_image(tmp_path, box_split):
    _bad(tmp_path, box_split, [HEADER, GOOD_ROW, "0,0,1,0.5,1 0 0 0 1 0 0 0 1,10 -5 600,0.3"],
         "line 3: time 0.3 differs from 0.2 on line 2")  # fmt: skip


def test_non_numeric_field_and_missing_file(tmp_path, box_split):
    _bad(tmp_path, box_split, [HEADER, "0,0,1,high,1 0 0 0 1 0 0 0 1,10 -5 600,0.2"], "line 2: field score is not numeric")
    with pytest.raises(bop_results.BopResultsError, match="results file not found"):
        bop_results.read_results(tmp_path / "absent.csv", box_split)


def test_command_line_errors_are_one_line_exits(tmp_path, box_split):
    path = tmp_path / "bad.csv"
    path.write_text(f"{HEADER}\n0,0,9,0.9,1 0 0 0 1 0 0 0 1,10 -5 600,0.2\n")
    with pytest.raises(SystemExit, match=r"bad.csv: line 2: obj_id 9"):
        evaluate.main(["--score-bop-results", str(path), "bop", box_split.root])
    with pytest.raises(SystemExit):  # argparse: --weights is required without --score-bop-results
        evaluate.main(["bop", box_split.root])


# --- a model's results file (evaluate.py --weights ... --bop-results) -------------------------


class _GroundTruthModel(runtime.Predictor):
    """Stands in for the model (a runtime.Predictor): returns each image's ground truth as its detections."""

    backend = "keras"

    def __init__(self, reader, input_size, padding=3):
        from generators.common import preprocess_image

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
    split = bop_results.BopSplit(root, "test")
    estimates = bop_results.read_results(csv, split)
    # One time per image, identical on its rows (read_results checks), and positive.
    assert len(estimates) == written["num_targets"] and all(estimate.time > 0 for estimate in estimates)
    rescored = [evaluate.main(["--score-bop-results", str(csv), "bop", str(root)]) for _ in range(2)]
    assert rescored[0]["AR"] == rescored[1]["AR"] == 1.0


def test_estimates_from_predictions_keep_inst_count_best_target_detections():
    rotations = np.tile(np.eye(3), (4, 1, 1))
    prediction = {"scores": np.array([0.2, 0.9, 0.5, 0.0]), "labels": np.array([0, 0, 1, -1]),
                  "rotations": rotations, "translations": np.zeros((4, 3))}  # fmt: skip
    targets = {(2, 7): {10: 1}}  # one instance of object 10 (label 0); object 20 is no target
    estimates = bop_results.estimates_from_predictions([(2, 7)], [prediction], [0.04], lambda label: (10, 20)[label],
                                                       targets)  # fmt: skip
    assert [(e.obj_id, e.score, e.time) for e in estimates] == [(10, 0.9, 0.04)]
    everything = bop_results.estimates_from_predictions([(2, 7)], [prediction], [0.04], lambda label: (10, 20)[label])
    assert [(e.obj_id, e.score) for e in everything] == [(10, 0.9), (20, 0.5), (10, 0.2)]
    assert bop_results.image_key("/data/lmo/test/000002/rgb/000061.png") == (2, 61)


def test_bop_results_predict_only_the_target_images(synthetic, tmp_path, monkeypatch):
    from generators.bop import BOPGenerator

    root, _ = synthetic
    reader = BOPGenerator(str(root), train=False, split="test", input_size=128, six_dof_augmentation=False,
                          color_augmentation=False, shuffle=False)  # fmt: skip
    monkeypatch.setattr(evaluate, "load_prediction_model", lambda *args, **kwargs: _GroundTruthModel(reader, 128))
    weights = tmp_path / "fake.weights.h5"
    weights.write_bytes(b"")
    first = min(bop_results.BopSplit(root, "test").images)
    targets = tmp_path / "targets.json"
    targets.write_text(json.dumps([{"scene_id": first[0], "im_id": first[1], "obj_id": 6, "inst_count": 1}]))
    csv = tmp_path / "mine.csv"
    evaluate.main(["--weights", str(weights), "--input-size", "128", "--bop-results", str(csv), "--no-progress",
                   "bop", str(root), "--targets", str(targets)])  # fmt: skip
    rows = bop_results.read_results(csv)
    assert [(row.scene_id, row.im_id, row.obj_id) for row in rows] == [first + (6,)]
    scores = evaluate.main(["--score-bop-results", str(csv), "bop", str(root), "--targets", str(targets)])
    assert scores["AR"] == 1.0 and scores["num_targets"] == 1


def test_models_eval_is_preferred_as_in_bop_toolkit(tmp_path):
    root = _write_dataset(tmp_path, BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)]})
    rotation, translation = BOX_POSE
    shifted = [_estimate(0, 1, rotation, np.add(translation, (0.12 * model_diameter(BOX), 0.0, 0.0)))]
    assert _score(root, shifted)["AR_MSSD"] == pytest.approx(0.8)
    # An evaluation model folder whose diameter is ten times larger: the same shift is 0.012 of it.
    (root / "models_eval").mkdir()
    info = json.loads((root / "models" / "models_info.json").read_text())
    info["1"]["diameter"] *= 10
    (root / "models_eval" / "models_info.json").write_text(json.dumps(info))
    (root / "models_eval" / "obj_000001.ply").write_bytes((root / "models" / "obj_000001.ply").read_bytes())
    assert bop_results.BopSplit(root, "test").models_dir == str(root / "models_eval")
    assert _score(root, shifted)["AR_MSSD"] == 1.0


def test_command_line_prints_the_metres_warning_as_one_line(tmp_path, box_split, capsys):
    path = tmp_path / "metres.csv"
    path.write_text(f"{HEADER}\n0,0,1,0.9,1 0 0 0 1 0 0 0 1,0.01 -0.005 0.6,0.2\n")
    scores = evaluate.main(["--score-bop-results", str(path), "bop", box_split.root])
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert lines == [f"warning: {path}: every t is shorter than 10; BOP wants t in mm, these look like metres"]
    assert scores["AR_MSSD"] == 0.0
