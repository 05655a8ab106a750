"""debug.py end to end on the real sample: files, sizes, and that the drawing lands on the objects."""
import json

import cv2
import numpy as np
import pytest

import debug
from weights.names import original_variable_names


def test_debug_writes_raw_and_network_images(lmo_sample, tmp_path):
    written = debug.main(["occlusion", str(lmo_sample / "linemod_preprocessed"), "--out", str(tmp_path / "occ"),
                          "--num-images", "1", "--split", "test", "--input-size", "256", "--seed", "3"])
    assert [p.split("/")[-1] for p in written] == ["0000_raw.png", "0000_network.png"]
    raw, network = (cv2.imread(path) for path in written)
    assert raw.shape == (480, 640, 3) and network.shape == (256, 256, 3)


def test_debug_prints_the_anchor_coverage_of_the_split(lmo_sample, tmp_path, capsys):
    """At input 128 the LM-O objects (about 60 px of 640) are 12-25 px: every class is warned about."""
    debug.main(["occlusion", str(lmo_sample / "linemod_preprocessed"), "--out", str(tmp_path / "occ"),
                "--num-images", "1", "--input-size", "128", "--no-augment"])  # fmt: skip
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    start = lines.index(next(line for line in lines if line.startswith("Anchor coverage (training split, 20 of 20")))
    names = ["ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher"]
    assert [line.split()[0] for line in lines[start + 2:start + 10]] == names
    assert lines[start + 2].split()[:5] == ["ape", "20", "12", "[7–15]", "0%"]
    assert "warning: class 'ape': 0% of 20 instances reach an anchor at IoU ≥ 0.5" in captured.err
    assert "use --input-size 512 (median 47 px)" in captured.err


def test_debug_overlay_sits_on_the_objects(lmo_sample, tmp_path):
    """Without augmentation, the drawn pixels (the difference to the photo) cluster on the objects."""
    root = lmo_sample / "bop"
    written = debug.main(["--out", str(tmp_path), "--num-images", "1", "--no-augment", "--input-size", "256",
                          "bop", str(root), "--test-split", "test", "--split", "test"])
    raw = cv2.imread(written[0]).astype(int)
    photo = cv2.imread(str(root / "test" / "000002" / "rgb" / "000003.png")).astype(int)
    drawn = np.abs(raw - photo).sum(-1) > 60
    union = np.zeros(drawn.shape, bool)
    for k in range(8):
        union |= cv2.imread(str(root / "test" / "000002" / "mask" / f"000003_{k:06d}.png"), 0) > 0
    # Within 40 px: cuboid corners stick out of the silhouettes and captions sit above them.
    near_objects = cv2.dilate(union.astype(np.uint8), np.ones((81, 81), np.uint8)) > 0
    assert drawn.sum() > 1000
    assert drawn[near_objects].sum() / drawn.sum() > 0.95


def test_debug_overwrite_and_a_failed_run_keep_or_replace_only_as_asked(lmo_sample, tmp_path, monkeypatch):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    arguments = ["occlusion", str(lmo_sample / "linemod_preprocessed"), "--out", str(out), "--num-images", "1",
                 "--split", "test", "--input-size", "128", "--no-augment"]  # fmt: skip
    with pytest.raises(ValueError, match="mine.*--overwrite"):
        debug.main(arguments)
    assert [p.name for p in out.iterdir()] == ["thesis.tex"]
    debug.main([*arguments, "--overwrite"])
    assert sorted(p.name for p in out.iterdir()) == ["0000_network.png", "0000_raw.png"]
    before = (out / "0000_raw.png").read_bytes()

    def crash(path, image):
        raise OSError(f"disk full writing {path}")

    monkeypatch.setattr(debug, "write_rgb", crash)
    with pytest.raises(OSError, match="disk full"):
        debug.main(arguments)  # a previous debug output: replaceable, but this run fails midway
    assert sorted(p.name for p in out.iterdir()) == ["0000_network.png", "0000_raw.png"]
    assert (out / "0000_raw.png").read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


