"""Dataset readers and the base generator, on the real LM-O sample and on synthesize.py output.

The pose check is independent of the readers' own code paths: model vertices are projected with
cv2.projectPoints and compared with the mask read by OpenCV from disk.
"""
import functools
import json
import os
import shutil

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial import cKDTree

import synthesize
from generators.bop import BOPGenerator
from generators.common import Generator, camera_parameters_vector, preprocess_image
from generators.files import DatasetError
from generators.linemod import LinemodGenerator
from generators.object_models import load_ply
from generators.occlusion import OcclusionGenerator

LMO_OBJECT_IDS = (1, 5, 6, 8, 9, 10, 11, 12)
INPUT_SIZE = 256
# Acceptance thresholds (issue 3): share of in-frame model points within 1 px of the mask.
REAL_MIN_INSIDE = 0.90
SYNTHETIC_MIN_INSIDE = 0.95
BOX_TOLERANCE_PX = 3.0


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """Tiny synthetic datasets in all three layouts (BOP with two instances per object)."""
    root = tmp_path_factory.mktemp("synthetic")
    for layout in synthesize.LAYOUTS:
        synthesize.synthesize(root / layout, layout=layout, num_objects=3, num_images=6, seed=1, train_fraction=0.5,
                              instances_per_object=2 if layout == "bop" else 1)
    return root


@functools.cache
def _vertices(model_path):
    return load_ply(model_path)["points"]


def _projection(vertices, rotation_vector, translation, camera_matrix):
    points, _ = cv2.projectPoints(vertices, np.asarray(rotation_vector, np.float64),
                                  np.asarray(translation, np.float64), camera_matrix, None)
    return points.reshape(-1, 2)


def _inside_fraction(points, mask):
    """Share of the in-frame points that land within 1 px of the mask."""
    dilated = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    pixels = np.round(points).astype(int)
    height, width = mask.shape
    in_frame = (pixels[:, 0] >= 0) & (pixels[:, 0] < width) & (pixels[:, 1] >= 0) & (pixels[:, 1] < height)
    return dilated[pixels[in_frame, 1], pixels[in_frame, 0]].mean()


def _projected_box(points, shape):
    """Box of the projected vertices that fall inside the frame (objects cut by the border)."""
    height, width = shape
    in_frame = points[(points[:, 0] >= 0) & (points[:, 0] < width) & (points[:, 1] >= 0) & (points[:, 1] < height)]
    x1, y1 = np.floor(in_frame.min(axis=0))
    x2, y2 = np.floor(in_frame.max(axis=0)) + 1
    return np.array([x1, y1, x2, y2])


def _check_poses(generator, object_mask, model_path, min_inside, check_box=True):
    """Projects every annotated object and compares with its mask; returns per-object minima."""
    worst = {}
    for image_index in range(generator.size()):
        annotations = generator.load_annotations(image_index)
        mask = generator.load_mask(image_index)
        camera_matrix = generator.load_camera_matrix(image_index)
        for k, label in enumerate(annotations["labels"]):
            object_id = generator.label_to_object_id(label)
            points = _projection(_vertices(str(model_path(object_id))), annotations["rotations"][k],
                                 annotations["translations"][k], camera_matrix)
            region = object_mask(mask, annotations, k)
            fraction = _inside_fraction(points, region)
            worst[object_id] = min(worst.get(object_id, 1.0), fraction)
            if check_box:
                box_error = np.abs(_projected_box(points, region.shape) - annotations["bboxes"][k]).max()
                assert box_error <= BOX_TOLERANCE_PX, (generator.image_path(image_index), object_id, box_error)
    for object_id, fraction in worst.items():
        assert fraction >= min_inside, f"object {object_id}: only {fraction:.3f} of the model inside its mask"
    return worst


def _linemod_mask(mask, annotations, k):
    return mask == annotations["mask_values"][k]


def _instance_mask(mask, annotations, k):
    return mask[..., annotations["mask_values"][k]] > 0


def _any_object(mask, annotations, k):
    # Merged masks are visible masks: occluded parts of an object lie on its occluders' pixels.
    return mask > 0


# --- Real data ---------------------------------------------------------------------------------


