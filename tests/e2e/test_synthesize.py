"""synthesize.py: layouts parsed independently of the readers, masks checked against
cv2.projectPoints of the written poses, renderer checked against cv2.fillConvexPoly."""

import json
import pathlib

import cv2
import numpy as np
import plyfile
import pytest
import yaml

import synthesize

WIDTH, HEIGHT = 192, 144
NUM_IMAGES = 4
SMALL = {"num_images": NUM_IMAGES, "width": WIDTH, "height": HEIGHT, "train_fraction": 0.25}
INSIDE_FRACTION = 0.95
BOX_TOLERANCE_PX = 3


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """One small dataset per layout (bop with two instances of every object)."""
    root = tmp_path_factory.mktemp("synthetic")
    made = {}
    for layout in synthesize.LAYOUTS:
        extra = {"instances_per_object": 2} if layout == "bop" else {}
        summary = synthesize.synthesize(root / layout, layout=layout, num_objects=3, seed=7, **SMALL, **extra)
        made[layout] = (root / layout, summary)
    return made


def _read_png(path):
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image is not None, f"cannot read {path}"
    return image


def _ply_points(path):
    vertices = plyfile.PlyData.read(str(path))["vertex"].data
    return np.stack([vertices["x"], vertices["y"], vertices["z"]], -1).astype(np.float64)


def _camera(cam_k):
    return np.asarray(cam_k, dtype=np.float64).reshape(3, 3)


def _check_projection(points, rotation_row_major, translation, camera_matrix, mask, box_xywh):
    """Projected model points land in the (1 px dilated) mask; boxes agree within 3 px."""
    rotation = np.asarray(rotation_row_major, dtype=np.float64).reshape(3, 3)
    rvec, _ = cv2.Rodrigues(rotation)
    uv, _ = cv2.projectPoints(points, rvec, np.asarray(translation, dtype=np.float64), camera_matrix, None)
    uv = uv.reshape(-1, 2)
    pixels = np.rint(uv).astype(int)
    height, width = mask.shape
    assert np.all((pixels >= 0) & (pixels < [width, height])), "object leaves the image"
    dilated = cv2.dilate((mask > 0).astype(np.uint8), np.ones((3, 3), np.uint8))
    inside = dilated[pixels[:, 1], pixels[:, 0]] > 0
    assert inside.mean() >= INSIDE_FRACTION
    ys, xs = np.nonzero(mask)
    mask_box = np.array([xs.min(), ys.min(), xs.max(), ys.max()])
    projected_box = np.concatenate([uv.min(0), uv.max(0)])
    assert np.abs(mask_box - projected_box).max() <= BOX_TOLERANCE_PX
    x, y, w, h = box_xywh
    np.testing.assert_array_equal(mask_box, [x, y, x + w, y + h])


# --- determinism ---------------------------------------------------------------------------


def _tree(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(pathlib.Path(root).rglob("*")) if p.is_file()}


@pytest.mark.parametrize("layout", ["occlusion", "bop"])
def test_same_seed_gives_identical_files_and_another_seed_differs(tmp_path, layout):
    options = {"layout": layout, "num_objects": 2, "num_images": 2, "width": 128, "height": 96}
    synthesize.synthesize(tmp_path / "a", seed=3, **options)
    synthesize.synthesize(tmp_path / "b", seed=3, **options)
    synthesize.synthesize(tmp_path / "c", seed=4, **options)
    first, second, other = _tree(tmp_path / "a"), _tree(tmp_path / "b"), _tree(tmp_path / "c")
    assert first.keys() == second.keys()
    assert all(first[name] == second[name] for name in first)
    # Splits differ between seeds, so compare images by file name across split folders.
    images = {pathlib.Path(name).name: data for name, data in first.items() if "/rgb/" in name}
    other_images = {pathlib.Path(name).name: data for name, data in other.items() if "/rgb/" in name}
    assert len(images) == 2 and images.keys() == other_images.keys()
    assert all(images[name] != other_images[name] for name in images)


