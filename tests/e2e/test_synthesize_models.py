"""synthesize.py --models: the user's own PLY models, backgrounds and photo effects.

The real LM-O models (BOP and Linemod layouts of ../shared/data/lmo_sample) are the test case;
those tests skip when the sample is absent. Bad input is checked with small meshes written here.
"""

import json

import cv2
import numpy as np
import pytest

import synthesize
from core.geometry import project_points
from generators.bop import BOPGenerator
from generators.linemod import LinemodGenerator
from generators.object_models import load_ply, write_ply
from synthesis.user_models import fitting_depth, load_user_objects

# Issue 14: >= 95% of the projected in-frame vertices inside the written mask, 1 px tolerance.
MIN_VERTICES_IN_MASK = 0.95
MASK_TOLERANCE_PX = 1
LMO_IDS = [1, 8, 10]  # ape, driller (the largest) and eggbox (symmetric in models_info.json)


@pytest.fixture(scope="module")
def lmo_dataset(lmo_sample, tmp_path_factory):
    root = tmp_path_factory.mktemp("lmo_models") / "data"
    summary = synthesize.main(
        ["--out", str(root), "--models", str(lmo_sample / "bop" / "models"), "--object-ids", "1,8,10",
         "--num-images", "6", "--train-fraction", "0.5", "--seed", "4", "--quiet"]
    )  # fmt: skip
    return root, summary


def _cube(size=100.0, subdivisions=2):
    """A closed, outward-wound cube mesh (mm) as (points, faces)."""
    mesh = synthesize._box((0, 0, 0), (size / 2,) * 3, [(200, 50, 50)] * 6, ["ramp"], subdivisions,
                           np.random.default_rng(0))  # fmt: skip
    return mesh.points, mesh.faces


def _models_dir(path, models, extra_info=()):
    """Writes ``obj_OOOOOO.ply`` per id and a BOP models_info.json (plus entries without a PLY)."""
    path.mkdir(parents=True, exist_ok=True)
    info = {}
    for object_id, (points, faces) in models.items():
        write_ply(path / f"obj_{object_id:06d}.ply", points, faces)
        finite = points[np.isfinite(points).all(1)]
        low, high = finite.min(0), finite.max(0)
        info[str(object_id)] = {
            "diameter": float(np.linalg.norm(high - low)),
            **{f"min_{a}": float(v) for a, v in zip("xyz", low)},
            **{f"size_{a}": float(v) for a, v in zip("xyz", high - low)},
        }
    for object_id in extra_info:
        info[str(object_id)] = dict(next(iter(info.values())))
    (path / "models_info.json").write_text(json.dumps(info))
    return path


def _error_line(capsys, argv):
    with pytest.raises(SystemExit) as error:
        synthesize.main(argv)
    assert error.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    return lines[-1]


def test_projected_lmo_vertices_fall_inside_the_written_masks(lmo_sample, lmo_dataset):
    root, _ = lmo_dataset
    camera = json.loads((root / "camera.json").read_text())
    kernel = np.ones((2 * MASK_TOLERANCE_PX + 1,) * 2, np.uint8)
    models = {i: load_ply(lmo_sample / "bop" / "models" / f"obj_{i:06d}.ply")["points"] for i in LMO_IDS}
    checked = 0
    for split in ("train", "test"):
        folder = root / split / "000000"
        scene_gt = json.loads((folder / "scene_gt.json").read_text())
        scene_camera = json.loads((folder / "scene_camera.json").read_text())
        for key, instances in scene_gt.items():
            K = np.array(scene_camera[key]["cam_K"]).reshape(3, 3)
            for index, instance in enumerate(instances):
                mask = cv2.imread(str(folder / "mask" / f"{int(key):06d}_{index:06d}.png"), cv2.IMREAD_GRAYSCALE)
                mask = cv2.dilate((mask > 0).astype(np.uint8), kernel) > 0
                R = np.array(instance["cam_R_m2c"]).reshape(3, 3)
                t = np.array(instance["cam_t_m2c"])
                uv = project_points(models[instance["obj_id"]], R, t, K)
                pixels = np.rint(uv).astype(int)
                in_frame = (pixels[:, 0] >= 0) & (pixels[:, 0] < camera["width"]) & (pixels[:, 1] >= 0) & (
                    pixels[:, 1] < camera["height"])
                inside = mask[pixels[in_frame, 1], pixels[in_frame, 0]]
                assert in_frame.mean() > 0.99  # placement keeps the whole model in view
                assert inside.mean() >= MIN_VERTICES_IN_MASK, (key, instance["obj_id"], inside.mean())
                checked += 1
    assert checked == 6 * len(LMO_IDS)


