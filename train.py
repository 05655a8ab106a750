"""Trains EfficientPose: the paper's recipe by default, named CPU recipes on request.

Usage::

    python train.py [options] linemod PATH --object-id N
    python train.py [options] occlusion PATH
    python train.py [options] bop PATH

The defaults are the paper's and the original code's: φ=0, Adam (lr 1e-4, clipnorm 0.001), batch 1,
frozen batch norm, 6D and colour augmentation, 500 "epochs" of 1,790 steps (ten passes over the 179
training images of a Linemod object), an evaluation after every epoch, ReduceLROnPlateau on the
mean point distance, and a checkpoint of the best ADD / ADD-S (Linemod) or ADD(-S) (Occlusion, BOP).

The paper's recipe assumes COCO-pretrained weights. From random initialisation on a CPU it learns
too slowly to show anything in minutes, so ``--recipe`` names tested alternatives (see
``RECIPES``); every option a recipe sets can still be overridden on the command line.

Files written to ``--snapshot-path`` (created; must be writable). A folder that holds another run
(any of the files below) is refused unless ``--resume`` continues that run or ``--overwrite``
replaces it, and ``train.lock`` there refuses a second live training on the same folder (a lock
left by a crash is taken over with a warning). A start that fails leaves no folder behind.

- ``phi_{φ}_{dataset}_best_{metric}.weights.h5``: the best evaluation so far;
- ``last.weights.h5`` and ``train_state.json``: weights + optimiser state after the last completed
  epoch (written atomically) and the epoch, step count, learning rate and monitor states, which
  ``--resume`` reads;
- ``training_info.json``: class names, object ids, symmetry flags, φ, input size, the models_info
  path, for ``inference.py`` and ``evaluate.py``;
- ``training_log.csv``: losses, learning rate and evaluation metrics per epoch;
- ``tensorboard/``: TensorBoard events, unless ``--tensorboard-dir`` names another folder or ''.

``--resume`` refuses a dataset type, classes, φ or input size other than the run's.
Every numeric option is range-checked by the parser, before TensorFlow loads.

The training itself lives in the ``training`` package (models, data, callbacks, checkpoints,
distribution); this command parses the options and calls it in order.
"""
import argparse
import datetime
import os
import sys

from core import cli, run_config

cli.quiet_logs()

from core.config import (  # noqa: F401  (ADAM_CLIPNORM and the paper's defaults: also reached as train.*)
    ADAM_CLIPNORM,
    DEFAULT_BATCH_SIZE,
    DEFAULT_EPOCHS,
    DEFAULT_EVAL_EVERY,
    DEFAULT_LEARNING_RATE,
    DEFAULT_MAX_QUEUE_SIZE,
    DEFAULT_PHI,
    DEFAULT_SCORE_THRESHOLD,
    DEFAULT_STEPS,
    DEFAULT_WORKERS,
    LOSS_WEIGHTS,
    TRANSFORMATION_LOSS_FORMS,
)
from training import lock
from training.recipes import (
    RECIPES,
    STRATEGIES,
    parse_loss_weights,
    recipe_help,
    validate_recipes,
)

# The library functions that lived here before they moved to training/: still reached as
# ``train.<name>`` (debug.py, the benchmarks), without importing Keras for ``--help``.
MOVED_TO_TRAINING = (
    "best_checkpoint_name", "build_models", "check_input_sizes", "compile_model", "create_callbacks",
    "create_generators", "create_validation_dataset", "input_size_of", "monitored_metric", "set_batch_norm_momentum",
    "write_training_info",
)  # fmt: skip


