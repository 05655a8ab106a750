"""generators/io/bop_scene.py: the one reader of BOP scene files, on a scene written by hand."""
import json

import numpy as np
import pytest

from generators.files import DatasetError
from generators.io import bop_scene

# Off by 1% from a rotation, as real LM-O annotations are: the reader keeps it as written.
ROTATION = [1.01, 0, 0, 0, 1, 0, 0, 0, 1]
CAM_K = [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1]


def _write_scene(folder, gt=None, cameras=None, info=None):
    folder.mkdir(parents=True, exist_ok=True)
    gt = gt or {"3": [{"obj_id": 5, "cam_R_m2c": ROTATION, "cam_t_m2c": [1, 2, 800]},
                      {"obj_id": 9, "cam_R_m2c": ROTATION, "cam_t_m2c": [3, 4, 900]}]}  # fmt: skip
    cameras = cameras or {"3": {"cam_K": CAM_K, "depth_scale": 0.1}}
    for name, content in (("scene_gt", gt), ("scene_camera", cameras), ("scene_gt_info", info)):
        if content is not None:
            (folder / f"{name}.json").write_text(json.dumps(content))
    return folder


def test_integral_obj_ids_of_any_spelling_are_read(tmp_path):
    gt = {"3": [{"obj_id": 5.0, "cam_R_m2c": ROTATION, "cam_t_m2c": [1, 2, 800]},
                {"obj_id": "9", "cam_R_m2c": ROTATION, "cam_t_m2c": [3, 4, 900]}]}  # fmt: skip
    (image,) = bop_scene.read_scene(_write_scene(tmp_path / "scene", gt)).values()
    assert [instance.obj_id for instance in image.instances] == [5, 9]
    assert all(type(instance.obj_id) is int for instance in image.instances)


def test_read_scene_returns_the_files_values(tmp_path):
    scene = _write_scene(tmp_path / "000002", info={"3": [{"visib_fract": 0.5}, {"visib_fract": 1.0}]})
    (image,) = bop_scene.read_scene(scene).values()
    assert image.im_id == 3 and [instance.obj_id for instance in image.instances] == [5, 9]
    np.testing.assert_array_equal(image.instances[0].rotation, np.reshape(ROTATION, (3, 3)))
    np.testing.assert_array_equal(image.instances[1].translation, [3, 4, 900])
    np.testing.assert_array_equal(image.camera.camera_matrix, np.reshape(CAM_K, (3, 3)))
    assert image.camera.depth_scale == 0.1
    np.testing.assert_array_equal(image.visible_fractions, [0.5, 1.0])
    # Without scene_gt_info.json there is no visibility to report.
    (tmp_path / "000002" / "scene_gt_info.json").unlink()
    assert bop_scene.read_scene(scene)[3].visible_fractions is None


@pytest.mark.parametrize("gt, cameras, info, match", [
    (None, {"4": {"cam_K": CAM_K}}, None, r"scene_camera.json: image 3: missing field 'cam_K'"),
    (None, {"three": {"cam_K": CAM_K}}, None, r"scene_camera.json: image id 'three' is not an integer"),
    (None, {"3": {"cam_K": [0, 0, 1, 0, 1, 1, 0, 0, 1]}}, None, r"image 3: 'cam_K' has non-positive focal length"),
    ({"3": [{"cam_R_m2c": ROTATION, "cam_t_m2c": [0, 0, 1]}]}, None, None, r"image 3, instance 0: missing field 'obj_id'"),
    ({"3": [{"obj_id": 1, "cam_R_m2c": ROTATION, "cam_t_m2c": [0, 0]}]}, None, None,
     r"image 3, instance 0: field 'cam_t_m2c' has 2 values, expected 3"),
    ({"3": [{"obj_id": "one", "cam_R_m2c": ROTATION, "cam_t_m2c": [0, 0, 1]}]}, None, None,
     r"scene_gt\.json: image 3, instance 0: field 'obj_id' is not an integer \('one'\)"),
    ({"3": [{"obj_id": 1.5, "cam_R_m2c": ROTATION, "cam_t_m2c": [0, 0, 1]}]}, None, None,
     r"image 3, instance 0: field 'obj_id' is not an integer \(1\.5\)"),
    ({"3": [{"obj_id": True, "cam_R_m2c": ROTATION, "cam_t_m2c": [0, 0, 1]}]}, None, None,
     r"image 3, instance 0: field 'obj_id' is not an integer \(True\)"),
    ({"3": [], "03": []}, None, None, r"scene_gt\.json: image id 3 appears twice \(key '03'\)"),
    (None, None, {"3": [{"visib_fract": 1.0}]}, r"scene_gt_info.json: image 3: 1 entries for 2 instances"),
    (None, None, {"3": [{"visib_fract": 1.0}, {}]}, r"image 3: every instance needs a numeric 'visib_fract'"),
])  # fmt: skip
def test_malformed_scene_files_name_the_file_image_and_field(tmp_path, gt, cameras, info, match):
    scene = _write_scene(tmp_path / "scene", gt, cameras, info)
    with pytest.raises(DatasetError, match=match):
        bop_scene.read_scene(scene)