def test_bop_reader_reads_the_lmo_render_back(lmo_dataset):
    root, summary = lmo_dataset
    assert summary["layout"] == "bop"  # the default with --models
    assert [obj["id"] for obj in summary["objects"]] == LMO_IDS
    assert summary["symmetric_ids"] == [10]  # from models_info.json's symmetries_discrete
    info = json.loads((root / "models" / "models_info.json").read_text())
    assert "symmetries_discrete" in info["10"] and "symmetries_discrete" not in info["1"]
    assert info["8"]["diameter"] == pytest.approx(261.472)
    scene_gt = json.loads((root / "train" / "000000" / "scene_gt.json").read_text())
    reader = BOPGenerator(str(root), train=True, input_size=128)
    assert reader.size() == len(scene_gt) and reader.num_classes() == 3
    assert reader.symmetric_labels == {2}
    first = min(scene_gt, key=int)
    annotations = reader.load_annotations(0)
    expected = sorted(scene_gt[first], key=lambda entry: entry["obj_id"])
    order = np.argsort(annotations["labels"], kind="stable")
    np.testing.assert_allclose(annotations["translations"][order], [e["cam_t_m2c"] for e in expected], atol=1e-6)
    assert reader.load_image(0).shape == (480, 640, 3)
    assert BOPGenerator(str(root), train=False, input_size=128).size() == 3


def test_linemod_models_folder_and_every_layout(lmo_sample, tmp_path, capsys):
    models = lmo_sample / "linemod_preprocessed" / "models"
    for layout in synthesize.LAYOUTS:
        summary = synthesize.main(
            ["--out", str(tmp_path / layout), "--models", str(models), "--object-ids", "1,9", "--layout", layout,
             "--num-images", "2", "--width", "320", "--height", "240", "--quiet"]
        )  # fmt: skip
        assert summary["symmetric_ids"] == []
    assert "lists no symmetries" in capsys.readouterr().err
    reader = LinemodGenerator(str(tmp_path / "linemod"), object_id=9, train=True, input_size=128)
    assert reader.size() == 1 and (tmp_path / "occlusion" / "data" / "02" / "merged_masks").is_dir()
    summary = synthesize.main(
        ["--out", str(tmp_path / "sym"), "--models", str(models), "--object-ids", "1,9", "--symmetric-ids", "9",
         "--num-images", "2", "--width", "320", "--height", "240", "--quiet"]
    )  # fmt: skip
    info = json.loads((tmp_path / "sym" / "models" / "models_info.json").read_text())
    assert summary["symmetric_ids"] == [9] and "symmetries_continuous" in info["9"]


def test_uncoloured_model_gets_object_color_and_backgrounds_and_photo_effects(tmp_path):
    models = _models_dir(tmp_path / "models", {3: _cube()})
    photos = tmp_path / "photos"
    photos.mkdir()
    cv2.imwrite(str(photos / "wall.png"), np.full((50, 900, 3), (0, 255, 0), np.uint8))  # BGR green, odd size
    (photos / "notes.txt").write_text("not an image")
    common = {"num_images": 1, "width": 160, "height": 120, "seed": 1, "models_dir": str(models),
              "backgrounds_dir": str(photos), "min_depth": 500.0, "max_depth": 700.0, "occlusion": 0.0}
    synthesize.synthesize(tmp_path / "plain", object_color=(0, 0, 255), **common)
    image = cv2.imread(str(next((tmp_path / "plain").glob("*/000000/rgb/*.png"))))[..., ::-1]
    background = np.all(image == (0, 255, 0), axis=-1)
    assert 0.5 < background.mean() < 1.0  # the user's green photo behind the object
    object_pixels = image[~background]
    assert object_pixels[:, 2].mean() > 2 * object_pixels[:, 0].mean()  # blue object colour
    synthesize.synthesize(tmp_path / "effects", lighting="varied", blur=2.0, noise=5.0, **common)
    effects = cv2.imread(str(next((tmp_path / "effects").glob("*/000000/rgb/*.png"))))[..., ::-1]
    assert np.all(effects == (0, 255, 0), axis=-1).mean() < 0.5  # noise touches the background too


