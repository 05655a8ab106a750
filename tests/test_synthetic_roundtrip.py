"""A dataset from synthesize.py in each layout reads back through the matching reader with the
annotations that were written (poses, boxes from the masks, classes, symmetry, cameras)."""

import cv2
import numpy as np
import pytest

import synthesize
from generators.bop import BOPGenerator
from generators.linemod import LinemodGenerator
from generators.occlusion import OcclusionGenerator

WIDTH, HEIGHT = 160, 120
NUM_IMAGES = 3
READER_OPTIONS = {"input_size": 128, "six_dof_augmentation": False, "color_augmentation": False, "shuffle": False}


def _synthesize(root, layout, **extra):
    """Writes a dataset and returns its objects and the Scene of every image."""
    synthesizer = synthesize.Synthesizer(
        root, layout=layout, num_objects=3, num_images=NUM_IMAGES, seed=11, width=WIDTH, height=HEIGHT,
        train_fraction=0.34, **extra,
    )  # fmt: skip
    scenes = [synthesizer.add_image(image_id) for image_id in range(NUM_IMAGES)]
    synthesizer.finish()
    return synthesizer.objects, scenes


def _exclusive_boxes(boxes_xywh):
    """[x, y, w = x_max - x_min, h] -> x1, y1, x2, y2 with x2, y2 exclusive (the readers' boxes)."""
    boxes = np.asarray(boxes_xywh, dtype=np.float64)
    return np.stack([boxes[:, 0], boxes[:, 1], boxes[:, 0] + boxes[:, 2] + 1, boxes[:, 1] + boxes[:, 3] + 1], -1)


def _check_image(generator, index, scene, rows, expected_boxes, rgb_path):
    annotations = generator.load_annotations(index)
    object_ids = [generator.label_to_object_id(label) for label in annotations["labels"]]
    assert object_ids == [scene.object_ids[row] for row in rows]
    rotations = np.stack([cv2.Rodrigues(vector)[0] for vector in annotations["rotations"]])
    np.testing.assert_allclose(rotations, scene.rotations[rows], atol=1e-6)
    np.testing.assert_allclose(annotations["translations"], scene.translations[rows], atol=1e-6)
    np.testing.assert_array_equal(annotations["bboxes"], expected_boxes[rows])
    np.testing.assert_allclose(generator.load_camera_matrix(index), synthesize.camera_matrix_for(WIDTH, HEIGHT))
    image = generator.load_image(index)
    np.testing.assert_array_equal(image, cv2.cvtColor(cv2.imread(str(rgb_path)), cv2.COLOR_BGR2RGB))


def _check_objects(generator, objects):
    by_id = {obj.object_id: obj for obj in objects}
    for label, object_id in enumerate(generator.object_ids):
        obj = by_id[object_id]
        assert generator.label_to_name(label) == obj.name
        assert generator.is_symmetric(label) == obj.symmetric
        assert generator.diameters[label] == pytest.approx(obj.diameter, abs=1e-6)
        # Sampled model points are mesh vertices (float32 in the PLY).
        points = generator.model_points[label].astype(np.float64)
        distances = np.linalg.norm(points[:, None] - obj.mesh.points[None], axis=-1).min(1)
        assert distances.max() < 1e-3


@pytest.mark.parametrize("train", [True, False])
def test_linemod_layout_reads_back(tmp_path, train):
    objects, scenes = _synthesize(tmp_path, "linemod")
    for row, obj in enumerate(objects):
        generator = LinemodGenerator(tmp_path, object_id=obj.object_id, train=train, **READER_OPTIONS)
        split = [scene for scene in scenes if scene.train == train]
        assert generator.size() == len(split) and generator.num_classes() == 1
        _check_objects(generator, [obj])
        for index, scene in enumerate(split):
            rgb = tmp_path / "data" / f"{obj.object_id:02d}" / "rgb" / f"{scene.image_id:04d}.png"
            _check_image(generator, index, scene, [row], _exclusive_boxes(scene.boxes), rgb)


@pytest.mark.parametrize("train", [True, False])
def test_occlusion_layout_reads_back(tmp_path, train):
    objects, scenes = _synthesize(tmp_path, "occlusion")
    generator = OcclusionGenerator(tmp_path, train=train, **READER_OPTIONS)
    split = [scene for scene in scenes if scene.train == train]
    assert generator.size() == len(split) and generator.num_classes() == len(objects)
    _check_objects(generator, objects)
    for index, scene in enumerate(split):
        rgb = tmp_path / "data" / "02" / "rgb" / f"{scene.image_id:04d}.png"
        # merged_masks hold the visible parts, so the reader's boxes are the visible boxes.
        _check_image(generator, index, scene, list(range(len(objects))), _exclusive_boxes(scene.visible_boxes), rgb)


@pytest.mark.parametrize("train", [True, False])
def test_bop_layout_with_two_instances_per_object_reads_back(tmp_path, train):
    objects, scenes = _synthesize(tmp_path, "bop", instances_per_object=2)
    generator = BOPGenerator(tmp_path, train=train, **READER_OPTIONS)
    split = [scene for scene in scenes if scene.train == train]
    assert generator.size() == len(split) and generator.num_classes() == len(objects)
    _check_objects(generator, objects)
    for index, scene in enumerate(split):
        rgb = tmp_path / ("train" if train else "test") / "000000" / "rgb" / f"{scene.image_id:06d}.png"
        rows = list(range(len(scene.object_ids)))
        _check_image(generator, index, scene, rows, _exclusive_boxes(scene.boxes), rgb)
        annotations = generator.load_annotations(index)
        masks = generator.load_mask(index)
        assert masks.shape == (HEIGHT, WIDTH, len(rows))
        # Same object twice: separate rows, separate masks, separate boxes.
        for object_id in set(scene.object_ids):
            first, second = [row for row in rows if scene.object_ids[row] == object_id]
            assert not np.array_equal(masks[..., first], masks[..., second])
            assert not np.array_equal(annotations["bboxes"][first], annotations["bboxes"][second])