# --- linemod and occlusion layouts -----------------------------------------------------------


def test_linemod_layout_files_keys_and_projection(datasets):
    root, summary = datasets["linemod"]
    assert not (root / "data" / "02").exists()
    models_info = yaml.safe_load((root / "models" / "models_info.yml").read_text())
    object_ids = sorted(models_info)
    assert object_ids == [1, 5, 6]
    for object_id in object_ids:
        assert set(models_info[object_id]) == {"diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"}
        folder = root / "data" / f"{object_id:02d}"
        gt = yaml.safe_load((folder / "gt.yml").read_text())
        info = yaml.safe_load((folder / "info.yml").read_text())
        train = (folder / "train.txt").read_text().split()
        test = (folder / "test.txt").read_text().split()
        assert all(len(name) == 4 for name in train + test)
        assert sorted(int(name) for name in train + test) == list(range(NUM_IMAGES))
        assert [int(name) for name in train] == summary["train_ids"] and len(train) == 1
        points = _ply_points(root / "models" / f"obj_{object_id:02d}.ply")
        assert 50 <= models_info[object_id]["diameter"] <= 250
        assert np.allclose(points.min(0), [models_info[object_id][f"min_{a}"] for a in "xyz"], atol=1e-3)
        for image_id in range(NUM_IMAGES):
            (entry,) = gt[image_id]
            assert set(entry) == {"cam_R_m2c", "cam_t_m2c", "obj_bb", "obj_id"} and entry["obj_id"] == object_id
            assert set(info[image_id]) == {"cam_K", "depth_scale"}
            mask = _read_png(folder / "mask" / f"{image_id:04d}.png")
            visible = _read_png(folder / "mask_visib" / f"{image_id:04d}.png")
            rgb = _read_png(folder / "rgb" / f"{image_id:04d}.png")
            assert rgb.shape == (HEIGHT, WIDTH, 3) and mask.shape == (HEIGHT, WIDTH)
            assert set(np.unique(mask)) == {0, 255} and set(np.unique(visible)) <= {0, 255}
            assert np.all(mask[visible > 0] > 0)
            assert (visible > 0).sum() >= 0.5 * (mask > 0).sum()
            rotation = np.reshape(entry["cam_R_m2c"], (3, 3))
            np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
            _check_projection(
                points, entry["cam_R_m2c"], entry["cam_t_m2c"], _camera(info[image_id]["cam_K"]), mask, entry["obj_bb"]
            )


def test_linemod_text_formats_match_the_real_sample(datasets):
    root, _ = datasets["linemod"]
    gt_lines = (root / "data" / "01" / "gt.yml").read_text().splitlines()
    assert gt_lines[0] == "0:"
    assert gt_lines[1].startswith("- cam_R_m2c: [") and gt_lines[2].startswith("  cam_t_m2c: [")
    assert len(gt_lines[1].split("[")[1].split(",")[0].split(".")[1]) == 8  # %.8f as in Linemod
    info_lines = (root / "data" / "01" / "info.yml").read_text().splitlines()
    scale = WIDTH / 640
    assert (
        info_lines[1]
        == f"  cam_K: [{572.4114 * scale!r}, 0.0, {325.2611 * scale!r}, 0.0, {573.57043 * scale!r}, {242.04899 * scale!r}, 0.0, 0.0, 1.0]"
    )
    assert info_lines[2] == "  depth_scale: 1.0"
    assert (root / "models" / "models_info.yml").read_text().startswith("1: {diameter: ")


