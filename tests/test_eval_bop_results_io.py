"""eval/bop/results_io.py: BOP19 results files written, read back and refused line by line.

The checks against the split run on a hand-built one-box BOP folder (tests/bop_data.py); the
estimates of a model's detections are worked out by hand.
"""
import numpy as np
import pytest

import evaluate
from eval.bop import results_io
from eval.bop.split import BopResultsError, BopSplit
from tests.bop_data import BOX_MODEL, BOX_POSE, estimate, write_dataset

GOOD_ROW = "0,0,1,0.9,1 0 0 0 1 0 0 0 1,10 -5 600,0.2"


@pytest.fixture()
def box_split(tmp_path):
    return BopSplit(write_dataset(tmp_path / "data", BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)]}), "test")


def _bad(tmp_path, split, lines, match):
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(BopResultsError, match=match) as error:
        results_io.read_results(path, split)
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
        results_io.read_results(path, box_split)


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
    with pytest.raises(BopResultsError, match="results file not found"):
        results_io.read_results(tmp_path / "absent.csv", box_split)


def test_command_line_errors_are_one_line_exits(tmp_path, box_split):
    path = tmp_path / "bad.csv"
    path.write_text(f"{HEADER}\n0,0,9,0.9,1 0 0 0 1 0 0 0 1,10 -5 600,0.2\n")
    with pytest.raises(SystemExit, match=r"bad.csv: line 2: obj_id 9"):
        evaluate.main(["--score-bop-results", str(path), "bop", box_split.root])
    with pytest.raises(SystemExit):  # argparse: --weights is required without --score-bop-results
        evaluate.main(["bop", box_split.root])


def test_estimates_from_predictions_keep_inst_count_best_target_detections():
    rotations = np.tile(np.eye(3), (4, 1, 1))
    prediction = {"scores": np.array([0.2, 0.9, 0.5, 0.0]), "labels": np.array([0, 0, 1, -1]),
                  "rotations": rotations, "translations": np.zeros((4, 3))}  # fmt: skip
    targets = {(2, 7): {10: 1}}  # one instance of object 10 (label 0); object 20 is no target
    estimates = results_io.estimates_from_predictions([(2, 7)], [prediction], [0.04], lambda label: (10, 20)[label],
                                                       targets)  # fmt: skip
    assert [(e.obj_id, e.score, e.time) for e in estimates] == [(10, 0.9, 0.04)]
    everything = results_io.estimates_from_predictions([(2, 7)], [prediction], [0.04], lambda label: (10, 20)[label])
    assert [(e.obj_id, e.score) for e in everything] == [(10, 0.9), (20, 0.5), (10, 0.2)]
    assert results_io.image_key("/data/lmo/test/000002/rgb/000061.png") == (2, 61)


def test_command_line_prints_the_metres_warning_as_one_line(tmp_path, box_split, capsys):
    path = tmp_path / "metres.csv"
    path.write_text(f"{HEADER}\n0,0,1,0.9,1 0 0 0 1 0 0 0 1,0.01 -0.005 0.6,0.2\n")
    scores = evaluate.main(["--score-bop-results", str(path), "bop", box_split.root])
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert lines == [f"warning: {path}: every t is shorter than 10; BOP wants t in mm, these look like metres"]
    assert scores["AR_MSSD"] == 0.0


def test_written_rows_read_back_as_the_same_estimates(tmp_path, box_split):
    rotation, translation = BOX_POSE
    written = [estimate(0, 1, rotation, translation, score=0.75, time=0.125)]
    path = tmp_path / "round_trip.csv"
    results_io.write_results(path, written)
    assert path.read_text().splitlines()[0] == HEADER
    (row,) = results_io.read_results(path, box_split)
    assert (row.scene_id, row.im_id, row.obj_id, row.score, row.time, row.line) == (0, 0, 1, 0.75, 0.125, 2)
    # Nine significant digits: the pose comes back to float precision of the text.
    np.testing.assert_allclose(row.rotation, rotation, atol=1e-8)
    np.testing.assert_allclose(row.translation, translation, atol=1e-6)


def test_results_filename_follows_bop():
    assert results_io.results_filename("efficient_pose", "lm-o", "test") == "efficientpose_lmo-test.csv"
