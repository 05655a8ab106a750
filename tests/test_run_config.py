"""run_config.RunConfig: the current format, the older one, and corrupted files naming file and key."""
import json

import pytest

import runtime
import train
from core import run_config
from core.run_config import RunConfig, RunConfigError
from training import recipes

# What train.py wrote before the version key (a real file of that format, from make demo).
VERSION_1_FILE = {
    "phi": 0, "input_size": 256, "num_classes": 3, "class_names": ["mug", "vase", "lblock"],
    "object_ids": [1, 2, 3], "symmetric": [False, True, False], "diameters": [90.5, 120.25, 70.0],
    "models_info_path": "/data/models/models_info.yml", "translation_scale": 1000.0, "score_threshold": 0.5,
    "dataset_type": "occlusion", "dataset_path": "/data", "object_id": None, "monitor": "ADD(-S)",
    "best_checkpoint": "phi_0_occlusion_best_ADD(-S).weights.h5", "last_checkpoint": "last.weights.h5",
    "recipe": "cpu-demo", "original_bifpn_outputs": False, "conventions": "original",
}  # fmt: skip


def _write(folder, data):
    path = folder / run_config.FILENAME
    path.write_text(json.dumps(data))
    return path


def test_current_format_round_trips_every_field(tmp_path):
    config = RunConfig.from_dict(VERSION_1_FILE, "old.json")
    written = config.replace(precision="bf16").write(tmp_path / run_config.FILENAME)
    data = json.loads((tmp_path / run_config.FILENAME).read_text())
    # Version 2 writes every field (optional ones as null) and the version, never the path.
    assert data["version"] == 2 and data["precision"] == "bf16" and data["converted_from"] is None
    assert "path" not in data and set(data) == set(VERSION_1_FILE) | {"version", "precision", "converted_from"}
    again = RunConfig.read(written)
    assert again == config.replace(precision="bf16") and again.path == str(tmp_path / run_config.FILENAME)
    assert (again.class_names, again.symmetric, again.diameters) == (["mug", "vase", "lblock"],
                                                                     [False, True, False], [90.5, 120.25, 70.0])


def test_older_format_loads_with_the_defaults():
    old = RunConfig.from_dict(VERSION_1_FILE, "old.json")
    assert (old.version, old.phi, old.input_size, old.recipe, old.monitor) == (2, 0, 256, "cpu-demo", "ADD(-S)")
    # A hand-written file with only φ and the class count: the φ=0 input 512 (paper Table 1 / EfficientDet
    # D0), the original's translation scale 1000 and score threshold 0.5, no object metadata.
    minimal = RunConfig.from_dict({"phi": 0, "num_classes": 8}, "minimal.json")
    assert (minimal.input_size, minimal.translation_scale, minimal.score_threshold) == (512, 1000.0, 0.5)
    assert minimal.class_names is None and minimal.original_bifpn_outputs is False
    assert RunConfig.from_dict({"phi": 3, "num_classes": 1}, "x.json").input_size == 896


@pytest.mark.parametrize("change, message", [
    ({"version": 2}, r"info.json: missing keys 'converted_from', 'precision' \(a version 2 file needs every"),  # version 2 needs every field
    ({"phi": "0"}, r"info.json: phi = '0'; expected an integer"),
    ({"num_classes": True}, r"info.json: num_classes = True; expected an integer"),
    ({"symmetric": [0, 1, 0]}, r"info.json: symmetric = \[0, 1, 0\]; expected a list of true/false"),
    ({"score_threshold": "0.5"}, r"info.json: score_threshold = '0.5'; expected a number"),
    ({"class_names": ["mug"]}, r"info.json: class_names has 1 entries for num_classes = 3"),
    ({"score_treshold": 0.3}, r"info.json: unknown key 'score_treshold' \(did you mean 'score_threshold'\?\)"),
    ({"conventions": "keras-retinanet"}, r"info.json: conventions = 'keras-retinanet'"),
    ({"version": 7}, r"info.json: version = 7"),
])  # fmt: skip
def test_corrupted_file_names_file_and_key(change, message):
    with pytest.raises(RunConfigError, match=message):
        RunConfig.from_dict({**VERSION_1_FILE, **change}, "info.json")


def test_missing_required_key_of_the_older_format():
    with pytest.raises(RunConfigError, match=r"old.json: missing key 'num_classes'"):
        RunConfig.from_dict({"phi": 0}, "old.json")


def test_commands_report_the_file_and_key(tmp_path):
    """runtime.read_run_config (what evaluate, inference, export and benchmark call) names both."""
    weights = tmp_path / "model.weights.h5"
    weights.write_bytes(b"")
    path = _write(tmp_path, {**VERSION_1_FILE, "input_size": "256"})
    with pytest.raises(runtime.ModelLoadError, match=rf"{path}: input_size = '256'; expected an integer"):
        runtime.read_run_config(weights)
    path.write_text("{not json")
    with pytest.raises(runtime.ModelLoadError, match=rf"{path}: not valid JSON"):
        runtime.read_run_config(weights)
    path.unlink()
    assert runtime.read_run_config(weights) is None


def test_export_copy_upgrades_an_older_file(tmp_path):
    source = tmp_path / "run"
    source.mkdir()
    _write(source, {"phi": 0, "num_classes": 2, "score_threshold": 0.3})
    (source / "m.weights.h5").write_bytes(b"")
    export = tmp_path / "export"
    export.mkdir()
    written = runtime.copy_training_info(source / "m.weights.h5", export / "model.xml", precision="int8")
    with open(written, encoding="utf-8") as file:
        data = json.load(file)
    assert data["version"] == 2 and data["precision"] == "int8" and data["score_threshold"] == 0.3
    assert data["input_size"] == 512
    # An existing file beside the export is never replaced.
    assert runtime.copy_training_info(source / "m.weights.h5", export / "model.xml") is None


def test_cross_check_names_both_sides():
    config = RunConfig.from_dict(VERSION_1_FILE, "run/training_info.json")
    config.cross_check(phi=0, num_classes=None)
    with pytest.raises(RunConfigError, match=r"run/training_info.json says num_classes = 3, but 8 was asked for"):
        config.cross_check(num_classes=8)


def test_every_recipe_key_is_an_option_with_a_valid_value():
    parser = train.build_parser()  # validates the shipped recipes
    for bad, message in [
        ({"lrr": 1e-3}, r"recipe 'bad': 'lrr' is not an option of train.py"),
        ({"epochs": "14"}, r"recipe 'bad': epochs = '14'; expected int"),
        ({"epochs": 1.5}, r"recipe 'bad': epochs = 1.5; expected int"),
        ({"no_freeze_bn": 1}, r"recipe 'bad': no_freeze_bn = 1; the flag takes True or False"),
        ({"lr_schedule": "step"}, r"recipe 'bad': lr_schedule = 'step'; choose from \['plateau', 'cosine'\]"),
    ]:
        with pytest.raises(recipes.RecipeError, match=message):
            recipes.validate_recipes(parser, {"bad": bad})
    recipes.validate_recipes(parser, {"good": {"lr": 1, "epochs": 3, "no_freeze_bn": True}})