@pytest.mark.parametrize("object_id", LMO_OBJECT_IDS)
def test_real_linemod_poses_fall_on_masks(lmo_sample, object_id):
    root = lmo_sample / "linemod_preprocessed"
    generator = LinemodGenerator(root, object_id, train=False, input_size=INPUT_SIZE)
    listed = (root / "data" / f"{object_id:02d}" / "test.txt").read_text().split()
    assert generator.size() == len(listed) and generator.object_ids == [object_id]
    worst = _check_poses(generator, _linemod_mask, lambda i: root / "models" / f"obj_{i:02d}.ply", REAL_MIN_INSIDE)
    assert set(worst) == {object_id}


def test_real_occlusion_poses_fall_on_masks(lmo_sample):
    root = lmo_sample / "linemod_preprocessed"
    generator = OcclusionGenerator(root, train=False, input_size=INPUT_SIZE)
    assert generator.class_names == ["ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher"]
    assert {generator.label_to_object_id(label) for label in generator.symmetric_labels} == {10, 11}
    worst = _check_poses(generator, _any_object, lambda i: root / "models" / f"obj_{i:02d}.ply", REAL_MIN_INSIDE,
                         check_box=False)
    assert set(worst) == set(LMO_OBJECT_IDS)
    # Every box lies inside the object's own merged-mask region (visible part).
    annotations = generator.load_annotations(0)
    mask = generator.load_mask(0)
    for k, (x1, y1, x2, y2) in enumerate(annotations["bboxes"].astype(int)):
        region = mask == annotations["mask_values"][k]
        ys, xs = np.nonzero(region)
        assert (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1) == (x1, y1, x2, y2)


def test_real_bop_poses_fall_on_masks(lmo_sample):
    root = lmo_sample / "bop"
    generator = BOPGenerator(root, train=False, split="test", input_size=INPUT_SIZE)
    assert generator.object_ids == list(LMO_OBJECT_IDS)
    assert {generator.label_to_object_id(label) for label in generator.symmetric_labels} == {10, 11}
    worst = _check_poses(generator, _instance_mask, lambda i: root / "models" / f"obj_{i:06d}.ply", REAL_MIN_INSIDE)
    assert set(worst) == set(LMO_OBJECT_IDS)


def test_real_readers_agree(lmo_sample):
    """The same LM-O image through the Occlusion and BOP readers: same poses and cameras."""
    occlusion = OcclusionGenerator(lmo_sample / "linemod_preprocessed", train=False, input_size=INPUT_SIZE)
    bop = BOPGenerator(lmo_sample / "bop", train=False, input_size=INPUT_SIZE)
    for key in ("labels", "translations"):
        np.testing.assert_allclose(occlusion.load_annotations(3)[key], bop.load_annotations(3)[key], atol=1e-6)
    np.testing.assert_allclose(occlusion.load_camera_matrix(3), bop.load_camera_matrix(3))
    np.testing.assert_array_equal(occlusion.load_image(3), bop.load_image(3))


def test_bop_without_train_split_names_existing_folders(lmo_sample):
    with pytest.raises(FileNotFoundError, match=r"train.*existing folders: \['test'\]"):
        BOPGenerator(lmo_sample / "bop", train=True, input_size=INPUT_SIZE)


def test_model_points_and_diameters_for_the_loss(lmo_sample):
    generator = OcclusionGenerator(lmo_sample / "linemod_preprocessed", train=False, input_size=INPUT_SIZE)
    assert generator.model_points_array().shape == (8, 500, 3)
    info = yaml.safe_load((lmo_sample / "linemod_preprocessed" / "models" / "models_info.yml").read_text())
    for label, object_id in enumerate(generator.object_ids):
        assert generator.diameters[label] == pytest.approx(info[object_id]["diameter"])
        vertices = _vertices(str(lmo_sample / "linemod_preprocessed" / "models" / f"obj_{object_id:02d}.ply"))
        # Each sampled point is a model vertex.
        distances, _ = cKDTree(vertices).query(generator.model_points[label])
        assert distances.max() < 1e-3


# --- Synthetic data ----------------------------------------------------------------------------


