"""inference.py end to end on the real LM-O sample (both layouts, a video), and its setup errors."""
import json
import pathlib
import shutil

import cv2
import numpy as np
import pytest

import inference
import model as model_lib
import runtime
from runtime import benchmarking, timing
from runtime.folding import fold_batch_normalization
from runtime.prediction import prepare_inputs

INPUT_SIZE = 128  # the smallest input φ=0 accepts; keeps the runs fast
OBJECT_IDS = [1, 5, 6, 8, 9, 10, 11, 12]
NUM_IMAGES = 20
KEPT_ON_CALIBRATION_IMAGE = 3
RECORD_KEYS = {
    "image", "camera_matrix", "num_detections", "boxes", "scores", "labels", "class_names", "object_ids",
    "rotation_matrices", "rotations", "translations",
}


def _linemod_dir(root):
    return root / "linemod_preprocessed" / "data" / "02"


def _bop_dir(root):
    return root / "bop" / "test" / "000002"


@pytest.fixture(scope="module")
def fresh_model(lmo_sample, tmp_path_factory):
    """A freshly initialised φ=0 model, batch norm calibrated on a real image so that scores
    differ between anchors, with the threshold set to keep 3 detections on that image; saved as a
    .keras prediction model and as .weights.h5 + training_info.json."""
    folder = tmp_path_factory.mktemp("fresh_model")
    training_model, prediction_model = model_lib.build_EfficientPose(
        0, len(OBJECT_IDS), input_size=INPUT_SIZE, score_threshold=0.0
    )
    image_rgb = cv2.cvtColor(cv2.imread(str(_linemod_dir(lmo_sample) / "rgb" / "0003.png")), cv2.COLOR_BGR2RGB)
    image, camera = prepare_inputs(image_rgb, timing.LINEMOD_CAMERA, INPUT_SIZE, 1000.0)
    controlled = benchmarking.CountControlledModel(training_model, prediction_model, image, camera)
    threshold = benchmarking.threshold_for_count(controlled.kept_scores, KEPT_ON_CALIBRATION_IMAGE)
    runtime.set_score_threshold(prediction_model, threshold)
    keras_path = folder / "prediction.keras"
    prediction_model.save(keras_path)
    weights_dir = folder / "snapshots"
    weights_dir.mkdir()
    weights_path = weights_dir / "phi_0_occlusion_best_ADD(-S).weights.h5"
    training_model.save_weights(weights_path)
    info = {
        "phi": 0, "input_size": INPUT_SIZE, "num_classes": len(OBJECT_IDS),
        "class_names": ["ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher"],
        "object_ids": OBJECT_IDS, "symmetric": [i in (10, 11) for i in OBJECT_IDS],
        "models_info_path": str(lmo_sample / "bop" / "models" / "models_info.json"),
        "translation_scale": 1000.0, "score_threshold": threshold,
    }  # fmt: skip
    (weights_dir / "training_info.json").write_text(json.dumps(info))
    return {"keras": keras_path, "weights": weights_path, "threshold": threshold, "info": info}


def _read_records(output):
    return [json.loads(line) for line in (output / inference.JSONL_NAME).read_text().splitlines()]


def _check_record(record, image_shape):
    assert set(record) >= RECORD_KEYS
    count = record["num_detections"]
    for key in ("boxes", "scores", "labels", "class_names", "object_ids", "rotation_matrices", "rotations",
                "translations"):
        assert len(record[key]) == count, key
    height, width = image_shape[:2]
    for box, rotation_matrix, rotation, label, name, object_id in zip(
        record["boxes"], record["rotation_matrices"], record["rotations"], record["labels"],
        record["class_names"], record["object_ids"],
    ):  # fmt: skip
        # Clipped to the original image (the network clips to its padded square only). An untrained
        # box head may return x2 < x1, so only the bounds are checked.
        assert all(0.0 <= v <= width for v in box[0::2]) and all(0.0 <= v <= height for v in box[1::2])
        # The matrix and the axis-angle vector describe the same rotation (OpenCV as reference).
        expected, _ = cv2.Rodrigues(np.asarray(rotation, np.float64))
        np.testing.assert_allclose(rotation_matrix, expected, atol=1e-6)
        assert object_id == OBJECT_IDS[label]
        assert name == ["ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher"][label]


