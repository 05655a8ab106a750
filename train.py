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

Files written to ``--snapshot-path`` (created; must be writable):

- ``phi_{φ}_{dataset}_best_{metric}.weights.h5``: the best evaluation so far;
- ``last.weights.h5`` and ``train_state.json``: weights + optimiser state after the last completed
  epoch (written atomically) and the epoch, step count, learning rate and monitor states, which
  ``--resume`` reads;
- ``training_info.json``: class names, object ids, symmetry flags, φ, input size, the models_info
  path, for ``inference.py`` and ``evaluate.py``;
- ``training_log.csv``: losses, learning rate and evaluation metrics per epoch.

TensorBoard events go to ``--tensorboard-dir``.
"""
import argparse
import datetime
import importlib.util
import os
import sys

# 2 = no INFO/WARNING C++ logs; set before TensorFlow is imported.
import cli

cli.quiet_logs()


training = cli.lazy_import("training")

import run_config
from recipes import (
    ADAM_CLIPNORM,
    DEFAULT_BATCH_SIZE,
    DEFAULT_EPOCHS,
    DEFAULT_EVAL_EVERY,
    DEFAULT_LEARNING_RATE,
    DEFAULT_MAX_QUEUE_SIZE,
    DEFAULT_PHI,
    DEFAULT_STEPS,
    DEFAULT_WORKERS,
    LOSS_WEIGHTS,
    PLATEAU_FACTOR,
    PLATEAU_MIN_DELTA,
    PLATEAU_MIN_LR,
    PLATEAU_MONITOR,
    PLATEAU_PATIENCE,
    RECIPES,
    STRATEGIES,
    parse_loss_weights,
    recipe_help,
    validate_recipes,
)
from run_config import DEFAULT_SCORE_THRESHOLD

# --------------------------------------------------------------------------- command line


def build_parser():
    """The argument parser (dataset subcommands from ``generators``)."""
    import generators

    date_and_time = datetime.datetime.now().strftime("%Y_%m_%d_%H_%M_%S")
    parser = argparse.ArgumentParser(
        description="Train EfficientPose on a Linemod, Occlusion or BOP dataset.",
        epilog="Recipes: " + recipe_help(),
    )
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    add = parser.add_argument
    add("--recipe", choices=sorted(RECIPES), default="paper",
        help="named set of defaults (explicit options still win); 'cpu-demo' is the make-demo recipe "
             "for CPUs from random initialisation, 'overfit' the learning benchmark's; default: paper")
    add("--phi", type=int, default=DEFAULT_PHI, choices=range(8), help="scaling coefficient φ (default: %(default)s)")
    add("--input-size", type=int, default=None,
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
    add("--bn-momentum", type=float, default=None,
        help="momentum of the batch-norm moving statistics (default: the model's, 0.997 / keras' 0.99); "
             "with trainable BN from random initialisation a low value (0.9) lets inference-mode "
             "statistics follow the training ones within tens of steps")
    add("--batch-size", type=int, default=DEFAULT_BATCH_SIZE, help="images per step (default: %(default)s)")
    add("--lr", type=float, default=DEFAULT_LEARNING_RATE, help="Adam learning rate (default: %(default)g)")
    add("--warmup-steps", type=int, default=0, help="linear learning-rate warm-up over this many steps (default: %(default)s)")
    add("--lr-schedule", choices=("plateau", "cosine"), default="plateau",
        help="plateau: ReduceLROnPlateau on the mean point distance (the paper); cosine: half-cosine "
             "decay to 1%% of --lr over the whole run after the warm-up (no plateau reduction)")
    add("--loss-weights", type=parse_loss_weights, default=dict(LOSS_WEIGHTS),
        help="name=value pairs over the paper's eq. 12 weights (default: " + ",".join(f"{name}={value:g}" for name, value in LOSS_WEIGHTS.items()) + ")")
    add("--epochs", type=int, default=DEFAULT_EPOCHS, help="number of epochs (default: %(default)s)")
    add("--steps", type=int, default=DEFAULT_STEPS, help="steps per epoch (default: %(default)s)")
    add("--eval-every", type=int, default=DEFAULT_EVAL_EVERY,
        help="evaluate every N epochs, and after the last (default: %(default)s; 1 as the original)")
    add("--eval-split", choices=("test", "train"), default="test",
        help="split the evaluation runs on (train: measure memorisation, no augmentation); default: test")
    add("--max-eval-images", type=int, default=None, help="evaluate on the first N images only (default: all)")
    add("--time-budget", type=float, default=None, metavar="MINUTES",
        help="stop at the first epoch end after this much training time, with a final evaluation "
             "(default: no limit)")
    add("--snapshot-path", default=os.path.join("checkpoints", date_and_time),
        help="folder for checkpoints, the CSV log and training_info.json (default: checkpoints/<date>)")
    add("--tensorboard-dir", default=os.path.join("logs", date_and_time),
        help="TensorBoard log folder; '' disables it (default: logs/<date>)")
    add("--no-snapshots", dest="snapshots", action="store_false", help="do not save weight checkpoints")
    add("--no-evaluation", dest="evaluation", action="store_false", help="no evaluation during training")
    add("--compute-val-loss", action="store_true", help="also compute the loss on the test split each epoch")
    add("--score-threshold", type=float, default=DEFAULT_SCORE_THRESHOLD,
        help="detection score threshold of the prediction model (default: %(default)s)")
    add("--validation-image-save-path", default=None,
        help="save test images with ground-truth and predicted cuboids here at each evaluation")
    add("--no-color-augmentation", action="store_true", help="no colour-space augmentation")
    add("--no-6dof-augmentation", action="store_true", help="no 6D (rotation and scale) augmentation")
    add("--multiprocessing", action="store_true", help="load batches in worker processes instead of threads")
    add("--workers", type=int, default=DEFAULT_WORKERS,
        help="parallel batch loaders (keras PyDataset workers; 1 loads in the training thread); default: %(default)s")
    add("--max-queue-size", type=int, default=DEFAULT_MAX_QUEUE_SIZE, help="prepared batches kept ready (default: %(default)s)")
    add("--seed", type=int, default=None,
        help="seed for weights, shuffling and augmentation: runs with the same seed are identical on CPU "
             "(default: a random seed, printed)")
    add("--resume", metavar="DIR", default=None,
        help="continue the run whose snapshots are in DIR (its last checkpoint, epoch, optimiser and "
             "learning-rate state); give the same dataset and options again")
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
    """Parses the command line, applying the chosen recipe's defaults first.

    Args:
        argv (list[str] | None): arguments (default: ``sys.argv[1:]``).

    Returns:
        argparse.Namespace: the options.
    """
    parser = build_parser()
    recipe_parser = argparse.ArgumentParser(add_help=False)
    recipe_parser.add_argument("--recipe", choices=sorted(RECIPES), default="paper")
    known, _ = recipe_parser.parse_known_args(argv)
    parser.set_defaults(**RECIPES[known.recipe])
    args = parser.parse_args(argv)
    _check_args(parser, args)
    return args


def _check_args(parser, args):
    for name in ("batch_size", "epochs", "steps", "eval_every", "workers", "max_queue_size"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.lr <= 0:
        parser.error(f"--lr must be > 0, got {args.lr}")
    if args.warmup_steps < 0:
        parser.error(f"--warmup-steps must be >= 0, got {args.warmup_steps}")
    if args.resume and not os.path.isdir(args.resume):
        parser.error(f"--resume {args.resume}: no such folder")


# --------------------------------------------------------------------------- set-up


def _seed_everything(args):
    import keras

    if args.seed is None:
        args.seed = int.from_bytes(os.urandom(4), "little") % (2**31)
        print(f"seed: {args.seed} (pass --seed {args.seed} to repeat this run)")
    keras.utils.set_random_seed(args.seed)


def create_generators(args):
    """The training generator and the evaluation reader/generator.

    Returns:
        tuple: ``(train_generator, evaluation_generator)``; the evaluation one has no augmentation
        and no shuffling, on ``--eval-split``.
    """
    import generators

    common = {"batch_size": args.batch_size, "phi": args.phi, "input_size": args.input_size, "seed": args.seed}
    train_generator = generators.create_generator(
        args, train=True,
        six_dof_augmentation=not args.no_6dof_augmentation,
        color_augmentation=not args.no_color_augmentation,
        **common,
    )  # fmt: skip
    evaluation_generator = generators.create_generator(
        args, train=args.eval_split == "train",
        six_dof_augmentation=False, color_augmentation=False, shuffle=False,
        **common,
    )  # fmt: skip
    return train_generator, evaluation_generator


def monitored_metric(args, generator):
    """The metric whose best value is checkpointed, as the original chose it."""
    if args.dataset_type == "linemod":
        label = generator.object_id_to_label(args.object_id)
        return "ADD-S" if generator.is_symmetric(label) else "ADD"
    return "ADD(-S)"


def build_models(args, num_classes):
    """Training and prediction models, with ``--weights`` and the freezing options applied."""
    import model as model_lib

    weights = args.weights
    if weights not in (None, "imagenet") and not os.path.isfile(weights):
        raise SystemExit(f"--weights {weights}: file not found")
    args.original_bifpn_outputs = _uses_original_wiring(args)
    try:
        models = model_lib.build_EfficientPose(
            args.phi,
            num_classes=num_classes,
            freeze_bn=not args.no_freeze_bn,
            freeze_backbone=args.freeze_backbone,
            score_threshold=args.score_threshold,
            input_size=args.input_size,
            weights=weights,
            original_bifpn_outputs=args.original_bifpn_outputs,
        )
    except (model_lib.WeightsUnavailableError, model_lib.WeightsMismatchError) as error:
        raise SystemExit(f"--weights {weights}: {error}") from error
    if args.bn_momentum is not None:
        set_batch_norm_momentum(models[0], args.bn_momentum)
    return models


def _uses_original_wiring(args):
    """The original's BiFPN wiring when fine-tuning its weights (COCO EfficientDet or EfficientPose
    files were trained with it), or when resuming a run that used it."""
    import convert_weights

    if args.resume:
        info_path = os.path.join(args.resume, run_config.FILENAME)
        try:
            return os.path.isfile(info_path) and run_config.RunConfig.read(info_path).original_bifpn_outputs
        except run_config.RunConfigError as error:
            raise SystemExit(f"--resume {args.resume}: {error}") from error
    weights = args.weights
    if weights in (None, "imagenet") or not convert_weights.is_original_weights_file(weights):
        return False
    print(f"--weights {weights}: the original EfficientPose/EfficientDet format; fine-tuning from it with "
          "the original BiFPN wiring (original_bifpn_outputs)")  # fmt: skip
    return True


def set_batch_norm_momentum(training_model, momentum):
    """Sets the moving-statistics momentum of every BatchNormalization layer (before tracing)."""
    import keras

    if not 0.0 <= momentum < 1.0:
        raise SystemExit(f"--bn-momentum must be in [0, 1), got {momentum}")
    for layer in training_model._flatten_layers(include_self=False):
        if isinstance(layer, keras.layers.BatchNormalization):
            layer.momentum = float(momentum)


def compile_model(training_model, generator, args):
    """Adam (``training.FusedAdam``) with the paper's clipnorm, the three losses and their weights."""
    import losses

    loss, loss_weights = losses.efficientpose_losses(generator.model_points_array(), loss_weights=args.loss_weights)
    training_model.compile(
        optimizer=training.FusedAdam(learning_rate=args.lr, clipnorm=ADAM_CLIPNORM),
        loss=loss,
        loss_weights=loss_weights,
        run_eagerly=args.run_eagerly,
        # keras' "auto" turns XLA on wherever a GPU is visible. The transformation loss gathers the
        # positive anchors into dynamic shapes (tf.where), which XLA does not compile, and on CPU XLA
        # runs the step about 10x slower than the plain graph.
        jit_compile=False,
    )


