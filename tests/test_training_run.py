"""training.run: output folders, seed, checkpoint names and the dataset root of a run."""
import argparse
import types

import keras
import numpy as np
import pytest

from training.run import (
    SnapshotPathError,
    best_checkpoint_name,
    check_writable_dir,
    dataset_path,
    input_size_of,
    monitored_metric,
    seed_everything,
)


def test_an_unwritable_folder_is_refused_naming_the_option(tmp_path):
    check_writable_dir(str(tmp_path / "new" / "folder"))
    assert (tmp_path / "new" / "folder").is_dir() and not list((tmp_path / "new" / "folder").iterdir())
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(SnapshotPathError, match="--tensorboard-dir .*a_file/logs' is not writable"):
        check_writable_dir(str(blocker / "logs"), "--tensorboard-dir")


def test_names_follow_the_originals_pattern():
    args = argparse.Namespace(phi=3, dataset_type="occlusion", occlusion_path="/data/lmo", input_size=None)
    assert best_checkpoint_name(args, "ADD(-S)") == "phi_3_occlusion_best_ADD(-S).weights.h5"
    assert dataset_path(args) == "/data/lmo" and dataset_path(argparse.Namespace()) == ""
    assert input_size_of(args) == 896  # the φ table's (EfficientDet-D3)
    assert input_size_of(argparse.Namespace(phi=3, input_size=256)) == 256


def test_the_monitored_metric_is_add_s_for_a_symmetric_linemod_object():
    generator = types.SimpleNamespace(object_id_to_label=lambda object_id: object_id - 10,
                                      is_symmetric=lambda label: label == 0)  # fmt: skip
    assert monitored_metric(argparse.Namespace(dataset_type="linemod", object_id=10), generator) == "ADD-S"
    assert monitored_metric(argparse.Namespace(dataset_type="linemod", object_id=11), generator) == "ADD"
    assert monitored_metric(argparse.Namespace(dataset_type="bop"), generator) == "ADD(-S)"


def test_the_same_seed_draws_the_same_weights(capsys):
    draws = []
    for seed in (5, 5, None):
        args = argparse.Namespace(seed=seed)
        seed_everything(args)
        draws.append((np.random.random(), keras.ops.convert_to_numpy(keras.random.normal((3,)))))
    assert draws[0][0] == draws[1][0]
    np.testing.assert_array_equal(draws[0][1], draws[1][1])
    assert "pass --seed" in capsys.readouterr().out  # a drawn seed is printed so that the run can be repeated