# --- --training-step (the parity with the original is tests/e2e/test_training_parity.py) ------------


def test_training_step_refuses_incomplete_or_unknown_input(lmo_sample, tmp_path, capsys):
    occlusion = ["occlusion", str(lmo_sample / "linemod_preprocessed")]
    for missing, arguments in (("--weights W", ["--images", "0003"]), ("--images ID,ID", ["--weights", "w.h5"])):
        with pytest.raises(SystemExit):
            debug.main(["--training-step", *arguments, *occlusion])
        assert f"--training-step needs {missing}" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        debug.main(["--weights", "w.h5", *occlusion])
    assert "options of --training-step" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="--weights .*missing.weights.h5: no such file or folder"):
        debug.main(["--training-step", "--weights", str(tmp_path / "missing.weights.h5"), "--images", "0003",
                    "--out", str(tmp_path / "out"), *occlusion])  # fmt: skip
    assert not (tmp_path / "out").exists()


def test_unknown_image_id_names_the_id_and_the_folder(lmo_sample, tmp_path):
    root = lmo_sample / "linemod_preprocessed"
    with pytest.raises(ValueError, match=r"image id '9999' is not among the \d+ images of the test split in .*data/02/rgb"):
        debug.main(["--images", "0003,9999", "--out", str(tmp_path / "out"), "--input-size", "128",
                    "occlusion", str(root), "--split", "test"])  # fmt: skip
    # Ids select the drawn images, in order; a number matches the zero-padded stem.
    written = debug.main(["--images", "224,0003", "--out", str(tmp_path / "ok"), "--input-size", "128", "--no-augment",
                          "occlusion", str(root), "--split", "test"])  # fmt: skip
    from generators.occlusion import OcclusionGenerator

    generator = OcclusionGenerator(root, train=False, input_size=128)
    files = [generator.image_path(i).split("/")[-1] for i in range(generator.size())]
    index = files.index("0224.png")
    assert files[0] == "0003.png"
    assert [p.split("/")[-1] for p in written] == [f"{index:04d}_raw.png", f"{index:04d}_network.png",
                                                   "0000_raw.png", "0000_network.png"]  # fmt: skip


def test_training_step_on_our_weights_occlusion_eight_classes(lmo_sample, tmp_path):
    """Our own .weights.h5 (no training_info.json: --phi), Occlusion's 8 classes at input 128: the
    four files, the original's layout, and one Adam step that moves what it should."""
    import model

    weights = tmp_path / "random.weights.h5"
    training_model, _ = model.build_EfficientPose(0, 8, input_size=128)
    training_model.save_weights(weights)
    out = tmp_path / "step"
    written = debug.main(["--training-step", "--weights", str(weights), "--phi", "0", "--input-size", "128",
                          "--images", "0224,0003", "--out", str(out),
                          "occlusion", str(lmo_sample / "linemod_preprocessed"), "--split", "test"])  # fmt: skip
    assert sorted(p.split("/")[-1] for p in written) == sorted(debug.TRAINING_STEP_FILES)
    targets = np.load(out / "targets.npz")
    num_anchors = 3_069  # at 128 x 128
    assert targets["classification_target"].shape == (2, num_anchors, 9)
    assert targets["transformation_target"].shape == (2, num_anchors, 9)
    assert targets["image"].shape == (2, 128, 128, 3) and targets["model_3d_points"].shape == (8, 500, 3)
    assert [p.split("/")[-1] for p in targets["image_path"]] == ["0224.png", "0003.png"]
    positive = targets["transformation_target"][..., 8] == 1
    np.testing.assert_array_equal(positive, targets["classification_target"][..., -1] == 1)
    labels = targets["transformation_target"][..., 7][positive].astype(int)
    np.testing.assert_array_equal(targets["classification_target"][..., :8][positive].argmax(-1), labels)
    losses = json.loads((out / "losses.json").read_text())
    weights_of = losses["loss_weights"]
    total = sum(weights_of[key] * losses[f"loss_{key}"] for key in ("classification", "regression", "transformation"))
    assert losses["loss_total"] == pytest.approx(total, rel=1e-6)
    assert losses["train_on_batch"]["loss"] == pytest.approx(losses["loss_total"], rel=1e-5)
    gradients, after = np.load(out / "gradients.npz"), np.load(out / "after_one_step.npz")
    assert "class_net/class_net/class-predict/pointwise_kernel:0" in gradients.files
    frozen_mean = "fpn_cells/cell_0/fnode1/resample_0_2_6/bn/moving_mean:0"
    assert frozen_mean in after.files and frozen_mean not in gradients.files
    before = {name: variable.numpy() for variable, name in original_variable_names(training_model)}
    np.testing.assert_array_equal(after[frozen_mean], before[frozen_mean])
    trainable_mean = "fpn_cells/cell_2/fnode7/op_after_combine12/bn/moving_mean:0"
    assert not np.array_equal(after[trainable_mean], before[trainable_mean])
    # A first Adam step moves each weight by less than the learning rate (1e-4), and does move it.
    kernel = "class_net/class_net/class-0/depthwise_kernel:0"
    step = np.abs(after[kernel] - before[kernel])
    assert 0 < step.max() <= 1e-4 + 1e-9


