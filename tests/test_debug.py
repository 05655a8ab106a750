"""debug.py end to end on the real sample: files, sizes, and that the drawing lands on the objects."""
import cv2
import numpy as np
import pytest

import debug


def test_debug_writes_raw_and_network_images(lmo_sample, tmp_path):
    written = debug.main(["occlusion", str(lmo_sample / "linemod_preprocessed"), "--out", str(tmp_path / "occ"),
                          "--num-images", "1", "--split", "test", "--input-size", "256", "--seed", "3"])
    assert [p.split("/")[-1] for p in written] == ["0000_raw.png", "0000_network.png"]
    raw, network = (cv2.imread(path) for path in written)
    assert raw.shape == (480, 640, 3) and network.shape == (256, 256, 3)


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
