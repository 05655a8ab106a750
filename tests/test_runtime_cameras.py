"""runtime/cameras.py: inference's camera sources, on the real LM-O sample's camera files."""
import json

import numpy as np
import pytest
import yaml

from core.geometry import LINEMOD_CAMERA_MATRIX
from generators.files import DatasetError
from runtime import cameras


def _linemod_dir(root):
    return root / "linemod_preprocessed" / "data" / "02"


def test_camera_sources(lmo_sample):
    K = cameras.parse_camera_argument("572.4114,573.57043,325.2611,242.04899")
    np.testing.assert_allclose(K, LINEMOD_CAMERA_MATRIX)
    single = cameras.load_camera_file(str(lmo_sample / "bop" / "camera.json"))
    np.testing.assert_allclose(single.camera_for(None, "any"), LINEMOD_CAMERA_MATRIX)
    per_image = cameras.load_camera_file(str(_linemod_dir(lmo_sample) / "info.yml"))
    assert sorted(per_image.per_image)[:3] == [3, 61, 102]
    assert cameras.image_id_from_name("rgb/000770.png") == 770
    with pytest.raises(cameras.InferenceSetupError, match="fx,fy,cx,cy"):
        cameras.parse_camera_argument("572,573,325")


def test_per_image_cameras_are_the_files_cam_k(lmo_sample):
    """info.yml and scene_camera.json map image ids to cam_K alike; both read to the file's numbers."""
    scene_camera = lmo_sample / "bop" / "test" / "000002" / "scene_camera.json"
    expected = {int(key): np.reshape(entry["cam_K"], (3, 3)) for key, entry in json.loads(scene_camera.read_text()).items()}
    source = cameras.load_camera_file(str(scene_camera))
    assert sorted(source.per_image) == sorted(expected)
    for image_id, K in expected.items():
        np.testing.assert_array_equal(source.camera_for(image_id, f"{image_id:06d}.png"), K)
    info = yaml.safe_load((_linemod_dir(lmo_sample) / "info.yml").read_text())
    linemod = cameras.load_camera_file(str(_linemod_dir(lmo_sample) / "info.yml"))
    np.testing.assert_array_equal(linemod.camera_for(61, "0061.png"), np.reshape(info[61]["cam_K"], (3, 3)))


def test_a_missing_camera_is_named_before_the_run(tmp_path):
    source = cameras.CameraSource(per_image={3: LINEMOD_CAMERA_MATRIX}, source="info.yml")
    cameras.check_cameras("images", ["rgb/0003.png"], source)
    with pytest.raises(cameras.InferenceSetupError, match=r"missing camera: info.yml: no 'cam_K' for image id 4 "
                                                          r"\(rgb/0004.png\) \(and 1 more\)"):
        cameras.check_cameras("images", ["rgb/0003.png", "rgb/0004.png", "rgb/0005.png"], source)
    with pytest.raises(cameras.InferenceSetupError, match="no camera intrinsics"):
        cameras.camera_source()
    with pytest.raises(cameras.InferenceSetupError, match="focal lengths must be positive"):
        cameras.camera_source("0,500,320,240")
    with pytest.raises(cameras.InferenceSetupError, match=r"--camera-file not found: .*absent\.yml"):
        cameras.camera_source(camera_file=str(tmp_path / "absent.yml"))
    (tmp_path / "empty.json").write_text("{}")
    with pytest.raises(DatasetError, match=r"empty\.json: expected a mapping \(image id -> cam_K, or fx/fy/cx/cy\)"):
        cameras.load_camera_file(str(tmp_path / "empty.json"))
