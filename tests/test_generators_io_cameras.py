"""generators/io/cameras.py: the one camera-file reader, on camera files written out by hand."""
import json

import numpy as np
import pytest

from generators.files import DatasetError
from generators.io import cameras

# Two cameras written out by hand, row-major as cam_K is.
LINEMOD_K = [[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]]
OTHER_K = [[600.0, 0.0, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]]
INFO_YML = """\
61:
  cam_K: [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0]
  depth_scale: 1.0
3:
  cam_K: [600, 0, 320, 0, 610, 240, 0, 0, 1]
"""


def test_a_linemod_info_yml_gives_its_matrices_per_image_in_file_order(tmp_path):
    path = tmp_path / "info.yml"
    path.write_text(INFO_YML)
    read = cameras.read_camera_entries(str(path))
    assert list(read) == [61, 3]
    np.testing.assert_array_equal(read[61].camera_matrix, LINEMOD_K)
    np.testing.assert_array_equal(read[3].camera_matrix, OTHER_K)
    assert read[61].depth_scale == 1.0 and read[3].depth_scale is None
    assert read[3].camera_matrix.dtype == np.float64


def test_scene_camera_json_and_camera_json(tmp_path):
    scene_camera = tmp_path / "scene_camera.json"
    scene_camera.write_text(json.dumps({"7": {"cam_K": np.ravel(OTHER_K).tolist(), "depth_scale": 0.1}}))
    single, per_image = cameras.read_camera_file(str(scene_camera))
    assert single is None and list(per_image) == [7] and per_image[7].depth_scale == 0.1
    np.testing.assert_array_equal(per_image[7].camera_matrix, OTHER_K)
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({"fx": 572.4114, "fy": 573.57043, "cx": 325.2611, "cy": 242.04899, "width": 640}))
    single, per_image = cameras.read_camera_file(str(camera))
    assert per_image == {}
    np.testing.assert_array_equal(single, LINEMOD_K)
    # The same reader takes a Linemod info.yml too.
    (tmp_path / "info.yml").write_text(INFO_YML)
    single, per_image = cameras.read_camera_file(str(tmp_path / "info.yml"))
    assert single is None and list(per_image) == [61, 3]


@pytest.mark.parametrize("content, match", [
    ({3: {"depth_scale": 1.0}}, r"info\.yml: image 3: missing field 'cam_K'"),
    ({3: "572.4"}, r"info\.yml: image 3: missing field 'cam_K'"),
    ({"three": {"cam_K": [1] * 9}}, r"info\.yml: image id 'three' is not an integer"),
    ({3: {"cam_K": [1, 0, 1, 0, 1, 1, 0, 0]}}, r"info\.yml: image 3: field 'cam_K' has 8 values, expected 9"),
    ({3: {"cam_K": [0, 0, 320, 0, 610, 240, 0, 0, 1]}}, r"info\.yml: image 3: 'cam_K' has non-positive focal length"),
    ({3: {"cam_K": ["a"] * 9}}, r"info\.yml: image 3: field 'cam_K' is not numeric"),
    ({3: {"cam_K": np.ravel(OTHER_K).tolist(), "depth_scale": "deep"}},
     r"info\.yml: image 3: field 'depth_scale' is not numeric \('deep'\)"),
    ({3: {"cam_K": np.ravel(OTHER_K).tolist()}, "03": {"cam_K": np.ravel(OTHER_K).tolist()}},
     r"info\.yml: image id 3 appears twice \(key '03'\)"),
    ([1, 2], r"info\.yml: expected a mapping of image id -> entry"),
])  # fmt: skip
def test_malformed_entries_name_the_file_image_and_field(content, match):
    with pytest.raises(DatasetError, match=match):
        cameras.parse_camera_entries(content, "data/01/info.yml")


@pytest.mark.parametrize("text, match", [
    ("{}", r"camera\.json: expected a mapping \(image id -> cam_K, or fx/fy/cx/cy\)"),
    ("[]", r"camera\.json: expected a mapping"),
    ('{"fx": "wide", "fy": 500, "cx": 320, "cy": 240}', r"camera\.json: camera: field 'fx' is not numeric \('wide'\)"),
    ('{"fx": 500, "fy": 0, "cx": 320, "cy": 240}',
     r"camera\.json: camera: focal lengths 'fx' and 'fy' must be positive, got fx=500\.0, fy=0\.0"),
    ('{"fx": 500', r"camera\.json: malformed JSON"),
])  # fmt: skip
def test_a_bad_camera_file_is_named(tmp_path, text, match):
    path = tmp_path / "camera.json"
    path.write_text(text)
    with pytest.raises(DatasetError, match=match):
        cameras.read_camera_file(str(path))


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"not found: .*info\.yml"):
        cameras.read_camera_entries(str(tmp_path / "info.yml"))