def test_linemod_layout_with_keras_model(fresh_model, lmo_sample, tmp_path):
    data = _linemod_dir(lmo_sample)
    output = tmp_path / "out"
    code = inference.main([
        "--weights", str(fresh_model["keras"]), "--input", str(data / "rgb"), "--camera-file", str(data / "info.yml"),
        "--models-info", str(lmo_sample / "linemod_preprocessed" / "models" / "models_info.yml"),
        "--output", str(output), "--no-progress",
    ])  # fmt: skip
    assert code == 0
    records = _read_records(output)
    assert len(records) == NUM_IMAGES
    assert [pathlib.Path(r["image"]).name for r in records] == sorted(p.name for p in (data / "rgb").iterdir())
    for record in records:
        original = cv2.imread(record["image"])
        _check_record(record, original.shape)
        annotated = cv2.imread(str(output / inference.ANNOTATED_DIR / pathlib.Path(record["image"]).name))
        assert annotated is not None and annotated.shape == original.shape
        # Something is drawn exactly when something was detected.
        assert (np.abs(annotated.astype(int) - original).max() > 0) == (record["num_detections"] > 0)
    calibration = next(r for r in records if pathlib.Path(r["image"]).name == "0003.png")
    assert calibration["num_detections"] == KEPT_ON_CALIBRATION_IMAGE
    np.testing.assert_allclose(calibration["camera_matrix"], timing.LINEMOD_CAMERA, atol=1e-6)


def test_bop_layout_with_weights_and_training_info(fresh_model, lmo_sample, tmp_path, capsys):
    scene = _bop_dir(lmo_sample)
    images = tmp_path / "rgb"
    shutil.copytree(scene / "rgb", images)
    (images / "000999.png").write_bytes(b"not a png")  # unreadable: reported, skipped, counted
    cameras = json.loads((scene / "scene_camera.json").read_text())
    cameras["999"] = cameras["3"]
    camera_file = tmp_path / "scene_camera.json"
    camera_file.write_text(json.dumps(cameras))
    output = tmp_path / "out"
    code = inference.main([
        "--weights", str(fresh_model["weights"]), "--input", str(images), "--camera-file", str(camera_file),
        "--output", str(output), "--no-progress",
    ])  # fmt: skip
    assert code == 0
    records = _read_records(output)
    assert len(records) == NUM_IMAGES
    assert all("000999" not in r["image"] for r in records)
    captured = capsys.readouterr()
    assert "000999.png" in captured.err and "skipped 1 unreadable" in captured.out
    assert "FPS" in captured.out
    for record in records:
        _check_record(record, (480, 640))
        assert (output / inference.ANNOTATED_DIR / pathlib.Path(record["image"]).name).is_file()
    # Same weights and threshold as the .keras model: image 3 again keeps exactly 3 detections.
    calibration = next(r for r in records if pathlib.Path(r["image"]).name == "000003.png")
    assert calibration["num_detections"] == KEPT_ON_CALIBRATION_IMAGE


def test_video_input_writes_a_video_and_one_record_per_frame(fresh_model, lmo_sample, tmp_path):
    video = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (640, 480))
    for name in ("0003.png", "0061.png", "0102.png"):
        writer.write(cv2.imread(str(_linemod_dir(lmo_sample) / "rgb" / name)))
    writer.release()
    output = tmp_path / "out"
    inference.main(["--weights", str(fresh_model["weights"]), "--input", str(video),
                    "--camera", "572.4114,573.57043,325.2611,242.04899", "--output", str(output), "--no-progress"])
    records = _read_records(output)
    assert [r["frame"] for r in records] == [0, 1, 2]
    capture = cv2.VideoCapture(str(output / "clip_annotated.mp4"))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 3
    capture.release()