def input_size_of(args):
    """The network input size this run uses (``run_config.resolve_input_size``)."""
    return run_config.resolve_input_size(args.phi, args.input_size)


def check_input_sizes(training_model, *data_generators):
    """The generators prepare images for the model's input: a mismatch is a bug, caught before training."""
    model_size = int(training_model.inputs[0].shape[1])
    for generator in data_generators:
        if generator.input_size != model_size:
            raise SystemExit(f"internal error: the data is prepared at {generator.input_size} px for a model "
                             f"built at {model_size} px")  # fmt: skip


def write_training_info(args, generator, snapshot_path, monitor):
    """The run configuration (``training_info.json``) every command reads next to the checkpoints.

    Returns:
        run_config.RunConfig: what was written.
    """
    config = run_config.RunConfig(
        phi=args.phi,
        input_size=input_size_of(args),
        num_classes=generator.num_classes(),
        class_names=list(generator.class_names),
        object_ids=[int(i) for i in generator.object_ids],
        symmetric=[bool(flag) for flag in generator.symmetric_flags()],
        diameters=[float(generator.diameters[label]) for label in range(generator.num_classes())],
        models_info_path=_models_info_path(args, generator),
        translation_scale=float(generator.translation_scale),
        score_threshold=float(args.score_threshold),
        dataset_type=args.dataset_type,
        dataset_path=os.path.abspath(_dataset_path(args)),
        object_id=getattr(args, "object_id", None),
        monitor=monitor,
        best_checkpoint=best_checkpoint_name(args, monitor),
        last_checkpoint=training.LAST_WEIGHTS_FILENAME,
        recipe=args.recipe,
        original_bifpn_outputs=bool(getattr(args, "original_bifpn_outputs", False)),
    )
    config.write(os.path.join(snapshot_path, run_config.FILENAME))
    return config