@pytest.mark.parametrize("train", [True, False])
def test_synthetic_linemod_read_back(synthetic, train):
    root = synthetic / "linemod"
    for object_id in (1, 5, 6):
        generator = LinemodGenerator(root, object_id, train=train, input_size=INPUT_SIZE)
        split_file = root / "data" / f"{object_id:02d}" / ("train.txt" if train else "test.txt")
        assert generator.size() == len(split_file.read_text().split())
        _check_poses(generator, _linemod_mask, lambda i: root / "models" / f"obj_{i:02d}.ply", SYNTHETIC_MIN_INSIDE)
    catalog = json.loads((root / "models" / "objects.json").read_text())
    assert LinemodGenerator(root, 5, input_size=INPUT_SIZE).is_symmetric(0) == catalog["5"]["symmetric"]
    assert generator.class_names == [catalog["6"]["name"]]


def test_synthetic_occlusion_read_back(synthetic):
    root = synthetic / "occlusion"
    generator = OcclusionGenerator(root, train=True, input_size=INPUT_SIZE)
    catalog = json.loads((root / "models" / "objects.json").read_text())
    assert generator.class_names == [catalog[str(i)]["name"] for i in (1, 5, 6)]
    _check_poses(generator, _any_object, lambda i: root / "models" / f"obj_{i:02d}.ply", SYNTHETIC_MIN_INSIDE,
                 check_box=False)


def test_synthetic_bop_keeps_instances_apart(synthetic):
    root = synthetic / "bop"
    for train in (True, False):
        generator = BOPGenerator(root, train=train, input_size=INPUT_SIZE)
        _check_poses(generator, _instance_mask, lambda i: root / "models" / f"obj_{i:06d}.ply", SYNTHETIC_MIN_INSIDE)
    annotations = generator.load_annotations(0)
    labels, counts = np.unique(annotations["labels"], return_counts=True)
    assert np.all(counts == 2), "two instances of every object are two rows"
    for label in labels:
        rows = np.nonzero(annotations["labels"] == label)[0]
        assert not np.allclose(annotations["translations"][rows[0]], annotations["translations"][rows[1]])
    targets = generator.load_sample(0)["targets"]
    positive = targets["transformation"][targets["transformation"][:, -1] == 1]
    assert len(np.unique(positive[:, 3:6].round(3), axis=0)) == len(annotations["labels"])


# --- Preprocessing, batching, determinism ---------------------------------------------------------


def test_preprocess_image_resizes_longer_side_and_pads():
    image = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    network_image, scale = preprocess_image(image, 256)
    assert scale == pytest.approx(0.4) and network_image.shape == (256, 256, 3) and network_image.dtype == np.float32
    np.testing.assert_allclose(network_image[:192], cv2.resize(image, (256, 192), interpolation=cv2.INTER_LINEAR))
    # The mean pixel: what the original's zero padding after normalisation is in pixels.
    np.testing.assert_allclose(network_image[192:], np.broadcast_to([123.675, 116.28, 103.53], (64, 256, 3)), atol=1e-4)
    K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
    np.testing.assert_allclose(camera_parameters_vector(K, 0.4, 1000.0),
                               [572.4114, 573.57043, 325.2611, 242.04899, 1000.0, 0.4], rtol=1e-6)


def test_box_targets_encode_the_inclusive_mask_box(lmo_sample):
    """The annotation boxes are exclusive (x2 one past the last pixel); the targets, as the
    original's, encode the mask's inclusive box [min col, min row, max col, max row] · image_scale."""
    from core import anchors as anchor_lib

    generator = LinemodGenerator(lmo_sample / "linemod_preprocessed", 8, train=True, input_size=256,
                                 six_dof_augmentation=False, color_augmentation=False)  # fmt: skip
    sample = generator.load_sample(0)
    rows, columns = np.nonzero(generator.load_mask(0))
    inclusive = np.array([columns.min(), rows.min(), columns.max(), rows.max()], float)
    np.testing.assert_array_equal(sample["annotations"]["bboxes"][0], inclusive + [0, 0, 1, 1])
    regression = sample["targets"]["regression"]
    positive = regression[:, -1] == anchor_lib.STATE_POSITIVE
    assert positive.sum() > 0
    decoded = anchor_lib.decode_box_deltas(generator.anchors[positive], regression[positive, :4])
    np.testing.assert_allclose(decoded, np.broadcast_to(inclusive * sample["image_scale"], decoded.shape), atol=1e-4)