def __getattr__(name):
    """``train.compile_model`` and the other names of :data:`MOVED_TO_TRAINING`, from ``training``."""
    if name in MOVED_TO_TRAINING:
        import training

        return getattr(training, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --------------------------------------------------------------------------- command line


def build_parser():
    """The argument parser (dataset subcommands from ``generators``)."""
    import generators

    parser = cli.ArgumentParser(
        description="Train EfficientPose on a Linemod, Occlusion or BOP dataset.",
        epilog="Recipes: " + recipe_help(),
    )
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    add = parser.add_argument
    add("--recipe", choices=sorted(RECIPES), default="paper",
        help="named set of defaults (explicit options still win); 'cpu-demo' is the make-demo recipe "
             "for CPUs from random initialisation, 'cpu-custom' the custom-objects demo's "
             "(scripts/custom_objects.sh SCALE=demo), 'overfit' the learning benchmark's; default: paper")
    add("--phi", type=int, default=DEFAULT_PHI, choices=range(8), help="scaling coefficient φ (default: %(default)s)")
    add("--input-size", type=cli.input_size, default=None,
        help="square network input size, a multiple of 128 (default: the φ table's, 512 for φ=0)")
    add("--weights", default=None,
        help="'imagenet' (keras' EfficientNet weights for the backbone, needs network), or a file to "
             "fine-tune from, loading what fits and printing what it skipped: .keras / .weights.h5 of this "
             "project, the original EfficientPose's .h5 or its COCO EfficientDet .h5 (the paper's recipe: "
             "backbone, BiFPN and box net load, the class head and pose subnets start fresh), or a keras "
             "EfficientNet *_notop.h5 for the backbone (default: random initialisation)")
    add("--freeze-backbone", action="store_true", help="do not train the EfficientNet backbone")
    add("--no-freeze-bn", action="store_true", help="train the batch-norm layers (frozen by default, as in the paper)")
    add("--freeze-bn", dest="no_freeze_bn", action="store_false", help="freeze batch norm even if the recipe does not")
    add("--bn-momentum", type=cli.momentum, default=None,
        help="momentum of the batch-norm moving statistics, in [0, 1) (default: the model's, 0.997 / keras' 0.99); "
             "with trainable BN from random initialisation a low value (0.9) lets inference-mode "
             "statistics follow the training ones within tens of steps")
    add("--drop-connect-rate", type=cli.probability, default=None,
        help="stochastic depth of the EfficientNet backbone's blocks, in [0, 1], scaling keras' per-block rates (default: keras' and "
             "the paper's 0.2); 0 turns it off, as the cpu-custom recipe does")
    add("--pose-prior", choices=("zero", "data"), default="zero",
        help="where the rotation and depth heads start when they train from random weights (no --weights file, no "
             "--resume): zero, the original's (the identity rotation at depth 0); data, the training split's mean "
             "rotation and depth, written into the heads' biases (the cpu-custom recipe's)")
    add("--batch-size", type=cli.positive_int, default=DEFAULT_BATCH_SIZE, help="images per step (default: %(default)s)")
    add("--lr", type=cli.positive_float, default=DEFAULT_LEARNING_RATE, help="Adam learning rate, > 0 (default: %(default)g)")
    add("--warmup-steps", type=cli.non_negative_int, default=0, help="linear learning-rate warm-up over this many steps (default: %(default)s)")
    add("--lr-schedule", choices=("plateau", "cosine"), default="plateau",
        help="plateau: ReduceLROnPlateau on the mean point distance (the paper); cosine: half-cosine "
             "decay to 1%% of --lr over the whole run after the warm-up (no plateau reduction)")
    add("--loss-weights", type=parse_loss_weights, default=dict(LOSS_WEIGHTS),
        help="name=value pairs over the paper's eq. 12 weights (default: " + ",".join(f"{name}={value:g}" for name, value in LOSS_WEIGHTS.items()) + ")")
    add("--transformation-loss", choices=TRANSFORMATION_LOSS_FORMS, default="add",
        help="add: the paper's ADD(-S) of the whole pose; separate: ADD(-S) of the rotation at the target "
             "translation plus the translation's distance, an upper bound of ADD whose rotation gradient a "
             "large translation error does not drown (default: %(default)s)")
    add("--epochs", type=cli.positive_int, default=DEFAULT_EPOCHS, help="number of epochs (default: %(default)s)")
    add("--steps", type=cli.positive_int, default=DEFAULT_STEPS, help="steps per epoch (default: %(default)s)")
    add("--eval-every", type=cli.positive_int, default=DEFAULT_EVAL_EVERY,
        help="evaluate every N epochs, and after the last (default: %(default)s; 1 as the original)")
    add("--eval-split", choices=("test", "train"), default="test",
        help="split the evaluation runs on (train: measure memorisation, no augmentation); default: test")
    add("--max-eval-images", type=cli.positive_int, default=None, help="evaluate on the first N images only (default: all)")
    add("--time-budget", type=cli.positive_float, default=None, metavar="MINUTES",
        help="stop at the first epoch end after this much training time, with a final evaluation "
             "(default: no limit)")
    add("--snapshot-path", default=None,
        help="folder for checkpoints, the CSV log and training_info.json; one that holds another run is refused "
             "without --resume or --overwrite (default: the --resume folder, else checkpoints/<date>)")
    add("--overwrite", action="store_true",
        help="replace the run in --snapshot-path: its checkpoints, train_state.json, training_log.csv and "
             "training_info.json are deleted once the new run's data and model are ready (other files stay)")
    add("--tensorboard-dir", default=None,
        help="TensorBoard log folder; '' disables it (default: <snapshot-path>/tensorboard)")
    add("--no-snapshots", dest="snapshots", action="store_false", help="do not save weight checkpoints")
    add("--no-evaluation", dest="evaluation", action="store_false", help="no evaluation during training")
    add("--compute-val-loss", action="store_true", help="also compute the loss on the test split each epoch")
    add("--score-threshold", type=cli.probability, default=DEFAULT_SCORE_THRESHOLD,
        help="detection score threshold of the prediction model, in [0, 1] (default: %(default)s)")
    add("--validation-image-save-path", default=None,
        help="save test images with ground-truth and predicted cuboids here at each evaluation")
    add("--no-color-augmentation", action="store_true", help="no colour-space augmentation")
    add("--no-6dof-augmentation", action="store_true", help="no 6D (rotation and scale) augmentation")
    add("--color-augmentation", dest="no_color_augmentation", action="store_false",
        help="colour-space augmentation even if the recipe turns it off (cpu-demo, cpu-custom)")
    add("--6dof-augmentation", dest="no_6dof_augmentation", action="store_false",
        help="6D augmentation even if the recipe turns it off (cpu-demo, cpu-custom)")
    add("--multiprocessing", action="store_true", help="load batches in worker processes instead of threads")
    add("--workers", type=cli.positive_int, default=DEFAULT_WORKERS,
        help="parallel batch loaders (keras PyDataset workers; 1 loads in the training thread); default: %(default)s")
    add("--max-queue-size", type=cli.positive_int, default=DEFAULT_MAX_QUEUE_SIZE, help="prepared batches kept ready (default: %(default)s)")
    add("--seed", type=cli.seed, default=None,
        help="seed for weights, shuffling and augmentation: runs with the same seed are identical on CPU "
             "(default: a random seed, printed)")
    add("--resume", metavar="DIR", default=None,
        help="continue the run whose snapshots are in DIR (its last checkpoint, epoch, optimiser and "
             "learning-rate state); give the same dataset and options again: a dataset type, classes, φ or "
             "input size other than the run's is refused")
    add("--strategy", choices=STRATEGIES, default="default",
        help="tf.distribute strategy: mirrored (all visible GPUs, else all logical CPUs), multi-worker "
             "(MultiWorkerMirroredStrategy from TF_CONFIG: every worker trains and evaluates, worker 0 or the "
             "chief writes the files); --batch-size is then the global batch; default: none")
    add("--run-eagerly", action="store_true",
        help="run train steps eagerly: slower steps but no graph tracing (about 40 s); for tiny runs, "
             "tests and debugging")
    add("--verbose", type=int, default=1, choices=(0, 1, 2), help="Keras progress output (default: 1, a bar)")
    generators.add_dataset_subparsers(parser)
    validate_recipes(parser)
    return parser


def parse_args(argv=None):
    """Parses and checks the command line, applying the chosen recipe's defaults first.

    Everything that needs no TensorFlow is checked here: the ranges (in the option types), the
    folders and files named, and a ``--resume`` run's dataset type, φ and input size.

    Args:
        argv (list[str] | None): arguments (default: ``sys.argv[1:]``).

    Returns:
        argparse.Namespace: the options, with ``snapshot_path`` and ``tensorboard_dir`` decided and
        ``resume_info`` the resumed run's ``core.run_config.RunConfig`` (None without one).
    """
    parser = build_parser()
    recipe_parser = argparse.ArgumentParser(add_help=False)
    recipe_parser.add_argument("--recipe", choices=sorted(RECIPES), default="paper")
    known, _ = recipe_parser.parse_known_args(argv)
    parser.set_defaults(**RECIPES[known.recipe])
    args = parser.parse_args(argv)
    if args.snapshot_path is None:
        args.snapshot_path = args.resume or os.path.join(
            "checkpoints", datetime.datetime.now().strftime("%Y_%m_%d_%H_%M_%S"))  # fmt: skip
    if args.tensorboard_dir is None:
        args.tensorboard_dir = os.path.join(args.snapshot_path, "tensorboard")
    _check_args(parser, args)
    return args


def _check_args(parser, args):
    dataset = getattr(args, f"{args.dataset_type}_path")
    if not os.path.isdir(dataset):
        parser.error(f"{dataset}: no such dataset folder" if not os.path.exists(dataset) else f"{dataset}: not a folder")
    if args.weights not in (None, "imagenet") and not os.path.isfile(args.weights):
        parser.error(f"--weights {args.weights}: file not found")
    args.resume_info = None
    if not args.resume:
        return
    if not os.path.isdir(args.resume):
        parser.error(f"--resume {args.resume}: no such folder")
    if args.overwrite and os.path.realpath(args.resume) == os.path.realpath(args.snapshot_path):
        parser.error(f"--overwrite would delete the run that --resume {args.resume} continues: give one of them")
    args.resume_info = lock.read_resumed_run(args.resume)
    if args.resume_info is None:
        print(f"warning: --resume {args.resume}: no training_info.json, so the dataset and model cannot be "
              "checked against the run's", file=sys.stderr)  # fmt: skip
        return
    lock.check_resume(
        args.resume, args.resume_info, dataset_type=args.dataset_type, phi=args.phi,
        input_size=run_config.resolve_input_size(args.phi, args.input_size), object_id=getattr(args, "object_id", None),
        object_ids=getattr(args, "object_ids", None),
    )  # fmt: skip


# --------------------------------------------------------------------------- main


def main(argv=None):
    """Trains a model; returns the Keras History.

    Args:
        argv (list[str] | None): command line (default: ``sys.argv[1:]``).

    Returns:
        keras.callbacks.History: the fit history.

    Raises:
        training.TrainingDivergedError: the loss became NaN or infinite (the message names the step).
        training.SnapshotPathError: ``--snapshot-path`` cannot be written, or holds another run
            (raised before training).
        training.lock.SnapshotLockedError: another live training writes to ``--snapshot-path``.
        training.lock.ResumeMismatchError: ``--resume`` with another dataset, classes, φ or input size.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    args.argv = argv
    import training  # Keras and TensorFlow, once the command line is known to be good

    strategy = training.make_strategy(args.strategy)
    if args.batch_size % strategy.num_replicas_in_sync:
        # tf.distribute splits each batch over the replicas (of every worker): some would get none.
        raise SystemExit(f"--batch-size {args.batch_size} is the global batch of --strategy {args.strategy}; it "
                         f"must be a multiple of its {strategy.num_replicas_in_sync} replicas")
    chief = training.is_chief(strategy)
    # Claims the output folders (created, locked, checked for another run) before any data is read
    # or model built; a start that fails removes what it created.
    with training.RunFolders(args, chief) as folders:
        return _train(args, strategy, chief, folders)


def _train(args, strategy, chief, folders):
    import training
    from training import coverage

    resume_state = training.read_training_state(args.resume) if args.resume else None
    training.seed_everything(args)

    print("Creating the generators...")
    train_generator, evaluation_generator = training.create_generators(args)
    if args.resume_info is not None:
        lock.check_resume(
            args.resume, args.resume_info, num_classes=train_generator.num_classes(),
            class_names=list(train_generator.class_names), object_ids=[int(i) for i in train_generator.object_ids],
        )  # fmt: skip
    monitor = training.monitored_metric(args, evaluation_generator)
    print(f"  {train_generator.size()} training images, {evaluation_generator.size()} {args.eval_split} images, "
          f"{train_generator.num_classes()} classes; input {training.input_size_of(args)}; checkpoint on {monitor}")
    if chief:  # can the anchors see every class's objects? (training/coverage.py; seconds)
        coverage.print_report(train_generator)

    print("Building the model...")
    training_model, prediction_model = training.build_training_models(args, strategy, train_generator)
    training.check_input_sizes(training_model, train_generator, evaluation_generator)
    initial_epoch = 0
    if args.resume:
        resume_state = training.restore_last_checkpoint(training_model, args.resume)
        initial_epoch = int(resume_state["epoch"])
        print(f"Resuming after epoch {initial_epoch}: step {resume_state['iterations']}, "
              f"learning rate {resume_state['learning_rate']:.3g}")
    if chief:
        if args.overwrite:
            folders.clear_previous_run()
        training.write_training_info(args, train_generator, args.snapshot_path, monitor)

    callbacks, guard = training.create_callbacks(
        args, training_model, prediction_model, evaluation_generator, monitor, chief, resume_state, initial_epoch
    )
    history = training_model.fit(
        training.training_dataset(args, train_generator, initial_epoch),
        steps_per_epoch=args.steps,
        epochs=args.epochs,
        initial_epoch=initial_epoch,
        callbacks=[*callbacks, folders],  # last: its first epoch end marks the run as started
        validation_data=training.create_validation_dataset(args) if args.compute_val_loss else None,
        shuffle=False,  # the epoch dataset shuffles itself, per pass
        verbose=args.verbose,
    )
    if guard.diverged:
        raise training.TrainingDivergedError(guard.message)
    return history


if __name__ == "__main__":
    cli.run(main)
