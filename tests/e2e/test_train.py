"""train.py end to end on tiny synthetic datasets in every layout (eager steps keep it fast)."""
import csv
import glob
import hashlib
import json
import os

import numpy as np
import pytest

import synthesize
import train
import training
from training import recipes

INPUT_SIZE = "128"


def _dataset(root, layout):
    synthesize.synthesize(root, layout=layout, num_objects=2, num_images=4, seed=3, train_fraction=0.5,
                          width=320, height=240)
    return root


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    base = tmp_path_factory.mktemp("train_data")
    return {layout: _dataset(str(base / layout), layout) for layout in synthesize.LAYOUTS}


def _dataset_args(layout, root):
    if layout == "linemod":
        return ["linemod", root, "--object-id", "1"]
    return [layout, root]


def _train_argv(run_dir, layout, root, *extra):
    return [
        "--phi", "0", "--input-size", INPUT_SIZE, "--epochs", "1", "--steps", "2", "--seed", "7",
        "--run-eagerly", "--workers", "1", "--verbose", "0", "--max-eval-images", "2",
        "--snapshot-path", str(run_dir), "--tensorboard-dir", str(run_dir / "tb"),
        *extra, *_dataset_args(layout, root),
    ]  # fmt: skip


def _objects_json(root, layout):
    with open(os.path.join(root, "models", "objects.json"), encoding="utf-8") as file:
        return {int(key): value for key, value in json.load(file).items()}


@pytest.fixture(scope="module")
def runs(datasets, tmp_path_factory):
    """One short training run per layout, shared by the checks below."""
    results = {}
    for layout, root in datasets.items():
        run_dir = tmp_path_factory.mktemp(f"run_{layout}")
        history = train.main(_train_argv(run_dir, layout, root))
        results[layout] = (run_dir, history)
    return results


@pytest.mark.parametrize("layout", synthesize.LAYOUTS)
def test_training_writes_checkpoints_logs_and_info(runs, datasets, layout):
    run_dir, history = runs[layout]
    monitor = "ADD" if layout == "linemod" else "ADD(-S)"
    assert os.path.isfile(run_dir / f"phi_0_{layout}_best_{monitor}.weights.h5")
    assert os.path.isfile(run_dir / training.LAST_WEIGHTS_FILENAME)
    state = json.loads((run_dir / training.TRAINING_STATE_FILENAME).read_text())
    assert (state["epoch"], state["iterations"]) == (1, 2)
    assert state["learning_rate"] == pytest.approx(train.DEFAULT_LEARNING_RATE)

    info = json.loads((run_dir / training.TRAINING_INFO_FILENAME).read_text())
    catalog = _objects_json(datasets[layout], layout)
    expected_ids = [1] if layout == "linemod" else sorted(catalog)
    assert info["object_ids"] == expected_ids
    assert info["class_names"] == [catalog[i]["name"] for i in expected_ids]
    assert info["symmetric"] == [bool(catalog[i]["symmetric"]) for i in expected_ids]
    assert (info["phi"], info["input_size"], info["monitor"]) == (0, int(INPUT_SIZE), monitor)
    models_info = "models_info.json" if layout == "bop" else "models_info.yml"
    assert info["models_info_path"] == os.path.join(os.path.abspath(datasets[layout]), "models", models_info)

    with open(run_dir / "training_log.csv", newline="", encoding="utf-8") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 1
    assert float(rows[0]["loss"]) == pytest.approx(history.history["loss"][0], rel=1e-5)
    for key in ("ADD", "ADD-S", "ADD(-S)", "mAP", "MixedAveragePointDistanceMean_in_mm", "learning_rate"):
        assert key in rows[0], key
    assert 0.0 <= float(rows[0][monitor]) <= 1.0

    assert glob.glob(str(run_dir / "tb" / "train" / "events.out.tfevents.*"))
    assert glob.glob(str(run_dir / "tb" / "evaluation" / "events.out.tfevents.*"))


