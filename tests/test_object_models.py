"""PLY and models_info loading, checked against the raw files and independent formulas."""
import json
import re

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from generators.object_models import (
    MODELS_INFO_KEYS,
    ModelFileError,
    load_models_info,
    load_ply,
    model_diameter,
    original_model_points,
    sample_model_points,
    write_ply,
)

ASCII_PLY = """ply
format ascii 1.0
element vertex 4
property float x
property float y
property float z
property uchar red
property uchar green
property uchar blue
element face 2
property list uchar int vertex_indices
end_header
0 0 0 255 0 0
1 0 0 0 255 0
0 2 0 0 0 255
0 0 3 10 20 30
3 0 1 2
4 0 1 2 3
"""


def _header_vertex_count(path):
    """Vertex count from the PLY header text, parsed without plyfile."""
    with open(path, "rb") as file:
        header = b""
        while not header.endswith(b"end_header\n") and not header.endswith(b"end_header\r\n"):
            line = file.readline()
            assert line, f"{path}: no end_header"
            header += line
    return int(re.search(rb"^element vertex (\d+)", header, re.MULTILINE).group(1))


def _model_paths(root):
    paths = sorted((root / "linemod_preprocessed" / "models").glob("*.ply"))
    paths += sorted((root / "bop" / "models").glob("*.ply"))
    return paths


def test_real_models_match_headers_and_models_info(lmo_sample):
    linemod_info = load_models_info(lmo_sample / "linemod_preprocessed" / "models" / "models_info.yml")
    bop_info = load_models_info(lmo_sample / "bop" / "models" / "models_info.json")
    assert sorted(linemod_info) == sorted(bop_info) == [1, 5, 6, 8, 9, 10, 11, 12]
    paths = _model_paths(lmo_sample)
    assert len(paths) == 16
    for path in paths:
        model = load_ply(path)
        object_id = int(re.search(r"obj_0*(\d+)\.ply$", path.name).group(1))
        info = (bop_info if "bop" in path.parts else linemod_info)[object_id]
        assert model["points"].shape == (_header_vertex_count(path), 3), path
        assert model["points"].dtype == np.float64
        assert model["colors"].dtype == np.uint8 and model["colors"].shape == model["points"].shape
        assert model["normals"].shape == model["points"].shape
        assert model["faces"].max() < len(model["points"])
        assert abs(model_diameter(model["points"]) - info["diameter"]) < 0.01 * info["diameter"], path
        extent = model["points"].max(axis=0) - model["points"].min(axis=0)
        np.testing.assert_allclose(extent, [info["size_x"], info["size_y"], info["size_z"]], rtol=0.01)


def test_ascii_ply_values_and_quad_fan(tmp_path):
    path = tmp_path / "tiny.ply"
    path.write_text(ASCII_PLY)
    model = load_ply(path)
    np.testing.assert_array_equal(model["points"], [[0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]])
    np.testing.assert_array_equal(model["colors"][3], [10, 20, 30])
    # The quad 0-1-2-3 becomes the fan (0, 1, 2), (0, 2, 3).
    np.testing.assert_array_equal(model["faces"], [[0, 1, 2], [0, 1, 2], [0, 2, 3]])
    assert model["normals"] is None


@pytest.mark.parametrize("binary", [True, False])
def test_write_ply_round_trip(tmp_path, binary):
    rng = np.random.default_rng(0)
    points = rng.normal(scale=50.0, size=(30, 3))
    normals = rng.normal(size=(30, 3))
    colors = rng.integers(0, 256, size=(30, 3), dtype=np.uint8)
    faces = rng.integers(0, 30, size=(12, 3))
    path = tmp_path / "round_trip.ply"
    write_ply(path, points, faces=faces, colors=colors, normals=normals, binary=binary)
    model = load_ply(path)
    np.testing.assert_allclose(model["points"], points.astype(np.float32), rtol=0, atol=0)
    np.testing.assert_allclose(model["normals"], normals.astype(np.float32), rtol=0, atol=0)
    np.testing.assert_array_equal(model["colors"], colors)
    np.testing.assert_array_equal(model["faces"], faces)
    assert _header_vertex_count(path) == 30


def test_truncated_ply_names_file(tmp_path):
    source = tmp_path / "full.ply"
    write_ply(source, np.arange(300, dtype=float).reshape(100, 3), faces=[[0, 1, 2]] * 50)
    truncated = tmp_path / "truncated.ply"
    truncated.write_bytes(source.read_bytes()[:-700])
    with pytest.raises(ModelFileError, match="truncated.ply"):
        load_ply(truncated)
    ascii_truncated = tmp_path / "ascii_truncated.ply"
    ascii_truncated.write_text(ASCII_PLY[: ASCII_PLY.index("0 2 0")])
    with pytest.raises(ModelFileError, match="ascii_truncated.ply"):
        load_ply(ascii_truncated)


def test_ply_without_xyz_names_file_and_property(tmp_path):
    path = tmp_path / "no_z.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n"
    )
    with pytest.raises(ModelFileError, match=r"no_z\.ply.*lacks property z"):
        load_ply(path)
    no_vertex = tmp_path / "no_vertex.ply"
    no_vertex.write_text("ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n1\n")
    with pytest.raises(ModelFileError, match=r"no_vertex\.ply.*'vertex'"):
        load_ply(no_vertex)


