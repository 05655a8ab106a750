"""training.coverage: the anchor-coverage report, against hand-worked numbers and through real generators."""
import argparse
import io

import numpy as np
import pytest

import synthesize
from core import anchors as anchor_lib
from generators import common
from training import coverage

# ----------------------------------------------------------------------------------- one image, by hand


def test_a_box_on_a_p4_anchor_is_matched_and_a_12px_box_gets_only_the_fallback():
    anchors, _ = anchor_lib.anchors_for_shape((128, 128))
    # P4 (stride 16, base 64): a location at (72, 72), whose square scale-1 anchor is [40, 40, 104, 104].
    on_p4 = [40.0, 40.0, 104.0, 104.0]
    # 12 x 12 pixels (inclusive). Its best anchor is P3's 32-px square at (12, 12), [-4, -4, 28, 28]:
    # 33 x 33 inclusive pixels that hold the whole box, IoU = 144 / 1089.
    tiny = [10.0, 10.0, 21.0, 21.0]
    instances = coverage.image_instances(np.array([on_p4, tiny]), anchors)
    assert instances["best_iou"][0] == pytest.approx(1.0)
    assert instances["best_iou"][1] == pytest.approx(144 / 1089)
    np.testing.assert_allclose(instances["sizes"], [65.0, 12.0])
    assert instances["positives"][1] == 1  # the fallback anchor, nothing at IoU >= 0.5
    # The 9 anchors of that P4 location, centred on the box: overlap min(65, w + 1) x min(65, h + 1) for an
    # anchor of w = 64 s / sqrt(r), h = 64 s sqrt(r). IoU >= 0.5 for both scales 1 and 2^(1/3) (1.0, 0.55,
    # 0.55, 0.63, 0.53, 0.53), not for 2^(2/3) (0.40).
    expected = []
    for scale in (1.0, 2 ** (1 / 3), 2 ** (2 / 3)):
        for ratio in (1.0, 0.5, 2.0):
            width, height = 64 * scale / ratio**0.5 + 1, 64 * scale * ratio**0.5 + 1
            overlap = min(65, width) * min(65, height)
            expected.append(overlap / (65**2 + width * height - overlap))
    location = 16 * 16 * 9 + (4 * 8 + 4) * 9  # after P3's 16 x 16 locations: row 4, column 4 of P4
    iou = anchor_lib.compute_iou(np.array([on_p4]), anchors[location:location + 9], np.float64, 1.0)[0]
    np.testing.assert_allclose(iou, expected, atol=1e-5)
    assert (iou >= 0.5).tolist() == [True] * 6 + [False] * 3
    assert instances["positives"][0] >= 6


def test_positives_count_what_the_targets_assign_including_the_fallback():
    # Hand-made anchors (inclusive sizes 10, 20, 10 and 15 px).
    anchors = np.array([[0, 0, 9, 9], [0, 0, 19, 19], [50, 50, 59, 59], [0, 0, 14, 14]], dtype=np.float64)
    # 14 x 14 box: IoU 100/196 = 0.51 (positive), 196/400 = 0.49 (ignored), 0, 196/225 = 0.87 (positive).
    # 5 x 5 box: IoU 25/100 = 0.25 with the third anchor only, which the fallback makes positive.
    boxes = np.array([[0, 0, 13, 13], [50, 50, 54, 54]], dtype=np.float64)
    instances = coverage.image_instances(boxes, anchors)
    np.testing.assert_allclose(instances["best_iou"], [196 / 225, 0.25])
    assert instances["positives"].tolist() == [2, 1]
    np.testing.assert_allclose(instances["sizes"], [14.0, 5.0])
    # States given (the generator's targets) are counted as given.
    given = np.array([anchor_lib.STATE_POSITIVE, anchor_lib.STATE_POSITIVE, anchor_lib.STATE_NEGATIVE,
                      anchor_lib.STATE_POSITIVE])  # fmt: skip
    assert coverage.image_instances(boxes, anchors, given)["positives"].tolist() == [3, 0]
    assert coverage.image_instances(np.zeros((0, 4)), anchors)["positives"].tolist() == []