def test_occlusion_layout_merged_masks_valid_poses_and_gt(datasets):
    root, summary = datasets["occlusion"]
    folder = root / "data" / "02"
    objects = {int(k): v for k, v in json.loads((root / "models" / "objects.json").read_text()).items()}
    assert sorted(objects) == [1, 5, 6]
    assert [k for k, v in objects.items() if v["symmetric"]] == summary["symmetric_ids"] == [5]
    values = [v["mask_value"] for v in objects.values()]
    assert len(set(values)) == 3 and 0 not in values
    gt = yaml.safe_load((folder / "gt.yml").read_text())
    info = yaml.safe_load((folder / "info.yml").read_text())
    for object_id, entry in objects.items():
        poses = sorted((folder / "valid_poses" / entry["name"]).glob("*.txt"), key=lambda p: int(p.stem))
        assert [int(p.read_text().splitlines()[-1]) for p in poses] == list(range(NUM_IMAGES))
    for image_id in range(NUM_IMAGES):
        merged = _read_png(folder / "merged_masks" / f"{image_id:04d}.png")
        assert sorted(e["obj_id"] for e in gt[image_id]) == [1, 5, 6]
        rgb = _read_png(folder / "rgb" / f"{image_id:04d}.png")
        assert rgb.tobytes() == _read_png(root / "data" / "01" / "rgb" / f"{image_id:04d}.png").tobytes()
        assert set(np.unique(merged)) <= {0, *values}
        for entry in gt[image_id]:
            object_id = entry["obj_id"]
            visible = _read_png(root / "data" / f"{object_id:02d}" / "mask_visib" / f"{image_id:04d}.png") > 0
            np.testing.assert_array_equal(merged == objects[object_id]["mask_value"], visible)
            full = _read_png(root / "data" / f"{object_id:02d}" / "mask" / f"{image_id:04d}.png")
            points = _ply_points(root / "models" / f"obj_{object_id:02d}.ply")
            _check_projection(
                points, entry["cam_R_m2c"], entry["cam_t_m2c"], _camera(info[image_id]["cam_K"]), full, entry["obj_bb"]
            )
    split = (folder / "train.txt").read_text().split() + (folder / "test.txt").read_text().split()
    assert sorted(int(s) for s in split) == list(range(NUM_IMAGES))


# --- bop layout ------------------------------------------------------------------------------