def test_phi_chooses_input_size_from_model_table(lmo_sample):
    import model

    generator = LinemodGenerator(lmo_sample / "linemod_preprocessed", 1, train=False, phi=1)
    assert generator.input_size == model.PHI_PARAMETERS[1].input_size == 640
    assert generator.anchors.shape == (76725, 4)


def test_batches_and_targets(synthetic):
    generator = OcclusionGenerator(synthetic / "occlusion", train=True, batch_size=2, input_size=INPUT_SIZE, seed=3,
                                   workers=2, max_queue_size=4)
    assert isinstance(generator, Generator) and generator.workers == 2 and generator.max_queue_size == 4
    assert len(generator) == int(np.ceil(generator.size() / 2))
    inputs, targets = generator[0]
    num_anchors = 12276
    assert inputs["image"].shape == (2, INPUT_SIZE, INPUT_SIZE, 3)
    assert inputs["camera_parameters"].shape == (2, 6)
    assert targets["classification"].shape == (2, num_anchors, 4)
    assert targets["regression"].shape == (2, num_anchors, 5)
    assert targets["transformation"].shape == (2, num_anchors, 11)
    index = int(generator.image_order()[0])
    np.testing.assert_allclose(inputs["camera_parameters"][0, :4],
                               generator.load_camera_matrix(index)[[0, 1, 0, 1], [0, 1, 2, 2]], rtol=1e-6)


def test_deterministic_under_seed_and_reshuffled_per_epoch(synthetic):
    def make(seed):
        return OcclusionGenerator(synthetic / "occlusion", train=True, batch_size=1, input_size=INPUT_SIZE, seed=seed)

    first, second = make(7), make(7)
    for key in ("image", "camera_parameters"):
        np.testing.assert_array_equal(first[0][0][key], second[0][0][key])
    np.testing.assert_array_equal(first[1][1]["transformation"], second[1][1]["transformation"])
    index = int(first.image_order()[0])
    assert not np.array_equal(first.load_sample(index)["image"], make(8).load_sample(index)["image"])
    orders = []
    for _ in range(4):
        orders.append(first.image_order().tolist())
        first.on_epoch_end()
    assert sorted(orders[0]) == list(range(first.size()))
    assert len({tuple(order) for order in orders}) > 1
    # A sample's augmentation depends only on (seed, epoch, index), not on what ran before.
    sample = first.load_sample(index)
    second.epoch = first.epoch
    np.testing.assert_array_equal(second.load_sample(index)["image"], sample["image"])


def test_augmentation_defaults_follow_split(synthetic):
    train = OcclusionGenerator(synthetic / "occlusion", train=True, input_size=INPUT_SIZE)
    test = OcclusionGenerator(synthetic / "occlusion", train=False, input_size=INPUT_SIZE)
    assert train.six_dof_augmentation and train.color_augmentation and train.shuffle
    assert not (test.six_dof_augmentation or test.color_augmentation or test.shuffle)
    angles, scales = [], []
    for epoch in range(10):
        train.epoch = epoch
        augmentation = train.load_sample(0, color_augmentation=False)["augmentation"]
        if augmentation:
            angles.append(augmentation["angle"])
            scales.append(augmentation["scale"])
    assert len(angles) >= 5 and all(0 <= a < 360 for a in angles) and all(0.7 <= s <= 1.3 for s in scales)
    assert np.ptp(angles) > 30


# --- Bad input ---------------------------------------------------------------------------------


@pytest.fixture()
def linemod_copy(synthetic, tmp_path):
    root = tmp_path / "linemod"
    shutil.copytree(synthetic / "linemod", root)
    return root


def _first_train_id(folder):
    return int((folder / "train.txt").read_text().split()[0])


def test_unknown_object_id_lists_available(linemod_copy):
    with pytest.raises(DatasetError, match=r"unknown object id 4.*available object ids: \[1, 5, 6\]"):
        LinemodGenerator(linemod_copy, 4, input_size=INPUT_SIZE)