def test_metres_model_warns_and_model_scale_converts(tmp_path, capsys):
    points, faces = _cube(size=0.1)
    models = _models_dir(tmp_path / "models", {1: (points, faces)})
    load_user_objects(models)
    warning = capsys.readouterr().err
    assert "obj_000001.ply" in warning and "probably in metres" in warning and "--model-scale 1000" in warning
    objects = load_user_objects(models, model_scale=1000.0)
    assert "probably in metres" not in capsys.readouterr().err
    assert objects[0].diameter == pytest.approx(100.0 * np.sqrt(3)) and objects[0].mesh.points.max() == pytest.approx(50)


def test_ply_without_faces_is_named(tmp_path, capsys):
    models = _models_dir(tmp_path / "models", {1: _cube()})
    write_ply(models / "obj_000001.ply", _cube()[0])  # a point cloud
    line = _error_line(capsys, ["--out", str(tmp_path / "out"), "--models", str(models)])
    assert "obj_000001.ply" in line and "no faces" in line


def test_ply_with_nan_vertices_is_named(tmp_path, capsys):
    points, faces = _cube()
    points = points.copy()
    points[3] = np.nan
    models = _models_dir(tmp_path / "models", {7: (points, faces)})
    line = _error_line(capsys, ["--out", str(tmp_path / "out"), "--models", str(models)])
    assert "obj_000007.ply" in line and "NaN" in line and "vertex 3" in line


def test_models_info_entry_without_its_ply_is_named(tmp_path, capsys):
    models = _models_dir(tmp_path / "models", {1: _cube()}, extra_info=[4])
    line = _error_line(capsys, ["--out", str(tmp_path / "out"), "--models", str(models)])
    assert "models_info.json" in line and "object 4" in line and "obj_000004.ply" in line


def test_background_folder_without_a_readable_image_is_named(tmp_path, capsys):
    models = _models_dir(tmp_path / "models", {1: _cube()})
    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "broken.jpg").write_bytes(b"not a jpeg")
    line = _error_line(capsys, ["--out", str(tmp_path / "out"), "--models", str(models), "--backgrounds", str(photos)])
    assert str(photos) in line and "no readable image" in line


def test_model_larger_than_the_view_names_the_depths_that_fit(tmp_path, capsys):
    models = _models_dir(tmp_path / "models", {1: _cube(size=400.0)})
    argv = ["--out", str(tmp_path / "out"), "--models", str(models), "--width", "128", "--height", "96",
            "--min-depth", "300", "--max-depth", "500", "--num-images", "1", "--quiet"]  # fmt: skip
    line = _error_line(capsys, argv)
    camera = synthesize.camera_matrix_for(128, 96)
    needed = int(np.ceil(fitting_depth(400.0 * np.sqrt(3), camera, 128, 96)))
    assert "obj_000001.ply" in line and "larger than the 128x96 view" in line and f"from a depth of {needed} mm" in line
    # The depths the message offers do render.
    synthesize.main(argv[:-5] + ["--min-depth", str(needed), "--max-depth", str(2 * needed), "--num-images", "1", "--quiet"])


def test_model_options_need_models(tmp_path, capsys):
    with pytest.raises(SystemExit):
        synthesize.main(["--out", str(tmp_path), "--object-ids", "1"])
    with pytest.raises(SystemExit):
        synthesize.main(["--out", str(tmp_path), "--models", str(tmp_path), "--num-objects", "2"])
    help_text = _help(capsys)
    for option in ("--models", "--backgrounds", "--lighting", "--blur", "--noise", "--model-scale", "--symmetric-ids"):
        assert option in help_text
    assert "textures and UV" in help_text


def _help(capsys):
    capsys.readouterr()
    with pytest.raises(SystemExit):
        synthesize.main(["--help"])
    return " ".join(capsys.readouterr().out.split())