def test_bop_layout_files_keys_projection_and_instances(datasets):
    root, summary = datasets["bop"]
    camera = json.loads((root / "camera.json").read_text())
    assert set(camera) == {"cx", "cy", "depth_scale", "fx", "fy", "height", "width"}
    assert (camera["width"], camera["height"]) == (WIDTH, HEIGHT)
    models_info = json.loads((root / "models" / "models_info.json").read_text())
    assert sorted(int(k) for k in models_info) == [1, 5, 6]
    assert [int(k) for k, v in models_info.items() if "symmetries_continuous" in v] == [5]
    assert models_info["5"]["symmetries_continuous"] == [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
    targets = json.loads((root / "test_targets_bop19.json").read_text())
    assert {t["inst_count"] for t in targets} == {2}
    seen_ids = []
    for split in ("train", "test"):
        folder = root / split / "000000"
        scene_gt = json.loads((folder / "scene_gt.json").read_text())
        scene_camera = json.loads((folder / "scene_camera.json").read_text())
        scene_info = json.loads((folder / "scene_gt_info.json").read_text())
        assert scene_gt.keys() == scene_camera.keys() == scene_info.keys()
        seen_ids += [int(k) for k in scene_gt]
        for key, entries in scene_gt.items():
            image_id = int(key)
            assert (root / split / "000000" / "rgb" / f"{image_id:06d}.png").is_file()
            assert sorted(e["obj_id"] for e in entries) == [1, 1, 5, 5, 6, 6]
            camera_matrix = _camera(scene_camera[key]["cam_K"])
            full_masks, visible_masks = [], []
            for index, (entry, stats) in enumerate(zip(entries, scene_info[key])):
                assert set(entry) == {"cam_R_m2c", "cam_t_m2c", "obj_id"}
                assert set(stats) == {
                    "bbox_obj",
                    "bbox_visib",
                    "px_count_all",
                    "px_count_valid",
                    "px_count_visib",
                    "visib_fract",
                }
                full = _read_png(folder / "mask" / f"{image_id:06d}_{index:06d}.png") > 0
                visible = _read_png(folder / "mask_visib" / f"{image_id:06d}_{index:06d}.png") > 0
                assert stats["px_count_all"] == full.sum() and stats["px_count_visib"] == visible.sum()
                assert stats["visib_fract"] == pytest.approx(visible.sum() / full.sum()) and stats["visib_fract"] >= 0.5
                points = _ply_points(root / "models" / f"obj_{entry['obj_id']:06d}.ply")
                _check_projection(
                    points,
                    entry["cam_R_m2c"],
                    entry["cam_t_m2c"],
                    camera_matrix,
                    full.astype(np.uint8),
                    stats["bbox_obj"],
                )
                full_masks.append(full)
                visible_masks.append(visible)
            _check_instances_apart(entries, full_masks, visible_masks)
    assert sorted(seen_ids) == list(range(NUM_IMAGES))
    assert sorted(summary["train_ids"]) == sorted(
        int(k) for k in json.loads((root / "train" / "000000" / "scene_gt.json").read_text())
    )


def _check_instances_apart(entries, full_masks, visible_masks):
    """Two instances of one object: separate entries, different poses, distinct masks."""
    visible_total = np.sum(visible_masks, axis=0)
    assert visible_total.max() <= 1, "visible masks overlap"
    for object_id in {e["obj_id"] for e in entries}:
        first, second = [i for i, e in enumerate(entries) if e["obj_id"] == object_id]
        assert not np.allclose(entries[first]["cam_t_m2c"], entries[second]["cam_t_m2c"])
        assert not np.array_equal(full_masks[first], full_masks[second])
        assert visible_masks[first].any() and visible_masks[second].any()


# --- objects and renderer ---------------------------------------------------------------------


def test_objects_are_closed_outward_and_one_is_symmetric():
    objects = synthesize.make_objects(6, np.random.default_rng(0))
    assert [obj.object_id for obj in objects] == [1, 5, 6, 8, 9, 10]
    assert [obj.symmetric for obj in objects] == [False, True, False, False, False, True]
    for obj in objects:
        mesh = obj.mesh
        assert 100 <= len(mesh.points) <= 2500
        corners = mesh.points[mesh.faces]
        # Divergence theorem: a closed, outward-wound mesh has positive signed volume.
        signed_volume = np.einsum("fi,fi->f", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])).sum() / 6
        assert signed_volume > 0
        face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        vertex_normal_sum = mesh.normals[mesh.faces].sum(1)
        big = np.linalg.norm(face_normals, axis=1) > 1e-9
        assert np.all(np.einsum("fk,fk->f", face_normals[big], vertex_normal_sum[big]) > 0)
        extent = mesh.points.max(0) + mesh.points.min(0)
        np.testing.assert_allclose(extent, 0, atol=1e-9)  # centred on its bounding box


def _render_single(obj, rotation, translation, camera_matrix, width=160, height=120):
    background = np.zeros((height, width, 3), np.uint8)
    light = np.array([0.0, 0.0, -1.0])
    return synthesize.render(
        [obj.mesh], rotation[None], translation[None], camera_matrix, width, height, background, light
    )


def test_symmetric_object_looks_the_same_after_a_turn_about_z():
    objects = synthesize.make_objects(2, np.random.default_rng(1))
    camera_matrix = synthesize.camera_matrix_for(160, 120)
    rotation = cv2.Rodrigues(np.array([0.9, -0.4, 0.3]))[0]
    quarter_turn = cv2.Rodrigues(np.array([0.0, 0.0, np.pi / 2]))[0]
    translation = np.array([0.0, 0.0, 500.0])
    mug, vase = objects
    assert not mug.symmetric and vase.symmetric
    base = _render_single(vase, rotation, translation, camera_matrix)
    turned = _render_single(vase, rotation @ quarter_turn, translation, camera_matrix)
    assert np.abs(base.image.astype(int) - turned.image.astype(int)).max() <= 2
    base = _render_single(mug, rotation, translation, camera_matrix)
    turned = _render_single(mug, rotation @ quarter_turn, translation, camera_matrix)
    assert (base.masks != turned.masks).sum() > 0.05 * base.masks.sum()