@pytest.mark.parametrize("subfolder", ["rgb", "mask"])
def test_missing_listed_file_is_named(linemod_copy, subfolder):
    folder = linemod_copy / "data" / "01"
    path = folder / subfolder / f"{_first_train_id(folder):04d}.png"
    os.remove(path)
    with pytest.raises(FileNotFoundError, match=str(path)):
        LinemodGenerator(linemod_copy, 1, input_size=INPUT_SIZE)


def test_train_id_missing_on_disk(linemod_copy):
    folder = linemod_copy / "data" / "01"
    with open(folder / "train.txt", "a") as file:
        file.write("9999\n")
    with pytest.raises(FileNotFoundError, match=r"9999\.png.*listed in .*train\.txt"):
        LinemodGenerator(linemod_copy, 1, input_size=INPUT_SIZE)


def _edit_gt(folder, edit):
    gt = yaml.safe_load((folder / "gt.yml").read_text())
    edit(gt[_first_train_id(folder)][0])
    (folder / "gt.yml").write_text(yaml.safe_dump(gt))


def test_gt_without_translation(linemod_copy):
    folder = linemod_copy / "data" / "01"
    _edit_gt(folder, lambda entry: entry.pop("cam_t_m2c"))
    with pytest.raises(DatasetError, match=r"gt\.yml: image \d+, object 1: missing field 'cam_t_m2c'"):
        LinemodGenerator(linemod_copy, 1, input_size=INPUT_SIZE)


def test_nan_in_pose(linemod_copy):
    folder = linemod_copy / "data" / "01"
    _edit_gt(folder, lambda entry: entry["cam_R_m2c"].__setitem__(4, float("nan")))
    with pytest.raises(DatasetError, match=r"gt\.yml.*'cam_R_m2c' contains NaN"):
        LinemodGenerator(linemod_copy, 1, input_size=INPUT_SIZE)


def test_malformed_yaml(linemod_copy):
    (linemod_copy / "data" / "01" / "info.yml").write_text("0: {cam_K: [1, 2\n")
    with pytest.raises(DatasetError, match=r"info\.yml: malformed YAML"):
        LinemodGenerator(linemod_copy, 1, input_size=INPUT_SIZE)


def test_obj_id_that_is_not_an_integer_is_named(linemod_copy):
    folder = linemod_copy / "data" / "01"
    _edit_gt(folder, lambda entry: entry.__setitem__("obj_id", "one"))
    with pytest.raises(DatasetError, match=rf"gt\.yml: image {_first_train_id(folder)}, entry 0: field 'obj_id' is not "
                                           r"an integer \('one'\)"):  # fmt: skip
        LinemodGenerator(linemod_copy, 1, input_size=INPUT_SIZE)


def test_info_yml_camera_errors_name_the_file_and_image(linemod_copy):
    folder = linemod_copy / "data" / "01"
    info = yaml.safe_load((folder / "info.yml").read_text())
    listed = _first_train_id(folder)
    # A broken entry is an error even for an image the split does not list: the file is read whole.
    (folder / "info.yml").write_text(yaml.safe_dump({**info, 9999: {"cam_K": [572.4, 0, 325.3]}}))
    with pytest.raises(DatasetError, match=r"info\.yml: image 9999: field 'cam_K' has 3 values, expected 9"):
        LinemodGenerator(linemod_copy, 1, input_size=INPUT_SIZE)
    del info[listed]
    (folder / "info.yml").write_text(yaml.safe_dump(info))
    with pytest.raises(DatasetError, match=rf"info\.yml: no entry for image id {listed}$"):
        LinemodGenerator(linemod_copy, 1, input_size=INPUT_SIZE)


def test_mask_size_differs(linemod_copy):
    folder = linemod_copy / "data" / "01"
    path = folder / "mask" / f"{_first_train_id(folder):04d}.png"
    cv2.imwrite(str(path), np.zeros((100, 120), np.uint8))
    generator = LinemodGenerator(linemod_copy, 1, input_size=INPUT_SIZE, shuffle=False)
    with pytest.raises(DatasetError, match=rf"{path}: mask size 120x100 differs from image size 640x480"):
        generator[0]