def test_missing_camera_fails_before_the_run(lmo_sample, tmp_path):
    data = _linemod_dir(lmo_sample)
    images = tmp_path / "rgb"
    images.mkdir()
    shutil.copy(data / "rgb" / "0003.png", images / "0004.png")  # id 4 is not in info.yml
    output = tmp_path / "out"
    common = ["--weights", str(tmp_path / "never_loaded.keras"), "--input", str(images), "--output", str(output)]
    with pytest.raises(SystemExit, match="image id 4"):
        inference.main(common + ["--camera-file", str(data / "info.yml")])
    with pytest.raises(SystemExit, match="no camera intrinsics"):
        inference.main(common)
    assert not output.exists()


@pytest.mark.parametrize("option, value, expected", [
    ("--num-classes", "3", r"training_info.json says num_classes = 8, but 3 was asked for"),
    ("--phi", "1", r"training_info.json says phi = 0, but 1 was asked for"),
])  # fmt: skip
def test_wrong_phi_or_class_count_is_refused_not_half_loaded(fresh_model, lmo_sample, tmp_path, option, value, expected):
    with pytest.raises(SystemExit, match=expected):
        inference.main(["--weights", str(fresh_model["weights"]), option, value, "--input",
                        str(_linemod_dir(lmo_sample) / "rgb"), "--camera", "572.4114,573.57043,325.2611,242.04899",
                        "--output", str(tmp_path / "out"), "--no-progress"])  # fmt: skip
    assert not (tmp_path / "out").exists()


@pytest.mark.large
def test_fixed_batch_predictor_keeps_the_free_batch_detections(fresh_model, lmo_sample):
    """inference.py's Keras path traces the batch fixed (per-image NMS op); a free batch runs the padded
    batched NMS: the same detections and values, for a batch of three images."""
    prediction_model = fold_batch_normalization(runtime.load_keras_model(str(fresh_model["keras"])))
    rgb_dir = _linemod_dir(lmo_sample) / "rgb"
    # The calibration image, whose threshold keeps a known count with a clear score gap, beside two
    # others: the two NMS implementations must agree on all three.
    images = [cv2.cvtColor(cv2.imread(str(rgb_dir / name)), cv2.COLOR_BGR2RGB) for name in ("0003.png", "0061.png", "0102.png")]
    prepared = [prepare_inputs(image, timing.LINEMOD_CAMERA, INPUT_SIZE, 1000.0) for image in images]
    batch, cameras = (np.concatenate(parts) for parts in zip(*prepared))
    runtime.set_score_threshold(prediction_model, fresh_model["threshold"])
    fixed = runtime.KerasPredictor(prediction_model, fold_batch_norm=False)
    free = runtime.KerasPredictor(prediction_model, fold_batch_norm=False, fixed_batch=False)
    expected, got = free.predict(batch, cameras), fixed.predict(batch, cameras)
    assert int((got["labels"][0] >= 0).sum()) == KEPT_ON_CALIBRATION_IMAGE
    np.testing.assert_array_equal(got["labels"], expected["labels"])
    for name in ("boxes", "scores", "rotations", "translations"):
        np.testing.assert_allclose(got[name], expected[name], rtol=1e-5, atol=1e-4)
    # What makes the two differ in speed: only the fixed trace runs the per-image NMS op (the free
    # one runs the padded NMS's loop).
    fixed_ops, free_ops = ({op.type for op in predictor.function_for(3).get_concrete_function().graph.get_operations()}
                           for predictor in (fixed, free))
    assert "NonMaxSuppressionV4" in fixed_ops and not {"While", "StatelessWhile"} & fixed_ops
    assert "NonMaxSuppressionV4" not in free_ops
    assert list(fixed._functions) == [3] and list(free._functions) == [None]
