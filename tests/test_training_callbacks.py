"""training.callbacks: the time budget, the CSV fill-in, and the order of the callbacks."""
import argparse
import math

import keras
import pytest

from training.callbacks import FillMissingLogs, TimeBudget, create_callbacks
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
             keras.callbacks.CSVLogger]  # fmt: skip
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