def test_empty_mask_in_training_split(linemod_copy):
    folder = linemod_copy / "data" / "01"
    path = folder / "mask" / f"{_first_train_id(folder):04d}.png"
    cv2.imwrite(str(path), np.zeros((480, 640), np.uint8))
    generator = LinemodGenerator(linemod_copy, 1, input_size=INPUT_SIZE, shuffle=False)
    with pytest.raises(DatasetError, match=rf"{path}: empty mask for object 1 in the training split"):
        generator.load_annotations(0)


def test_bop_malformed_json_and_missing_mask(synthetic, tmp_path):
    root = tmp_path / "bop"
    shutil.copytree(synthetic / "bop", root)
    scene = root / "train" / "000000"
    masks = sorted((scene / "mask").iterdir())
    os.remove(masks[0])
    with pytest.raises(FileNotFoundError, match=str(masks[0])):
        BOPGenerator(root, input_size=INPUT_SIZE)
    (scene / "scene_gt.json").write_text('{"0": [')
    with pytest.raises(DatasetError, match=r"scene_gt\.json: malformed JSON"):
        BOPGenerator(root, input_size=INPUT_SIZE)


def test_bop_obj_id_that_is_not_an_integer_is_named(synthetic, tmp_path):
    root = tmp_path / "bop"
    shutil.copytree(synthetic / "bop", root)
    gt_path = root / "train" / "000000" / "scene_gt.json"
    scene_gt = json.loads(gt_path.read_text())
    image = sorted(scene_gt, key=int)[0]
    scene_gt[image][0]["obj_id"] = "one"
    gt_path.write_text(json.dumps(scene_gt))
    with pytest.raises(DatasetError, match=rf"scene_gt\.json: image {int(image)}, instance 0: field 'obj_id' is not an "
                                           r"integer \('one'\)"):  # fmt: skip
        BOPGenerator(root, input_size=INPUT_SIZE)


def _hide_object(path, mask_value):
    """Erases one object from an image's merged mask: fully occluded, as LM-O has them."""
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert (mask == mask_value).any()
    mask[mask == mask_value] = 0
    cv2.imwrite(str(path), mask)


def test_occlusion_uses_only_valid_poses(synthetic, tmp_path):
    root = tmp_path / "occlusion"
    shutil.copytree(synthetic / "occlusion", root)
    folder = root / "data" / "02"
    generator = OcclusionGenerator(root, train=True, input_size=INPUT_SIZE)
    assert generator.excluded_poses == 0
    image_id = generator.image_ids[0]
    object_id = generator.label_to_object_id(int(generator.load_annotations(0)["labels"][0]))
    name = generator.class_names[generator.object_id_to_label(object_id)]
    _hide_object(generator.mask_path(0), generator.mask_values_by_id[object_id])
    # Still listed as valid: the clear error stays.
    with pytest.raises(DatasetError, match=f"empty mask for object {object_id} in the training split"):
        OcclusionGenerator(root, train=True, input_size=INPUT_SIZE).load_annotations(0)
    listed = [path for path in (folder / "valid_poses" / name).glob("*.txt")
              if int(path.read_text().split()[-1]) == int(image_id)]  # fmt: skip
    assert len(listed) == 1
    listed[0].unlink()
    generator = OcclusionGenerator(root, train=True, input_size=INPUT_SIZE)
    assert generator.excluded_poses == 1
    labels = generator.load_annotations(0)["labels"]
    assert generator.object_id_to_label(object_id) not in labels.tolist()
    shutil.rmtree(folder / "valid_poses" / name)
    with pytest.raises(DatasetError, match=f"valid_poses/{name}: missing"):
        OcclusionGenerator(root, train=True, input_size=INPUT_SIZE)


def test_real_occlusion_training_split_reads_with_valid_poses(lmo_sample):
    generator = OcclusionGenerator(lmo_sample / "linemod_preprocessed", train=True, input_size=INPUT_SIZE)
    for index in range(generator.size()):
        annotations = generator.load_annotations(index)
        assert len(annotations["labels"]) == len(annotations["bboxes"])