def test_same_seed_gives_the_same_losses(runs, datasets, tmp_path):
    _, history = runs["occlusion"]
    again = train.main(_train_argv(tmp_path, "occlusion", datasets["occlusion"], "--no-evaluation"))
    for key in ("loss", "classification_loss", "regression_loss", "transformation_loss"):
        assert again.history[key] == pytest.approx(history.history[key], rel=1e-6), key


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(runs, datasets):
    run_dir, _ = runs["bop"]
    last = run_dir / training.LAST_WEIGHTS_FILENAME
    digest = hashlib.sha256(last.read_bytes()).hexdigest()
    argv = _train_argv(run_dir, "bop", datasets["bop"], "--resume", str(run_dir), "--loss-weights", "transformation=nan")
    argv[argv.index("--epochs") + 1] = "2"
    with pytest.raises(training.TrainingDivergedError, match="at step 3 "):
        train.main(argv)
    assert hashlib.sha256(last.read_bytes()).hexdigest() == digest
    state = json.loads((run_dir / training.TRAINING_STATE_FILENAME).read_text())
    assert (state["epoch"], state["iterations"]) == (1, 2)


def test_unwritable_snapshot_path_fails_before_reading_data(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    not_a_dataset = str(tmp_path)  # a folder (checked before TensorFlow loads) but no dataset: reading it would fail
    with pytest.raises(training.SnapshotPathError, match="--snapshot-path"):
        train.main(["--snapshot-path", str(blocker / "snapshots"), "occlusion", not_a_dataset])


def test_recipe_sets_defaults_and_explicit_options_win(datasets):
    root = datasets["occlusion"]
    paper = train.parse_args(["occlusion", root])
    assert (paper.lr, paper.batch_size, paper.epochs, paper.steps) == (1e-4, 1, 500, 1790)
    assert not paper.no_freeze_bn and paper.loss_weights == recipes.LOSS_WEIGHTS
    demo = train.parse_args(["--recipe", "cpu-demo", "occlusion", root])
    for key, value in recipes.RECIPES["cpu-demo"].items():
        assert getattr(demo, key) == value, key
    overridden = train.parse_args(["--recipe", "cpu-demo", "--lr", "5e-5", "occlusion", root])
    assert overridden.lr == 5e-5
    assert demo.no_color_augmentation and demo.no_6dof_augmentation
    augmented = train.parse_args(["--recipe", "cpu-demo", "--color-augmentation", "--6dof-augmentation", "occlusion", root])
    assert not augmented.no_color_augmentation and not augmented.no_6dof_augmentation
    assert (augmented.lr, augmented.batch_size) == (demo.lr, demo.batch_size)


def test_help_names_the_recipes(capsys):
    with pytest.raises(SystemExit):
        train.main(["--help"])
    text = capsys.readouterr().out
    assert "cpu-demo" in text and "--resume" in text and "--strategy" in text


def test_epoch_dataset_batches_are_a_function_of_the_step(datasets):
    """Workers and resumed runs must see the batches an uninterrupted run sees."""
    import generators
    from generators.epoch import EpochDataset

    args = train.parse_args(["--input-size", INPUT_SIZE, "occlusion", datasets["occlusion"]])
    generator = generators.create_generator(args, train=True, input_size=128, seed=11)
    size = generator.size()
    assert size == 2
    dataset = EpochDataset(generator, 0, 1, False, 10)
    resumed = EpochDataset(generator, 3, 1, False, 10)
    # Step 3 of the first run is step 0 of a run resumed at step 3: same pass, same image.
    np.testing.assert_array_equal(dataset[3][0]["image"], resumed[0][0]["image"])
    samples = [dataset.sample_indices(step)[0] for step in range(3 * size)]
    assert [pass_index for pass_index, _ in samples] == [0, 0, 1, 1, 2, 2]
    for pass_index in range(3):
        assert sorted(image for p, image in samples if p == pass_index) == list(range(size))
    # A batch larger than what is left of a pass runs on into the next one: always full.
    generator.batch_size = 3
    assert EpochDataset(generator, 0, 1, False, 10).sample_indices(0)[2][0] == 1
