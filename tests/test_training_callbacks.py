"""training.callbacks: the time budget, the CSV fill-in, and the order of the callbacks."""
import argparse
import math

import keras
import pytest

from training.callbacks import FillMissingLogs, TimeBudget, TrainingLog, create_callbacks
from training.checkpoints import LastCheckpoint, LinearWarmup, NaNGuard, PlateauScheduler


def _model():
    return keras.Sequential([keras.Input((1,)), keras.layers.Dense(1)])


def test_time_budget_outside_multi_worker_decides_alone():
    model = _model()
    budget = TimeBudget(1e-9)
    budget.set_model(model)
    budget.on_train_begin()
    budget.on_epoch_end(0, {})
    assert budget.exhausted and model.stop_training
    unlimited = TimeBudget(None)
    unlimited.set_model(_model())
    unlimited.on_train_begin()
    unlimited.on_epoch_end(0, {})
    assert not unlimited.exhausted


def test_fill_missing_logs_adds_nan_for_the_missing_keys_only():
    logs = {"loss": 1.5, "ADD": 0.25}
    FillMissingLogs(("ADD", "ADD-S")).on_epoch_end(0, logs)
    assert logs["loss"] == 1.5 and logs["ADD"] == 0.25 and math.isnan(logs["ADD-S"])


def test_callbacks_run_in_the_documented_order(tmp_path):
    args = argparse.Namespace(
        time_budget=None, epochs=2, steps=3, lr_schedule="plateau", lr=1e-3, warmup_steps=0, evaluation=False,
        snapshots=True, snapshot_path=str(tmp_path), argv=["occlusion", "x"], recipe="paper", seed=1,
        resume=None, tensorboard_dir="", verbose=0,
    )  # fmt: skip
    callbacks, guard = create_callbacks(args, None, None, None, "ADD(-S)", chief=True, resume_state=None)
    kinds = [NaNGuard, TimeBudget, LinearWarmup, PlateauScheduler, FillMissingLogs, LastCheckpoint,
             TrainingLog]  # fmt: skip
    assert [type(callback) for callback in callbacks] == kinds
    assert callbacks[0] is guard and callbacks[-2].extra_state == {"argv": ["occlusion", "x"], "recipe": "paper", "seed": 1}
    # A worker that is not the chief writes nothing (no checkpoints, no CSV) but keeps the shared decisions.
    others, _ = create_callbacks(args, None, None, None, "ADD(-S)", chief=False, resume_state=None)
    assert [type(callback) for callback in others] == kinds[:5]


@pytest.mark.parametrize(("schedule", "has_plateau"), [("plateau", True), ("cosine", False)])
def test_the_cosine_schedule_replaces_the_plateau_reduction(tmp_path, schedule, has_plateau):
    args = argparse.Namespace(
        time_budget=None, epochs=2, steps=3, lr_schedule=schedule, lr=1e-3, warmup_steps=1, evaluation=False,
        snapshots=False, snapshot_path=str(tmp_path), recipe="paper", seed=1, resume=None, tensorboard_dir="",
        verbose=0,
    )  # fmt: skip
    callbacks, _ = create_callbacks(args, None, None, None, "ADD", chief=False, resume_state=None)
    assert any(isinstance(callback, PlateauScheduler) for callback in callbacks) is has_plateau
    warmup = next(callback for callback in callbacks if isinstance(callback, LinearWarmup))
    assert warmup.decay_steps == (6 if schedule == "cosine" else None)


def _csv_rows(path):
    import csv

    with open(path, newline="", encoding="utf-8") as file:
        return list(csv.reader(file))


def test_training_log_writes_the_first_epochs_keys_sorted(tmp_path):
    path = tmp_path / "training_log.csv"
    path.write_text("an older file that a new run replaces\n")
    log = TrainingLog(str(path))
    log.on_epoch_end(0, {"loss": 2.5, "ADD": 0.25, "learning_rate": 1e-4})
    log.on_epoch_end(1, {"loss": 1.5, "ADD": float("nan"), "learning_rate": 1e-4})
    assert _csv_rows(path) == [["epoch", "ADD", "learning_rate", "loss"], ["0", "0.25", "0.0001", "2.5"],
                               ["1", "nan", "0.0001", "1.5"]]  # fmt: skip


def test_a_resumed_log_keeps_its_header_fills_missing_columns_and_widens_for_new_ones(tmp_path):
    path = tmp_path / "training_log.csv"
    path.write_text("epoch,ADD,loss\r\n0,0.5,3.0\r\n1,0.75,2.0\r\n2,NA,9.0\r\n")
    log = TrainingLog(str(path), initial_epoch=2)  # epoch 2 came after the last checkpoint: it is redone
    log.on_epoch_end(2, {"loss": 1.0})  # --no-evaluation: no ADD
    assert _csv_rows(path) == [["epoch", "ADD", "loss"], ["0", "0.5", "3.0"], ["1", "0.75", "2.0"], ["2", "nan", "1.0"]]
    log.on_epoch_end(3, {"loss": 0.5, "val_loss": 0.7})  # a key the header lacks widens it
    assert _csv_rows(path) == [["epoch", "ADD", "loss", "val_loss"], ["0", "0.5", "3.0", "nan"],
                               ["1", "0.75", "2.0", "nan"], ["2", "nan", "1.0", "nan"], ["3", "nan", "0.5", "0.7"]]  # fmt: skip
    assert sorted(item.name for item in tmp_path.iterdir()) == ["training_log.csv"]  # no temporary file left


def test_a_resumed_log_that_is_not_a_training_log_is_refused(tmp_path):
    path = tmp_path / "training_log.csv"
    path.write_text("step,loss\n0,1\n")
    with pytest.raises(ValueError, match="training_log.csv: not a training log"):
        TrainingLog(str(path), initial_epoch=1)
    path.write_text("epoch,loss\nzero,1\n")
    with pytest.raises(ValueError, match="training_log.csv: line 2: the epoch is not a whole number"):
        TrainingLog(str(path), initial_epoch=1)
