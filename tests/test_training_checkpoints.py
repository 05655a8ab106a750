"""training.checkpoints: the resumable schedules, the best and last checkpoints, the NaN guard."""
import json
import math

import keras
import numpy as np
import pytest

from training.checkpoints import (
    TRAINING_STATE_FILENAME,
    BestCheckpoint,
    LastCheckpoint,
    LinearWarmup,
    NaNGuard,
    read_training_state,
)


def _tiny_model():
    model = keras.Sequential([keras.Input((2,)), keras.layers.Dense(1)])
    model.compile(optimizer=keras.optimizers.Adam(1e-3), loss="mse")
    return model


def test_warmup_then_cosine_schedule_values():
    schedule = LinearWarmup(1e-3, 10, decay_steps=110, final_fraction=0.01)
    # Hand-computed: linear ramp (k + 1) / 10, then 1e-3 * (0.01 + 0.99 * (1 + cos(pi * p)) / 2).
    assert schedule.learning_rate(0) == pytest.approx(1e-4)
    assert schedule.learning_rate(9) == pytest.approx(1e-3)
    assert schedule.learning_rate(10) == pytest.approx(1e-3)
    assert schedule.learning_rate(60) == pytest.approx(1e-3 * (0.01 + 0.99 * 0.5))
    assert schedule.learning_rate(110) == pytest.approx(1e-5)
    assert schedule.learning_rate(500) == pytest.approx(1e-5)
    plain = LinearWarmup(1e-3, 10)
    assert plain.learning_rate(10) == pytest.approx(1e-3) and plain.learning_rate(11) is None


def test_best_checkpoint_breaks_ties_on_the_point_distance(tmp_path):
    import keras

    model = keras.Sequential([keras.Input((2,)), keras.layers.Dense(1)])
    path = tmp_path / "best.weights.h5"
    checkpoint = BestCheckpoint(str(path), "ADD", tie_breaker="distance", verbose=0)
    checkpoint.set_model(model)
    saved = []
    for epoch, (add, distance) in enumerate([(0.0, 90.0), (0.0, 95.0), (0.0, 60.0), (float("nan"), 1.0),
                                             (0.2, 80.0), (0.1, 10.0)]):
        before = (path.stat().st_ino, path.stat().st_mtime_ns) if path.exists() else None
        model.layers[0].kernel.assign(np.full((2, 1), float(epoch)))
        checkpoint.on_epoch_end(epoch, {"ADD": add, "distance": distance})
        if path.exists() and (path.stat().st_ino, path.stat().st_mtime_ns) != before:
            saved.append(epoch)
    assert saved == [0, 2, 4]
    model.load_weights(path)
    assert float(model.layers[0].kernel.numpy()[0, 0]) == 4.0
    assert checkpoint.state() == {"best": 0.2, "tie_best": 80.0}


def test_last_checkpoint_writes_a_state_that_resume_reads(tmp_path):
    model = _tiny_model()
    model.fit(np.ones((4, 2)), np.ones((4, 1)), batch_size=2, epochs=1, verbose=0)  # 2 optimiser steps
    checkpoint = LastCheckpoint(str(tmp_path), steps_per_epoch=2, extra_state={"seed": np.int64(7)})
    checkpoint.set_model(model)
    checkpoint.on_epoch_end(0, {"loss": np.float32(0.5), "ADD": float("nan")})
    state = read_training_state(str(tmp_path))
    assert (state["epoch"], state["iterations"], state["steps_per_epoch"], state["seed"]) == (1, 2, 2, 7)
    assert state["learning_rate"] == pytest.approx(1e-3)
    assert state["logs"] == {"loss": 0.5, "ADD": None}  # NaN is not JSON: stored as null
    assert not list(tmp_path.glob(".tmp_*"))


def test_read_training_state_names_what_is_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match="train_state.json not found"):
        read_training_state(str(tmp_path))
    (tmp_path / "last.weights.h5").write_bytes(b"")
    (tmp_path / TRAINING_STATE_FILENAME).write_text(json.dumps({"epoch": 1, "iterations": 2}))
    with pytest.raises(ValueError, match="missing field 'learning_rate'"):
        read_training_state(str(tmp_path))


def test_nan_guard_stops_at_the_first_non_finite_loss_naming_the_step():
    model = _tiny_model()
    model.optimizer.build(model.trainable_variables)
    model.optimizer.iterations.assign(5)
    guard = NaNGuard()
    guard.set_model(model)
    guard.on_epoch_begin(2)
    guard.on_train_batch_end(0, {"loss": 1.0})
    assert not guard.diverged and not model.stop_training
    guard.on_train_batch_end(3, {"loss": math.inf})
    assert guard.diverged and model.stop_training
    assert guard.message.startswith("loss became inf at step 5 (epoch 3, batch 4)")
