"""generators/bop.py: ``min_visible_fraction`` drops barely visible training instances (visib_fract)."""
import json

import pytest

import generators
import synthesize
from generators.bop import DEFAULT_MIN_VISIBLE_FRACTION, BOPGenerator


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A tiny BOP dataset whose first training image has one instance marked 5% visible."""
    root = tmp_path_factory.mktemp("bop_reader") / "data"
    synthesize.synthesize(root, layout="bop", num_objects=2, num_images=3, seed=2, width=128, height=96,
                          train_fraction=0.67, min_depth=400.0, max_depth=600.0)  # fmt: skip
    info_path = root / "train" / "000000" / "scene_gt_info.json"
    info = json.loads(info_path.read_text())
    first = min(info, key=int)
    info[first][0]["visib_fract"] = 0.05
    info_path.write_text(json.dumps(info))
    return root, int(first)


def _instances(reader):
    return [len(reader.load_annotations(index)["labels"]) for index in range(reader.size())]


def test_default_drops_instances_below_ten_percent_in_training_only(dataset):
    root, _ = dataset
    assert DEFAULT_MIN_VISIBLE_FRACTION == 0.1
    training = BOPGenerator(str(root), train=True, split="train", input_size=64)
    assert _instances(training) == [1, 2]  # image 0 lost its 5% visible instance
    kept = BOPGenerator(str(root), train=True, split="train", input_size=64, min_visible_fraction=0.0)
    assert _instances(kept) == [2, 2]
    # train=False (the evaluation reader) keeps every instance by default.
    assert _instances(BOPGenerator(str(root), train=False, split="train", input_size=64)) == [2, 2]


def test_command_line_option_reaches_the_training_reader_only(dataset):
    import argparse

    root, _ = dataset
    parser = argparse.ArgumentParser()
    generators.add_dataset_subparsers(parser)
    args = parser.parse_args(["bop", str(root), "--train-split", "train", "--test-split", "train",
                              "--min-visible-fraction", "0.01"])  # fmt: skip
    assert _instances(generators.create_generator(args, train=True, input_size=64)) == [2, 2]
    args.min_visible_fraction = 0.06
    assert _instances(generators.create_generator(args, train=True, input_size=64)) == [1, 2]
    assert _instances(generators.create_generator(args, train=False, input_size=64)) == [2, 2]
    with pytest.raises(ValueError, match="min_visible_fraction"):
        BOPGenerator(str(root), train=True, split="train", input_size=64, min_visible_fraction=1.5)


def test_object_ids_option_selects_the_objects(lmo_sample):
    import argparse

    import generators

    parser = argparse.ArgumentParser()
    generators.add_dataset_subparsers(parser)
    args = parser.parse_args(["bop", str(lmo_sample / "bop"), "--object-ids", "5,1", "--test-split", "test"])
    reader = generators.create_generator(args, train=False, input_size=128)
    assert reader.object_ids == [1, 5] and reader.num_classes() == 2
    with pytest.raises(SystemExit):
        parser.parse_args(["bop", str(lmo_sample / "bop"), "--object-ids", "one"])


def test_annotated_poses_are_the_scene_gt_poses_of_the_kept_instances(dataset):
    """Generator.annotated_poses (the --pose-prior statistics) against scene_gt.json read here, with OpenCV."""
    import cv2
    import numpy as np

    root, first = dataset
    scene_gt = json.loads((root / "train" / "000000" / "scene_gt.json").read_text())
    poses = [(cv2.Rodrigues(np.reshape(entry["cam_R_m2c"], (3, 3)))[0].ravel(), entry["cam_t_m2c"])
             for image_id in sorted(scene_gt, key=int) for entry in scene_gt[image_id]]  # fmt: skip
    kept = BOPGenerator(str(root), train=True, split="train", input_size=64, min_visible_fraction=0.0)
    rotations, translations = kept.annotated_poses()
    np.testing.assert_allclose(rotations, [rotation for rotation, _ in poses], atol=1e-6)
    np.testing.assert_allclose(translations, [translation for _, translation in poses], atol=1e-6)
    # The default reader drops the 5% visible instance (the first of the first image), and so do its poses.
    assert first == min(int(image_id) for image_id in scene_gt)
    rotations, translations = BOPGenerator(str(root), train=True, split="train", input_size=64).annotated_poses()
    np.testing.assert_allclose(translations, [translation for _, translation in poses[1:]], atol=1e-6)
    assert rotations.shape == (3, 3)