def test_derived_original_names_port_back_for_another_phi():
    """φ=3 (6 BiFPN layers, 2 refinement steps), 8 classes: every derived original layer path maps
    back to our layer through the converter's own rules (weights.original.port_layer_name)."""
    import model
    from weights.original import ORIGINAL_SUBNETS, port_layer_name

    training_model, _ = model.build_EfficientPose(3, 8, input_size=128, original_bifpn_outputs=True)
    names = original_variable_names(training_model)
    assert len({name for _, name in names}) == len(names)
    layer_of = {id(weight): layer.name for layer in training_model.layers for weight in layer.weights}
    for variable, name in names:
        group = name.split("/")[0]
        if group in ORIGINAL_SUBNETS:
            ported = port_layer_name(name.rsplit("/", 2)[-2], subnet=group)
        else:
            stem = name[: -len(":0")]
            half = stem[: (len(stem) - 1) // 2]
            # Keras 2 named the fusion weights after their layer: "<path>/<path>:0".
            ported = port_layer_name(half if stem == f"{half}/{half}" else stem.rsplit("/", 1)[0])
        assert ported == layer_of[id(variable)], name
    assert any("iterative-rotation-sub-1-2-gn-7" in name for _, name in names)  # step 2, conv 3, P7
    assert any(name == "fpn_cells/cell_5/fnode7/op_after_combine12/bn/moving_variance:0" for _, name in names)


def test_repeated_ids_in_the_split_file_are_named_in_a_warning(tmp_path, capsys):
    """train.txt listing an image twice: debug.py draws what train.py reads (the image twice) and says so."""
    import synthesize

    root = tmp_path / "data"
    synthesize.synthesize(root, layout="occlusion", num_objects=2, num_images=2, seed=0, train_fraction=0.5,
                          width=160, height=120)  # fmt: skip
    split = root / "data" / "02" / "train.txt"
    listed = split.read_text().split()
    assert len(listed) == 1
    split.write_text(f"{listed[0]}\n{listed[0]}\n")
    written = debug.main(["--out", str(tmp_path / "out"), "--num-images", "2", "--input-size", "128", "--no-augment",
                          "occlusion", str(root)])  # fmt: skip
    assert [path.rsplit("/", 1)[-1] for path in written] == ["0000_raw.png", "0000_network.png", "0001_raw.png",
                                                            "0001_network.png"]  # fmt: skip
    err = capsys.readouterr().err
    assert f"warning: {split} lists 1 image id(s) more than once ({int(listed[0]):04d})" in err
    split.write_text(f"{listed[0]}\n")
    debug.main(["--out", str(tmp_path / "out2"), "--num-images", "1", "--input-size", "128", "--no-augment",
                "occlusion", str(root)])  # fmt: skip
    assert "more than once" not in capsys.readouterr().err