def _models_info_path(args, generator):
    """The dataset's models_info file (the readers do not expose it; the layouts fix its place)."""
    path = getattr(generator, "models_info_path", None)
    if path is None:
        name = "models_info.json" if args.dataset_type == "bop" else "models_info.yml"
        path = os.path.join(_dataset_path(args), "models", name)
    return os.path.abspath(path) if os.path.isfile(path) else None


def _dataset_path(args):
    for name in ("linemod_path", "occlusion_path", "bop_path", "dataset_path", "path"):
        if getattr(args, name, None):
            return getattr(args, name)
    return ""


def best_checkpoint_name(args, monitor):
    """File name of the best checkpoint, the original's pattern with Keras 3's weights suffix."""
    return f"phi_{args.phi}_{args.dataset_type}_best_{monitor}.weights.h5"


# --------------------------------------------------------------------------- callbacks


def create_callbacks(args, training_model, prediction_model, evaluation_generator, monitor, chief, resume_state):
    """The callbacks, in the order that makes each see the previous ones' log entries.

    Order: NaN guard, warm-up, evaluation (adds the metrics to the logs), best checkpoint,
    ReduceLROnPlateau, NaN fill-in, last checkpoint (saves the monitors' updated state), CSV log,
    TensorBoard.
    """
    import keras

    from eval.callback import Evaluate
    from eval.evaluator import LOG_KEYS

    resume_state = resume_state or {}
    monitors_state = resume_state.get("monitors", {})
    guard = training.NaNGuard()
    budget = training.TimeBudget(args.time_budget)
    decay_steps = args.epochs * args.steps if args.lr_schedule == "cosine" else None
    callbacks = [guard, budget, training.LinearWarmup(args.lr, args.warmup_steps, decay_steps)]
    if args.evaluation:
        callbacks.append(Evaluate(
            evaluation_generator,
            prediction_model,
            input_size=input_size_of(args),
            every=args.eval_every,
            last_epoch=args.epochs,
            max_images=args.max_eval_images,
            save_path=args.validation_image_save_path if chief else None,
            tensorboard_dir=os.path.join(args.tensorboard_dir, "evaluation") if (chief and args.tensorboard_dir) else None,
            guard=guard,
            budget=budget,
            verbose=args.verbose > 0,
        ))  # fmt: skip
    checkpoints = []
    if args.snapshots and args.evaluation and chief:
        checkpoints.append(training.BestCheckpoint(
            os.path.join(args.snapshot_path, best_checkpoint_name(args, monitor)),
            monitor=monitor, mode="max", guard=guard,
            initial_best=monitors_state.get(monitor, {}).get("best"),
            tie_breaker=PLATEAU_MONITOR,
            initial_tie_best=monitors_state.get(monitor, {}).get("tie_best"),
            verbose=args.verbose > 0,
        ))  # fmt: skip
    plateau = training.PlateauScheduler(
        initial_state=monitors_state.get(PLATEAU_MONITOR),
        monitor=PLATEAU_MONITOR, factor=PLATEAU_FACTOR, patience=PLATEAU_PATIENCE, verbose=1,
        mode="min", min_delta=PLATEAU_MIN_DELTA, cooldown=0, min_lr=PLATEAU_MIN_LR,
    )  # fmt: skip
    schedulers = [plateau] if args.lr_schedule == "plateau" else []
    callbacks += checkpoints + schedulers + [training.FillMissingLogs(LOG_KEYS if args.evaluation else ())]
    if args.snapshots and chief:
        callbacks.append(training.LastCheckpoint(
            args.snapshot_path, args.steps, guard=guard, monitors=checkpoints + schedulers,
            extra_state={"argv": getattr(args, "argv", None), "recipe": args.recipe, "seed": args.seed},
        ))  # fmt: skip
    if chief:
        callbacks.append(keras.callbacks.CSVLogger(os.path.join(args.snapshot_path, "training_log.csv"),
                                                   append=bool(args.resume)))
        if args.tensorboard_dir:
            callbacks.append(keras.callbacks.TensorBoard(log_dir=args.tensorboard_dir, write_graph=False))
    return callbacks, guard


