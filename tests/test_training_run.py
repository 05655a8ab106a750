"""training.run: output folders (claimed, locked, removed after a failed start), seed, checkpoint names, training_info.json."""
import argparse
import types

import keras
import numpy as np
import pytest

from training import lock
from training.lock import LOCK_FILENAME
from training.run import (
    RunFolders,
    SnapshotPathError,
    best_checkpoint_name,
    check_writable_dir,
    dataset_path,
    input_size_of,
    monitored_metric,
    run_files,
    seed_everything,
    write_training_info,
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


# --------------------------------------------------------------------------- RunFolders


def _folder_args(tmp_path, snapshot, **changes):
    values = {"snapshot_path": str(snapshot), "tensorboard_dir": str(snapshot / "tensorboard"),
              "validation_image_save_path": None, "resume": None, "overwrite": False, **changes}  # fmt: skip
    return argparse.Namespace(**values)


def _tree(folder):
    """Every file under ``folder`` with its bytes, and every folder."""
    return {str(path.relative_to(folder)): (path.read_bytes() if path.is_file() else None)
            for path in sorted(folder.rglob("*"))}  # fmt: skip


class _Failure(Exception):
    pass


def test_a_failed_start_removes_the_folders_it_created(tmp_path):
    snapshot = tmp_path / "runs" / "a" / "run"
    args = _folder_args(tmp_path, snapshot, tensorboard_dir=str(tmp_path / "logs" / "run"),
                        validation_image_save_path=str(snapshot / "images"))  # fmt: skip
    with pytest.raises(_Failure), RunFolders(args):
        assert (snapshot / LOCK_FILENAME).is_file() and (tmp_path / "logs" / "run").is_dir()
        (snapshot / "training_info.json").write_text("{}")
        (tmp_path / "logs" / "run" / "events").write_text("tensorboard")
        raise _Failure
    assert list(tmp_path.iterdir()) == []


def test_a_failed_start_in_an_existing_folder_removes_only_what_it_added(tmp_path):
    snapshot = tmp_path / "run"
    snapshot.mkdir()
    (snapshot / "notes.txt").write_text("mine")
    with pytest.raises(KeyboardInterrupt), RunFolders(_folder_args(tmp_path, snapshot)):
        (snapshot / "training_log.csv").write_text("epoch\n")
        raise KeyboardInterrupt
    assert _tree(tmp_path) == {"run": None, "run/notes.txt": b"mine"}


def test_a_started_run_keeps_everything_and_releases_the_lock(tmp_path):
    snapshot = tmp_path / "run"
    folders = RunFolders(_folder_args(tmp_path, snapshot))
    with pytest.raises(_Failure), folders:
        (snapshot / "train_state.json").write_text("{}")
        folders.on_epoch_end(0)
        raise _Failure
    assert sorted(path.name for path in snapshot.iterdir()) == ["tensorboard", "train_state.json"]


def test_a_folder_holding_another_run_is_refused_unless_resumed_or_overwritten(tmp_path, capsys):
    snapshot = tmp_path / "run"
    snapshot.mkdir()
    for name in ("training_info.json", "last.weights.h5", "phi_0_bop_best_ADD(-S).weights.h5", "notes.txt"):
        (snapshot / name).write_text(name)
    (snapshot / "tensorboard").mkdir()
    before = _tree(tmp_path)
    assert run_files(str(snapshot)) == ["last.weights.h5", "phi_0_bop_best_ADD(-S).weights.h5", "training_info.json"]
    with pytest.raises(SnapshotPathError) as refused, RunFolders(_folder_args(tmp_path, snapshot)):
        pass
    assert str(refused.value) == (
        f"--snapshot-path {snapshot} holds another run (last.weights.h5, phi_0_bop_best_ADD(-S).weights.h5, "
        f"training_info.json); pass --resume {snapshot} to continue it, or --overwrite to replace it, or choose "
        "another --snapshot-path")  # fmt: skip
    assert _tree(tmp_path) == before
    with RunFolders(_folder_args(tmp_path, snapshot, resume=str(tmp_path / "." / "run"))):
        pass  # the run's own folder, however it is spelt
    other = RunFolders(_folder_args(tmp_path, snapshot, resume=str(tmp_path / "other")))
    with pytest.raises(SnapshotPathError), other:  # resuming another run does not free this one
        pass
    assert _tree(tmp_path) == before
    with RunFolders(_folder_args(tmp_path, snapshot, overwrite=True)) as folders:
        folders.clear_previous_run()
        folders.on_epoch_end(0)
    assert _tree(tmp_path) == {"run": None, "run/notes.txt": b"notes.txt", "run/tensorboard": None}
    assert "--overwrite: removed the previous run's last.weights.h5, " in capsys.readouterr().out


def test_a_second_live_training_is_refused_and_removes_nothing_of_the_first(tmp_path):
    snapshot = tmp_path / "run"
    with RunFolders(_folder_args(tmp_path, snapshot)):
        (snapshot / "training_info.json").write_text("first")
        second = RunFolders(_folder_args(tmp_path, snapshot))
        with pytest.raises(lock.SnapshotLockedError, match=rf"--snapshot-path {snapshot} is in use by another"), second:
            pass
        assert sorted(path.name for path in snapshot.iterdir()) == ["tensorboard", LOCK_FILENAME, "training_info.json"]


def test_a_worker_that_is_not_the_chief_claims_and_creates_nothing(tmp_path):
    with RunFolders(_folder_args(tmp_path, tmp_path / "run"), chief=False):
        pass
    assert list(tmp_path.iterdir()) == []


def test_training_info_names_only_checkpoints_that_exist(tmp_path):
    generator = types.SimpleNamespace(
        num_classes=lambda: 1, class_names=["ape"], object_ids=[1], symmetric_flags=lambda: [False],
        diameters={0: 102.1}, translation_scale=1000.0, models_info_path=None,
    )  # fmt: skip
    args = argparse.Namespace(phi=0, input_size=128, score_threshold=0.5, dataset_type="occlusion",
                              occlusion_path=str(tmp_path), recipe="paper", snapshots=True)  # fmt: skip
    assert write_training_info(args, generator, str(tmp_path), "ADD(-S)").best_checkpoint is None
    (tmp_path / "phi_0_occlusion_best_ADD(-S).weights.h5").write_bytes(b"")
    config = write_training_info(args, generator, str(tmp_path), "ADD(-S)")
    assert (config.best_checkpoint, config.last_checkpoint) == ("phi_0_occlusion_best_ADD(-S).weights.h5", "last.weights.h5")
    args.snapshots = False
    assert write_training_info(args, generator, str(tmp_path), "ADD(-S)").last_checkpoint is None