def test_box_silhouette_matches_fill_convex_poly_and_depth_order():
    """A convex box's silhouette is the convex hull of its projected vertices (independent
    cv2 reference); the nearer of two overlapping boxes stays fully visible."""
    rng = np.random.default_rng(0)
    colors = [np.array([200.0, 100.0, 50.0])] * 6
    box = synthesize._box((0, 0, 0), (30.0, 20.0, 40.0), colors, ["ramp"], 4, rng)
    width, height = 320, 240
    camera_matrix = synthesize.camera_matrix_for(width, height)
    rotation = cv2.Rodrigues(np.array([0.5, 0.7, -0.2]))[0]
    near, far = np.array([5.0, 0.0, 400.0]), np.array([-15.0, 5.0, 550.0])
    background = np.zeros((height, width, 3), np.uint8)
    light = np.array([0, 0, -1.0])
    result = synthesize.render(
        [box, box], np.stack([rotation] * 2), np.stack([far, near]), camera_matrix, width, height, background, light
    )
    for mask, translation in zip(result.masks, (far, near)):
        uv, _ = cv2.projectPoints(box.points, cv2.Rodrigues(rotation)[0], translation, camera_matrix, None)
        hull = cv2.convexHull(uv.reshape(-1, 2).astype(np.float32))
        reference = np.zeros((height, width), np.uint8)
        cv2.fillConvexPoly(reference, np.rint(hull).astype(np.int32), 1)
        # Only pixels on the hull boundary may differ (sub-pixel rounding).
        boundary = cv2.dilate(reference, np.ones((3, 3), np.uint8)) - cv2.erode(reference, np.ones((3, 3), np.uint8))
        differ = mask != (reference > 0)
        assert np.all(boundary[differ] > 0)
        assert differ.sum() < 0.1 * reference.sum()
    far_mask, near_mask = result.masks
    assert (far_mask & near_mask).sum() > 100, "the test boxes must overlap"
    np.testing.assert_array_equal(result.visible_masks[1], near_mask)
    np.testing.assert_array_equal(result.visible_masks[0], far_mask & ~near_mask)
    assert np.all(result.image[near_mask] > 0) and np.all(result.image[~(near_mask | far_mask)] == 0)


def test_lambertian_shading_follows_the_light():
    """A face turned towards the light is brighter than one turned away (n . l)."""
    rng = np.random.default_rng(0)
    colors = [np.array([200.0, 200.0, 200.0])] * 6
    box = synthesize._box((0, 0, 0), (30.0, 30.0, 30.0), colors, ["ramp"], 2, rng)
    box.colors[:] = 200  # plain colour: only the lighting varies
    camera_matrix = synthesize.camera_matrix_for(160, 120)
    rotation = np.eye(3)
    translation = np.array([0.0, 0.0, 400.0])
    background = np.zeros((120, 160, 3), np.uint8)
    facing = synthesize.render(
        [box],
        rotation[None],
        translation[None],
        camera_matrix,
        160,
        120,
        background,
        np.array([0, 0, -1.0]),
        ambient=0.2,
    )
    grazing_light = np.array([1.0, 0.0, -1.0]) / np.sqrt(2)
    grazing = synthesize.render(
        [box], rotation[None], translation[None], camera_matrix, 160, 120, background, grazing_light, ambient=0.2
    )
    center = facing.image[60, 80].astype(float)
    np.testing.assert_allclose(center, 200.0, atol=1)  # ambient + (1 - ambient) * 1
    np.testing.assert_allclose(grazing.image[60, 80].astype(float), 200 * (0.2 + 0.8 / np.sqrt(2)), atol=1)