def test_the_images_read_are_all_or_evenly_spread():
    assert coverage.image_indices(10, 200).tolist() == list(range(10))
    assert coverage.image_indices(1000, 4).tolist() == [0, 333, 666, 999]


# ----------------------------------------------------------------------------------- per class, by hand


def _records():
    return {
        "labels": np.array([0, 0, 0, 1, 1]),
        "sizes": np.array([26.0, 20.0, 30.0, 60.0, 70.0]),
        "best_iou": np.array([0.2, 0.5, 0.3, 0.9, 0.7]),
        "positives": np.array([1, 1, 1, 12, 9]),
        "depths": np.array([1000.0, 1300.0, 800.0, 500.0, 400.0]),
    }


def test_per_class_shares_and_counts():
    ape, can, cat = coverage.summarize(_records(), 3)
    assert (ape["instances"], ape["size_median"], ape["size_min"], ape["size_max"]) == (3, 26.0, 20.0, 30.0)
    assert ape["matched_share"] == pytest.approx(1 / 3)  # IoU 0.5 counts (>=)
    assert (ape["fallback_only"], ape["positives_median"], ape["depth_median"]) == (2, 1.0, 1000.0)
    assert (can["instances"], can["size_median"], can["matched_share"], can["fallback_only"]) == (2, 65.0, 1.0, 0)
    assert (can["positives_median"], can["depth_median"]) == (10.5, 450.0)
    assert cat["instances"] == 0 and cat["matched_share"] is None
    lines = coverage.format_table([ape, can, cat], ["ape", "can", "cat"])
    assert lines[1].split() == ["ape", "3", "26", "[20–30]", "33%", "2", "1", "1000"]
    assert lines[2].split() == ["can", "2", "65", "[60–70]", "100%", "0", "10.5", "450"]
    assert "(no instances)" in lines[3]


def test_the_warning_names_the_class_the_input_size_and_the_depth():
    ape, can, _ = coverage.summarize(_records(), 3)
    warning = coverage.class_warning("ape", ape, 256)
    # 256 * 40 / 26 = 394 -> the next multiple of 128 is 512, where the median is 26 * 2 = 52 px;
    # size * depth = 26000, 26000, 24000 (median 26000) / 40 px = 650 mm.
    assert warning.startswith("warning: class 'ape': 33% of 3 instances reach an anchor at IoU ≥ 0.5 "
                              "(median 26 px [20–30] in the 256 px input; the smallest anchor is 32 px (P3), "
                              "anchor sizes are fixed)")  # fmt: skip
    assert "use --input-size 512 (median 52 px)" in warning
    assert "depths ≤ 650 mm (synthesize.py --max-depth)" in warning
    assert coverage.class_warning("can", can, 256) is None


def test_a_class_with_a_fine_median_is_told_about_its_unmatched_instances():
    records = {"labels": np.zeros(5, int), "sizes": np.array([50.0, 60.0, 70.0, 8.0, 10.0]),
               "best_iou": np.array([0.8, 0.8, 0.8, 0.1, 0.1]), "positives": np.ones(5),
               "depths": np.array([1000.0, 1000.0, 1000.0, 4000.0, 4000.0])}  # fmt: skip
    (stat,) = coverage.summarize(records, 1)
    warning = coverage.class_warning("duck", stat, 512)
    # Unmatched median 9 px: 512 * 40 / 9 = 2276 -> 2304; 9 * 4000 / 40 = 900 mm.
    assert "60% of 5 instances" in warning
    assert "the 2 unmatched instances are 9 px" in warning and "--input-size 2304 or depths ≤ 900 mm" in warning
    records["sizes"] = np.array([50.0, 60.0, 70.0, 50.0, 55.0])  # sizes fine but unmatched: the shapes
    assert "height / width ratios are 0.5, 1, 2 only" in coverage.class_warning("duck", coverage.summarize(records, 1)[0], 512)


def test_input_sizes_are_multiples_of_128():
    assert coverage.input_size_for(40.0, 128) == 128
    assert coverage.input_size_for(20.0, 128) == 256
    assert coverage.input_size_for(19.0, 128) == 384  # 269.5 -> 384
    assert coverage.input_size_for(4.0, 512) == 5120