# --------------------------------------------------------------------------- main


def main(argv=None):
    """Trains a model; returns the Keras History.

    Args:
        argv (list[str] | None): command line (default: ``sys.argv[1:]``).

    Returns:
        keras.callbacks.History: the fit history.

    Raises:
        training.TrainingDivergedError: the loss became NaN or infinite (the message names the step).
        training.SnapshotPathError: ``--snapshot-path`` cannot be written (raised before training).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    args.argv = argv
    if args.resume and args.snapshot_path != args.resume and "--snapshot-path" not in argv:
        args.snapshot_path = args.resume
    # Fail on an unwritable output folder before any data is read or model built.
    training.check_writable_dir(args.snapshot_path, "--snapshot-path")
    if args.tensorboard_dir and importlib.util.find_spec("tensorboard") is None:
        print("warning: the tensorboard package is not installed (pip install tensorboard); "
              "no TensorBoard logs will be written", file=sys.stderr)
        args.tensorboard_dir = ""
    if args.tensorboard_dir:
        training.check_writable_dir(args.tensorboard_dir, "--tensorboard-dir")
    if args.validation_image_save_path:
        training.check_writable_dir(args.validation_image_save_path, "--validation-image-save-path")
    resume_state = training.read_training_state(args.resume) if args.resume else None

    strategy = training.make_strategy(args.strategy)
    if args.batch_size % strategy.num_replicas_in_sync:
        # tf.distribute splits each batch over the replicas (of every worker): some would get none.
        raise SystemExit(f"--batch-size {args.batch_size} is the global batch of --strategy {args.strategy}; it "
                         f"must be a multiple of its {strategy.num_replicas_in_sync} replicas")
    chief = training.is_chief(strategy)
    _seed_everything(args)

    print("Creating the generators...")
    train_generator, evaluation_generator = create_generators(args)
    monitor = monitored_metric(args, evaluation_generator)
    print(f"  {train_generator.size()} training images, {evaluation_generator.size()} {args.eval_split} images, "
          f"{train_generator.num_classes()} classes; input {input_size_of(args)}; checkpoint on {monitor}")

    print("Building the model...")
    with strategy.scope():
        training_model, prediction_model = build_models(args, train_generator.num_classes())
        if args.strategy == "multi-worker":
            training_model = training.multi_worker_model(training_model)
        compile_model(training_model, train_generator, args)
    check_input_sizes(training_model, train_generator, evaluation_generator)
    initial_epoch = 0
    if args.resume:
        resume_state = training.restore_last_checkpoint(training_model, args.resume)
        initial_epoch = int(resume_state["epoch"])
        print(f"Resuming after epoch {initial_epoch}: step {resume_state['iterations']}, "
              f"learning rate {resume_state['learning_rate']:.3g}")
    if chief:
        write_training_info(args, train_generator, args.snapshot_path, monitor)

    callbacks, guard = create_callbacks(
        args, training_model, prediction_model, evaluation_generator, monitor, chief, resume_state
    )
    from generators.epoch import EpochDataset

    dataset = EpochDataset(
        train_generator, initial_epoch * args.steps, args.workers, args.multiprocessing, args.max_queue_size
    )
    validation_data = None
    if args.compute_val_loss:
        validation_data = create_validation_dataset(args)
    history = training_model.fit(
        dataset,
        steps_per_epoch=args.steps,
        epochs=args.epochs,
        initial_epoch=initial_epoch,
        callbacks=callbacks,
        validation_data=validation_data,
        shuffle=False,  # the epoch dataset shuffles itself, per pass
        verbose=args.verbose,
    )
    if guard.diverged:
        raise training.TrainingDivergedError(guard.message)
    return history


def create_validation_dataset(args):
    """The test split as a finite PyDataset with targets, for ``--compute-val-loss``."""
    import generators

    return generators.create_generator(
        args, train=False, batch_size=args.batch_size, phi=args.phi, input_size=args.input_size,
        six_dof_augmentation=False, color_augmentation=False, shuffle=False, seed=args.seed,
    )  # fmt: skip


if __name__ == "__main__":
    cli.run(main)