# --- options and errors -----------------------------------------------------------------------


def test_split_fraction_and_camera_option(tmp_path):
    summary = synthesize.synthesize(
        tmp_path, layout="linemod", num_objects=1, num_images=10, width=128, height=96,
        train_fraction=0.3, camera=(150.0, 151.0, 64.0, 48.0),
    )  # fmt: skip
    assert len(summary["train_ids"]) == 3 and len(summary["test_ids"]) == 7
    info = yaml.safe_load((tmp_path / "data" / "01" / "info.yml").read_text())
    assert info[0]["cam_K"] == [150.0, 0.0, 64.0, 0.0, 151.0, 48.0, 0.0, 0.0, 1.0]
    assert len(synthesize.split_image_ids(20, 0.15, np.random.default_rng(0))) == 3


def _rotation_x(degrees):
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rotation_z(degrees):
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _angles_to(rotations, reference):
    """Geodesic angles in degrees, from the trace of R_ref^T R."""
    traces = np.einsum("ij,nij->n", reference, rotations)
    return np.degrees(np.arccos(np.clip((traces - 1.0) / 2.0, -1.0, 1.0)))


def test_max_rotation_keeps_poses_near_the_upright_canonical_view(tmp_path):
    # The canonical view, built by hand: 115° about the camera x axis after 30° about the model z.
    canonical = _rotation_x(115.0) @ _rotation_z(30.0)
    np.testing.assert_allclose(synthesize.CANONICAL_ROTATION.as_matrix(), canonical, atol=1e-12)
    # Its model z axis points up in the image (-y) and towards the camera (-z): the top is seen.
    assert canonical[1, 2] < -0.85 and canonical[2, 2] < -0.3
    limit = 30.0
    synthesize.synthesize(
        tmp_path / "near", layout="occlusion", num_objects=3, num_images=20, width=160, height=120,
        min_depth=500, max_depth=700, max_rotation_deg=limit, seed=3,
    )  # fmt: skip
    gt = yaml.safe_load((tmp_path / "near" / "data" / "02" / "gt.yml").read_text())
    rotations = np.array([np.reshape(e["cam_R_m2c"], (3, 3)) for entries in gt.values() for e in entries])
    assert len(rotations) == 60
    angles = _angles_to(rotations, canonical)
    assert angles.max() <= limit + 1e-4
    # Rotation vectors uniform in the ball: the median angle is limit * 0.5^(1/3) = 23.8°.
    assert 18.0 < np.median(angles) < 28.0
    # Without the option the rotations cover SO(3) (uniform: median angle about 126°).
    synthesize.synthesize(
        tmp_path / "all", layout="occlusion", num_objects=3, num_images=20, width=160, height=120,
        min_depth=500, max_depth=700, seed=3,
    )  # fmt: skip
    gt = yaml.safe_load((tmp_path / "all" / "data" / "02" / "gt.yml").read_text())
    rotations = np.array([np.reshape(e["cam_R_m2c"], (3, 3)) for entries in gt.values() for e in entries])
    assert np.median(_angles_to(rotations, canonical)) > 90.0
    with pytest.raises(ValueError, match="max_rotation_deg"):
        synthesize.synthesize(tmp_path / "bad", max_rotation_deg=200.0)


def test_main_writes_dataset_and_prints_summary(tmp_path, capsys):
    summary = synthesize.main(
        [
            "--out",
            str(tmp_path),
            "--layout",
            "bop",
            "--num-objects",
            "2",
            "--num-images",
            "2",
            "--width",
            "128",
            "--height",
            "96",
        ]
    )
    printed = capsys.readouterr().out
    assert "symmetric" in printed and "train 1, test 1" in printed
    assert summary["symmetric_ids"] == [5] and (tmp_path / "camera.json").is_file()
    with pytest.raises(SystemExit) as error:
        synthesize.main(["--help"])
    assert error.value.code == 0
    help_text = capsys.readouterr().out
    for option in ("--layout", "--num-objects", "--instances-per-object", "--camera", "--occlusion", "--min-visible",
                   "--max-rotation-deg"):
        assert option in help_text


