"""Training plumbing that train.py needs beyond Keras' own callbacks, one module per job.

- ``training.optimizers``: :class:`FusedAdam` (keras' Adam on TensorFlow's fused update kernel);
- ``training.checkpoints``: the last and best checkpoints (atomic, resumable), the NaN guard, the
  resumable learning-rate schedules, :func:`restore_last_checkpoint`;
- ``training.callbacks``: the time budget, the CSV fill-in, and :func:`create_callbacks` (their order);
- ``training.distribute``: the tf.distribute strategies of ``--strategy``;
- ``training.models``: the networks built (``--weights``, freezing) and compiled (:func:`compile_model`);
- ``training.data``: the training, evaluation and validation data streams;
- ``training.run``: output folders (claimed, locked, cleaned up after a failed start), seed,
  checkpoint names and ``training_info.json``;
- ``training.lock``: the snapshot folder's lock and the ``--resume`` check (no Keras).

The public names of these modules resolve here on first use (PEP 562), so ``training.FusedAdam``
and ``training.compile_model`` read as before while ``from training import recipes`` loads no Keras
(``train.py --help`` stays fast). Library code imports the submodules themselves.

Example:
    >>> import training  # doctest: +SKIP
    >>> callbacks = [training.NaNGuard(), training.LastCheckpoint("snapshots", steps_per_epoch=100)]  # doctest: +SKIP
"""
import importlib

_PUBLIC = {
    "TRAINING_INFO_FILENAME": ("core.run_config", "FILENAME"),
    "FillMissingLogs": ("training.callbacks", "FillMissingLogs"),
    "TimeBudget": ("training.callbacks", "TimeBudget"),
    "TrainingLog": ("training.callbacks", "TrainingLog"),
    "create_callbacks": ("training.callbacks", "create_callbacks"),
    "LAST_WEIGHTS_FILENAME": ("training.checkpoints", "LAST_WEIGHTS_FILENAME"),
    "TRAINING_STATE_FILENAME": ("training.checkpoints", "TRAINING_STATE_FILENAME"),
    "TRAINING_LOG_FILENAME": ("training.checkpoints", "TRAINING_LOG_FILENAME"),
    "BestCheckpoint": ("training.checkpoints", "BestCheckpoint"),
    "LastCheckpoint": ("training.checkpoints", "LastCheckpoint"),
    "LinearWarmup": ("training.checkpoints", "LinearWarmup"),
    "NaNGuard": ("training.checkpoints", "NaNGuard"),
    "PlateauScheduler": ("training.checkpoints", "PlateauScheduler"),
    "TrainingDivergedError": ("training.checkpoints", "TrainingDivergedError"),
    "read_training_state": ("training.checkpoints", "read_training_state"),
    "restore_last_checkpoint": ("training.checkpoints", "restore_last_checkpoint"),
    "write_json_atomic": ("core.outputs", "write_json_atomic"),
    "create_generators": ("training.data", "create_generators"),
    "create_validation_dataset": ("training.data", "create_validation_dataset"),
    "training_dataset": ("training.data", "training_dataset"),
    "MultiWorkerTrainingModel": ("training.distribute", "MultiWorkerTrainingModel"),
    "any_worker": ("training.distribute", "any_worker"),
    "is_chief": ("training.distribute", "is_chief"),
    "make_strategy": ("training.distribute", "make_strategy"),
    "multi_worker_model": ("training.distribute", "multi_worker_model"),
    "build_models": ("training.models", "build_models"),
    "build_training_models": ("training.models", "build_training_models"),
    "check_input_sizes": ("training.models", "check_input_sizes"),
    "compile_model": ("training.models", "compile_model"),
    "set_batch_norm_momentum": ("training.models", "set_batch_norm_momentum"),
    "uses_original_wiring": ("training.models", "uses_original_wiring"),
    "FusedAdam": ("training.optimizers", "FusedAdam"),
    "SnapshotPathError": ("training.run", "SnapshotPathError"),
    "best_checkpoint_name": ("training.run", "best_checkpoint_name"),
    "check_writable_dir": ("training.run", "check_writable_dir"),
    "dataset_path": ("training.run", "dataset_path"),
    "input_size_of": ("training.run", "input_size_of"),
    "monitored_metric": ("training.run", "monitored_metric"),
    "RunFolders": ("training.run", "RunFolders"),
    "run_files": ("training.run", "run_files"),
    "seed_everything": ("training.run", "seed_everything"),
    "write_training_info": ("training.run", "write_training_info"),
}


def __getattr__(name):
    if name not in _PUBLIC:
        raise AttributeError(f"module 'training' has no attribute {name!r}")
    module, attribute = _PUBLIC[name]
    return getattr(importlib.import_module(module), attribute)


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