# ----------------------------------------------------------------------------------- through a generator


def _generator(root, input_size):
    import generators

    args = argparse.Namespace(dataset_type="occlusion", occlusion_path=str(root))
    return generators.create_generator(args, train=True, input_size=input_size)


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """Two objects, far away (2.5 m: a few pixels at input 128) and at the default 0.6 to 1.2 m."""
    root = tmp_path_factory.mktemp("coverage")
    synthesize.synthesize(root / "far", layout="occlusion", num_objects=2, num_images=4, seed=5, train_fraction=0.5,
                          min_depth=2500.0, max_depth=2600.0)  # fmt: skip
    synthesize.synthesize(root / "near", layout="occlusion", num_objects=2, num_images=4, seed=5, train_fraction=0.5)
    return root


def test_objects_too_small_for_the_anchors_are_warned_about(datasets):
    generator = _generator(datasets / "far", 128)
    table, errors = io.StringIO(), io.StringIO()
    stats, warnings = coverage.print_report(generator, file=table, warning_file=errors)
    names = [generator.label_to_name(label) for label in range(2)]
    assert table.getvalue().startswith("Anchor coverage (training split, 2 of 2 images, input 128 px")
    assert [line.split()[0] for line in table.getvalue().splitlines()[2:]] == names
    assert len(warnings) == 2 and errors.getvalue().splitlines() == warnings
    for name, stat, warning in zip(names, stats, warnings):
        assert stat["size_median"] < 12 and stat["matched_share"] == 0.0 and stat["fallback_only"] == 2
        assert 2500 <= stat["depth_median"] <= 2600
        assert warning.startswith(f"warning: class '{name}': 0% of 2 instances")
        suggested = coverage.input_size_for(stat["size_median"], 128)
        assert suggested % 128 == 0 and suggested * stat["size_median"] / 128 >= coverage.TARGET_OBJECT_SIZE
        assert f"use --input-size {suggested} " in warning


def test_objects_at_a_normal_scale_are_not_warned_about(datasets):
    table = io.StringIO()
    stats, warnings = coverage.print_report(_generator(datasets / "near", 512), file=table, warning_file=io.StringIO())
    assert warnings == []
    assert all(stat["matched_share"] == 1.0 and stat["positives_median"] > 10 for stat in stats)


def test_the_report_reads_what_compute_targets_is_fed(datasets):
    """The boxes and positives here are the generator's: the same anchor states as its targets."""
    generator = _generator(datasets / "far", 128)
    for index in range(generator.size()):
        sample = generator.load_sample(index, six_dof_augmentation=False, color_augmentation=False)
        boxes = common.input_boxes(sample["annotations"]["bboxes"], sample["image_scale"])
        _, states = anchor_lib.assign_anchors(anchor_lib.compute_iou(boxes, generator.anchors, np.float64, 1.0))
        np.testing.assert_array_equal(states, sample["targets"]["regression"][:, -1])
        # The original-image box is exclusive: its inclusive input-pixel box is (x2 - 1) * scale.
        original = sample["annotations"]["bboxes"][0]
        np.testing.assert_allclose(boxes[0], [original[0] * 0.2, original[1] * 0.2, (original[2] - 1) * 0.2,
                                              (original[3] - 1) * 0.2])  # fmt: skip


def test_train_prints_the_report_before_building_the_model(datasets, tmp_path, monkeypatch, capsys):
    import train
    import training

    class Stop(Exception):
        pass

    def stop(*args, **kwargs):
        print("building")
        raise Stop

    monkeypatch.setattr(training, "build_training_models", stop, raising=False)
    with pytest.raises(Stop):
        train.main(["--input-size", "128", "--snapshot-path", str(tmp_path / "run"), "--no-evaluation",
                    "occlusion", str(datasets / "far")])  # fmt: skip
    captured = capsys.readouterr()
    assert "Anchor coverage (training split, 2 of 2 images, input 128 px" in captured.out
    assert captured.out.index("Anchor coverage") < captured.out.index("building")
    assert captured.err.count("warning: class '") == 2
