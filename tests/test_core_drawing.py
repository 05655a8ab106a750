"""core/drawing.py: drawn cuboids where cv2.projectPoints puts the corners, and which poses are drawn."""
import cv2
import numpy as np
import pytest
import yaml

from core import drawing
from core.geometry import LINEMOD_CAMERA_MATRIX, cuboid_corners
from runtime.catalog import ObjectCatalog
from runtime.records import detection_record

OBJECT_IDS = [1, 5, 6, 8, 9, 10, 11, 12]
CUBE = cuboid_corners({"min_x": -50, "min_y": -50, "min_z": -50, "size_x": 100, "size_y": 100, "size_z": 100})


def _linemod_dir(root):
    return root / "linemod_preprocessed" / "data" / "02"


def _ground_truth(lmo_sample, image_id):
    data = _linemod_dir(lmo_sample)
    entries = yaml.safe_load((data / "gt.yml").read_text())[image_id]
    K = np.asarray(yaml.safe_load((data / "info.yml").read_text())[image_id]["cam_K"], np.float64).reshape(3, 3)
    return entries, K


def test_drawn_cuboid_matches_cv2_project_points(lmo_sample):
    """The ground-truth poses given as predictions draw their cuboid corners where
    cv2.projectPoints puts them; corners of a displaced pose stay undrawn."""
    entries, K = _ground_truth(lmo_sample, 3)
    catalog = ObjectCatalog.from_models_info(
        str(lmo_sample / "linemod_preprocessed" / "models" / "models_info.yml"))
    labels = [OBJECT_IDS.index(e["obj_id"]) for e in entries]
    rotations = []
    for entry in entries:
        # Orthonormalise (LM-O matrices are off by up to 1e-2) so both sides see the same rotation.
        left, _, right = np.linalg.svd(np.asarray(entry["cam_R_m2c"], np.float64).reshape(3, 3))
        rotations.append(cv2.Rodrigues(left @ right)[0].ravel())
    detections = {
        "boxes": np.zeros((len(entries), 4)), "scores": np.ones(len(entries)), "labels": np.asarray(labels),
        "rotations": np.asarray(rotations), "translations": np.asarray([e["cam_t_m2c"] for e in entries], np.float64),
    }  # fmt: skip
    info = yaml.safe_load((lmo_sample / "linemod_preprocessed" / "models" / "models_info.yml").read_text())
    checked = 0
    for index, (entry, rotation) in enumerate(zip(entries, rotations)):
        # One object per canvas: another object's caption (on a black box) may cover a corner.
        single = {name: value[index : index + 1] for name, value in detections.items()}
        record = detection_record("gt", single, catalog, K)
        canvas = drawing.annotate(np.zeros((480, 640, 3), np.uint8), record, catalog)
        corners = cuboid_corners(info[entry["obj_id"]])
        translation = np.asarray(entry["cam_t_m2c"], np.float64)
        projected, _ = cv2.projectPoints(corners, rotation, translation, K, None)
        for x, y in projected.reshape(-1, 2):
            if 1 <= x < 639 and 1 <= y < 479:
                row, column = int(np.rint(y)), int(np.rint(x))
                assert canvas[row - 1 : row + 2, column - 1 : column + 2].any(), (entry["obj_id"], x, y)
                checked += 1
        # A negative control: the corners of the pose 40 cm further away mostly fall on undrawn
        # pixels (a few may land on this object's own lines).
        displaced, _ = cv2.projectPoints(corners, rotation, translation + [0.0, 0.0, 400.0], K, None)
        inside = [(x, y) for x, y in displaced.reshape(-1, 2) if 0 <= x < 640 and 0 <= y < 480]
        misses = sum(not canvas[int(np.rint(y)), int(np.rint(x))].any() for x, y in inside)
        assert misses >= 0.5 * len(inside), entry["obj_id"]
    assert checked >= 40


@pytest.mark.parametrize("rotation, translation, drawable", [
    (np.zeros(3), [0.0, 0.0, 1000.0], True),
    (np.eye(3), [0.0, 0.0, 1000.0], True),  # a matrix as well as an axis-angle vector
    (np.zeros(3), [0.0, 0.0, -1000.0], False),  # behind the camera
    (np.zeros(3), [0.0, 0.0, 0.0], False),
    (np.array([np.nan, 0.0, 0.0]), [0.0, 0.0, 1000.0], False),
    (np.zeros(3), [1e9, 0.0, 1000.0], False),  # projects ~5.7e8 px off: beyond OpenCV's drawing
])  # fmt: skip
def test_only_drawable_poses_are_drawn(rotation, translation, drawable):
    assert drawing.is_drawable(CUBE, rotation, translation, LINEMOD_CAMERA_MATRIX) is drawable


def test_a_pose_that_cannot_be_drawn_falls_back_to_its_box():
    catalog = ObjectCatalog(["cube"], [1], [False], [CUBE], [173.2])
    detections = {"boxes": np.array([[100.0, 120.0, 200.0, 220.0]]), "scores": np.array([0.9]), "labels": np.array([0]),
                  "rotations": np.zeros((1, 3)), "translations": np.array([[0.0, 0.0, -500.0]])}  # fmt: skip
    canvas = drawing.annotate(np.zeros((480, 640, 3), np.uint8), detection_record("x", detections, catalog,
                                                                                  LINEMOD_CAMERA_MATRIX), catalog)
    expected = drawing.draw_box(np.zeros((480, 640, 3), np.uint8), detections["boxes"][0], drawing.label_color(0),
                                "cube 0.90")  # fmt: skip
    np.testing.assert_array_equal(canvas, expected)
    assert canvas[165:175, 198:203].any() and not canvas[300:, :].any()


def test_label_colours_differ_between_neighbouring_classes():
    colors = [drawing.label_color(label) for label in range(8)]
    assert len(set(colors)) == 8 and all(max(color) == 255 for color in colors)