def test_bad_options_raise_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="instances_per_object"):
        synthesize.synthesize(tmp_path / "a", layout="linemod", instances_per_object=2)
    with pytest.raises(ValueError, match="layout"):
        synthesize.synthesize(tmp_path / "b", layout="ycb")
    with pytest.raises(SystemExit):
        synthesize.main(["--out", str(tmp_path / "c"), "--camera", "1,2,3"])
    with pytest.raises(RuntimeError, match="could not place"):
        synthesize.synthesize(
            tmp_path / "d", num_objects=1, num_images=1, width=64, height=48, min_depth=50, max_depth=60
        )


def test_the_python_api_refuses_an_image_without_pixels(tmp_path):
    for width, height in ((0, 120), (160, -50)):
        with pytest.raises(ValueError, match=f"width and height must be whole numbers of pixels >= 1, got {width}, {height}"):
            synthesize.synthesize(tmp_path / "none", num_images=1, width=width, height=height)
    assert not (tmp_path / "none").exists()


def _cube_models(path, vertex_scale, diameter_scale):
    """A 100 mm cube as obj_000001.ply with its vertices times ``vertex_scale`` and a models_info.json
    whose diameter (the cube's, 100·√3 mm) is times ``diameter_scale``."""
    from generators.object_models import write_ply

    mesh = synthesize._box((0, 0, 0), (50.0,) * 3, [(200, 50, 50)] * 6, ["ramp"], 2, np.random.default_rng(0))
    path.mkdir()
    write_ply(path / "obj_000001.ply", mesh.points * vertex_scale, mesh.faces)
    diameter = 100.0 * np.sqrt(3) * diameter_scale
    box = {f"min_{axis}": -50.0 * diameter_scale for axis in "xyz"} | {f"size_{axis}": 100.0 * diameter_scale
                                                                        for axis in "xyz"}  # fmt: skip
    (path / "models_info.json").write_text(json.dumps({"1": {"diameter": diameter, **box}}))
    return path, diameter


def test_a_model_in_micrometres_is_named_with_its_diameter_and_the_model_scale_that_fixes_it(tmp_path, capsys):
    small = ["--num-images", "1", "--width", "160", "--height", "120", "--quiet"]
    # The PLY in micrometres, its models_info in mm: the two disagree 1000 times.
    mixed, diameter = _cube_models(tmp_path / "mixed", 1000.0, 1.0)
    with pytest.raises(SystemExit):
        synthesize.main(["--out", str(tmp_path / "a"), "--models", str(mixed), *small])
    message = capsys.readouterr().err.strip().splitlines()[-1]
    assert str(mixed / "obj_000001.ply") in message and str(mixed / "models_info.json") in message
    assert f"diameter {diameter:.6g} mm: 1000 times larger" in message and "--model-scale 0.001" in message
    # Both in micrometres: a diameter of 173 m, and the scale that brings it back to 173.2 mm.
    micro, diameter = _cube_models(tmp_path / "micro", 1000.0, 1000.0)
    with pytest.raises(SystemExit):
        synthesize.main(["--out", str(tmp_path / "b"), "--models", str(micro), *small])
    message = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"diameter {diameter:.6g} mm (173 m) is huge" in message
    assert "--model-scale 0.001 makes it 173.2 mm" in message
    summary = synthesize.main(["--out", str(tmp_path / "c"), "--models", str(micro), "--model-scale", "0.001", *small])
    assert summary["objects"][0]["diameter"] == pytest.approx(100.0 * np.sqrt(3))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
