"""eval/bop/split.py: a BOP split's ground truth as the BOP19 scorer sees it, on hand-built folders."""
import json

import numpy as np
import pytest

from eval.bop.split import BopResultsError, BopSplit
from tests.bop_data import BOX_MODEL, BOX_POSE, write_dataset


def _scene(root):
    return root / "test" / "000000"


def test_images_hold_the_files_ground_truth_camera_and_visibility(tmp_path):
    rotation, translation = BOX_POSE
    root = write_dataset(tmp_path, BOX_MODEL, {4: [(1, rotation, translation, 0.25), (1, rotation, (0, 0, 900.0), 0.0)]})
    split = BopSplit(root, "test")
    image = split.images[(0, 4)]
    np.testing.assert_array_equal(image.obj_ids, [1, 1])
    np.testing.assert_allclose(image.rotations[0], rotation)
    np.testing.assert_allclose(image.translations, [translation, (0, 0, 900.0)])
    np.testing.assert_allclose(image.visible_fractions, [0.25, 0.0])
    # camera.json gives the size; cam_K comes from scene_camera.json (tests/bop_data.CAMERA).
    assert (image.width, image.height) == (320, 240)
    np.testing.assert_array_equal(image.camera_matrix, [[500.0, 0, 160.0], [0, 500.0, 120.0], [0, 0, 1]])
    # Without a targets file every visible instance is a target (visib_fract 0 is not).
    assert split.targets() == {(0, 4): {1: 1}}


def test_scene_depth_scale_overrides_the_dataset_camera(tmp_path):
    root = write_dataset(tmp_path, BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)]})
    cameras = json.loads((_scene(root) / "scene_camera.json").read_text())
    cameras["0"]["depth_scale"] = 0.1
    (_scene(root) / "scene_camera.json").write_text(json.dumps(cameras))
    assert BopSplit(root, "test").images[(0, 0)].depth_scale == 0.1


def test_a_malformed_scene_file_is_refused_naming_it(tmp_path):
    root = write_dataset(tmp_path, BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)]})
    gt_path = _scene(root) / "scene_gt.json"
    gt = json.loads(gt_path.read_text())
    gt["0"][0]["cam_R_m2c"] = gt["0"][0]["cam_R_m2c"][:8]
    gt_path.write_text(json.dumps(gt))
    with pytest.raises(BopResultsError, match=r"scene_gt.json: image 0, instance 0: field 'cam_R_m2c' has 8 values"):
        BopSplit(root, "test")


def test_a_target_outside_the_split_is_refused(tmp_path):
    root = write_dataset(tmp_path, BOX_MODEL, {0: [(1, *BOX_POSE, 1.0)]},
                         targets=[{"scene_id": 0, "im_id": 9, "obj_id": 1, "inst_count": 1}])  # fmt: skip
    with pytest.raises(BopResultsError, match=r"entry 0: scene 0 image 9 is not in"):
        BopSplit(root, "test").targets()