def test_missing_files_name_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="absent.ply"):
        load_ply(tmp_path / "absent.ply")
    with pytest.raises(FileNotFoundError, match="models_info.yml"):
        load_models_info(tmp_path / "models_info.yml")


def _info_entry(scale=1.0):
    return {key: scale * (index + 1.0) for index, key in enumerate(MODELS_INFO_KEYS)}


def test_models_info_yaml_and_json(tmp_path):
    yaml_path = tmp_path / "models_info.yml"
    yaml_path.write_text("1: {diameter: 10.5, min_x: -1, min_y: -2, min_z: -3, size_x: 2, size_y: 4, size_z: 6}\n")
    info = load_models_info(yaml_path)
    assert info == {1: {"diameter": 10.5, "min_x": -1.0, "min_y": -2.0, "min_z": -3.0,
                        "size_x": 2.0, "size_y": 4.0, "size_z": 6.0}}  # fmt: skip
    json_path = tmp_path / "models_info.json"
    json_path.write_text(json.dumps({"7": {**_info_entry(), "symmetries_discrete": [[1] * 16]}}))
    info = load_models_info(json_path)
    assert list(info) == [7]
    assert info[7]["size_z"] == 7.0 and info[7]["symmetries_discrete"] == [[1] * 16]


def test_models_info_missing_key_names_file_object_and_key(tmp_path):
    entry = _info_entry()
    del entry["size_y"]
    path = tmp_path / "models_info.json"
    path.write_text(json.dumps({"3": _info_entry(), "4": entry}))
    with pytest.raises(ModelFileError, match=r"models_info\.json.*object 4.*'size_y'"):
        load_models_info(path)


def test_models_info_malformed_names_file(tmp_path):
    path = tmp_path / "broken.yml"
    path.write_text("1: {diameter: 3, min_x: [\n")
    with pytest.raises(ModelFileError, match="broken.yml"):
        load_models_info(path)
    path = tmp_path / "broken.json"
    path.write_text('{"1": {"diameter": 3,}')
    with pytest.raises(ModelFileError, match="broken.json"):
        load_models_info(path)


def test_sample_model_points_is_deterministic_subset():
    points = np.random.default_rng(3).normal(size=(2000, 3))
    sample = sample_model_points(points, num_points=500, seed=0)
    assert sample.shape == (500, 3)
    np.testing.assert_array_equal(sample, sample_model_points(points.copy(), num_points=500, seed=0))
    assert not np.array_equal(sample, sample_model_points(points, num_points=500, seed=1))
    # Distinct rows, each one a vertex of the model.
    rows = {tuple(row) for row in sample}
    assert len(rows) == 500 and rows <= {tuple(row) for row in points}


def test_sample_model_points_repeats_small_models():
    points = np.arange(21, dtype=float).reshape(7, 3)
    sample = sample_model_points(points, num_points=500)
    assert sample.shape == (500, 3)
    assert {tuple(row) for row in sample} == {tuple(row) for row in points}


def test_original_model_points_take_every_step_th_vertex():
    """Hand-worked: 12,655 vertices (obj_08) -> step 12655 // 500 - 1 = 24, rows 0, 24, ..., 11976."""
    points = np.arange(12_655 * 3, dtype=float).reshape(-1, 3)
    chosen = original_model_points(points, 500)
    np.testing.assert_array_equal(chosen, points[np.arange(500) * 24])
    # 1,499 vertices: step 1499 // 500 - 1 = 1 (never 0): the first 500, in file order.
    np.testing.assert_array_equal(original_model_points(points[:1499], 500), points[:500])
    # Exactly 500: all of them, as they are.
    np.testing.assert_array_equal(original_model_points(points[:500], 500), points[:500])
    # Fewer than 500: every vertex kept, cyclically repeated (the original pads with zeros instead).
    few = original_model_points(points[:7], 500)
    assert few.shape == (500, 3) and {tuple(row) for row in few} == {tuple(row) for row in points[:7]}
    with pytest.raises(ValueError, match="num_points"):
        original_model_points(points, 0)


def test_original_model_points_equal_the_original_fixture(lmo_sample):
    """The 500 points the original's transformation loss got for obj_08 (fixture batch.npz)."""
    fixture = lmo_sample.parent / "original_training" / "batch.npz"
    if not fixture.is_file():
        pytest.skip(f"original training fixture not found at {fixture.parent}")
    points = load_ply(lmo_sample / "linemod_preprocessed" / "models" / "obj_08.ply")["points"]
    expected = np.load(fixture)["model_3d_points"][0]
    np.testing.assert_array_equal(original_model_points(points, 500).astype(np.float32), expected)


def test_model_diameter_matches_brute_force():
    rng = np.random.default_rng(5)
    points = rng.normal(size=(400, 3)) * [30.0, 10.0, 5.0]
    assert model_diameter(points) == pytest.approx(pdist(points).max(), rel=1e-12)
    flat = np.c_[rng.normal(size=(50, 2)), np.zeros(50)]
    assert model_diameter(flat) == pytest.approx(pdist(flat).max(), rel=1e-12)
    assert model_diameter(np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]])) == pytest.approx(5.0)
