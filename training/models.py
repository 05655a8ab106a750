"""The networks of a training run: built (``--weights``, freezing, BN momentum) and compiled.

Example:
    >>> training_model, prediction_model = build_training_models(args, strategy, train_generator)  # doctest: +SKIP
"""
import os
import re

import keras
import numpy as np
from scipy.spatial.transform import Rotation

import losses
import model as model_lib
from core import run_config
from core.config import ADAM_CLIPNORM, KERAS_DROP_CONNECT_RATE
from training.distribute import multi_worker_model
from training.optimizers import FusedAdam
from weights.original import is_original_weights_file

# keras.applications' EfficientNet names each block's drop-connect layer "block<stage><letter>_drop".
DROP_CONNECT_LAYER = re.compile(r"block\d+[a-z]+_drop")


def build_training_models(args, strategy, train_generator):
    """Training and prediction models built and compiled in ``strategy``'s scope.

    Under ``--strategy multi-worker`` the training model is re-wrapped for that strategy
    (``training.distribute.multi_worker_model``).

    Returns:
        tuple[keras.Model, keras.Model]: the compiled training model and the prediction model.
    """
    with strategy.scope():
        training_model, prediction_model = build_models(args, train_generator.num_classes())
        if getattr(args, "pose_prior", "zero") == "data" and heads_start_random(args):
            rotation_vector, depth, count = pose_prior(train_generator)
            set_pose_prior(training_model, rotation_vector, depth)
            print(f"Pose prior (--pose-prior data): the pose heads start at the mean of the {count} training "
                  f"instances, a rotation of {np.degrees(np.linalg.norm(rotation_vector)):.1f}° and a depth of "
                  f"{depth * train_generator.translation_scale:.1f} (dataset units)")
        if args.strategy == "multi-worker":
            training_model = multi_worker_model(training_model)
        compile_model(training_model, train_generator, args)
    return training_model, prediction_model


# The initial (pre-refinement) pose heads of model.py, whose biases set_pose_prior writes, and the
# layer that scales the rotation heads' output to radians.
ROTATION_INIT_HEAD = "rotation_net_init_predict"
DEPTH_INIT_HEAD = "translation_net_init_z"
ROTATION_SCALE_LAYER = "rotation"


def set_pose_prior(training_model, rotation_vector, depth):
    """Starts the pose heads at a prior pose: every anchor predicts about ``rotation_vector`` and ``depth``.

    The pose analogue of the classification head's prior-probability bias. Built from random
    weights, the heads predict about zero: the identity rotation and a depth of 0, however far the
    objects are. Writing the prior into the biases of the initial heads (the refinement starts at
    them, its deltas near 0) spares the first hundreds of steps of moving those biases there.

    Args:
        training_model (keras.Model): a model of ``model.build_EfficientPose``, with pose heads.
        rotation_vector (array-like): (3,) axis-angle in radians.
        depth (float): t_z in network depth units (dataset units / translation_scale).

    Raises:
        ValueError: the model has no pose heads, or a value is not finite.
    """
    rotation_vector = np.asarray(rotation_vector, np.float64).reshape(-1)
    if rotation_vector.shape != (3,) or not np.all(np.isfinite(rotation_vector)) or not np.isfinite(depth):
        raise ValueError(f"the pose prior must be a finite (3,) rotation vector and depth, got {rotation_vector} and {depth}")
    try:
        rotation_head, depth_head, scale = (training_model.get_layer(name)
                                            for name in (ROTATION_INIT_HEAD, DEPTH_INIT_HEAD, ROTATION_SCALE_LAYER))  # fmt: skip
    except ValueError:
        raise ValueError("set_pose_prior: the model has no pose heads") from None
    raw = rotation_vector / scale.get_config()["factor"]
    rotation_head.bias.assign(np.tile(raw, rotation_head.bias.shape[0] // 3).astype(np.float32))
    depth_head.bias.assign(np.full(depth_head.bias.shape, depth, np.float32))


def heads_start_random(args):
    """Whether the pose heads start from random weights: no ``--resume`` and no ``--weights`` file."""
    return not args.resume and args.weights in (None, "imagenet")


def pose_prior(generator):
    """The pose the heads start at under ``--pose-prior data``: the training split's mean pose.

    Returns:
        tuple[np.ndarray, float, int]: the (3,) axis-angle (radians) of the instances' mean rotation
        (scipy's ``Rotation.mean``, the chordal L2 mean), their mean t_z in network depth units
        (dataset units / ``translation_scale``), and the number of instances.

    Raises:
        SystemExit: the split has no annotated instance.
    """
    rotations, translations = generator.annotated_poses()
    if not len(rotations):
        raise SystemExit("--pose-prior data: the training split has no annotated object instance")
    mean_rotation = Rotation.from_rotvec(rotations).mean().as_rotvec()
    return mean_rotation, float(np.mean(translations[:, 2]) / generator.translation_scale), len(rotations)


def build_models(args, num_classes):
    """Training and prediction models, with ``--weights`` and the freezing options applied."""
    weights = args.weights
    if weights not in (None, "imagenet") and not os.path.isfile(weights):
        raise SystemExit(f"--weights {weights}: file not found")
    args.original_bifpn_outputs = uses_original_wiring(args)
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
    if getattr(args, "drop_connect_rate", None) is not None:
        set_drop_connect_rate(models[0], args.drop_connect_rate)
    return models


def uses_original_wiring(args):
    """The original's BiFPN wiring when fine-tuning its weights (COCO EfficientDet or EfficientPose
    files were trained with it), or when resuming a run that used it."""
    if args.resume:
        info_path = os.path.join(args.resume, run_config.FILENAME)
        try:
            return os.path.isfile(info_path) and run_config.RunConfig.read(info_path).original_bifpn_outputs
        except run_config.RunConfigError as error:
            raise SystemExit(f"--resume {args.resume}: {error}") from error
    weights = args.weights
    if weights in (None, "imagenet") or not is_original_weights_file(weights):
        return False
    print(f"--weights {weights}: the original EfficientPose/EfficientDet format; fine-tuning from it with "
          "the original BiFPN wiring (original_bifpn_outputs)")  # fmt: skip
    return True


def set_batch_norm_momentum(training_model, momentum):
    """Sets the moving-statistics momentum of every BatchNormalization layer (before tracing)."""
    if not 0.0 <= momentum < 1.0:
        raise SystemExit(f"--bn-momentum must be in [0, 1), got {momentum}")
    for layer in training_model._flatten_layers(include_self=False):
        if isinstance(layer, keras.layers.BatchNormalization):
            layer.momentum = float(momentum)


def set_drop_connect_rate(training_model, rate):
    """Sets the backbone's stochastic depth (drop-connect) to ``rate`` at its last block (before tracing).

    keras.applications' EfficientNet drops a residual block's branch per sample with a rate that
    grows linearly with the block index up to ``KERAS_DROP_CONNECT_RATE`` (0.2, the EfficientNet
    paper's and the original EfficientPose's); every block's rate is scaled by
    ``rate / KERAS_DROP_CONNECT_RATE``, so 0 turns it off. It acts in training only.

    Returns:
        int: the number of drop-connect layers changed (9 in B0).
    """
    if not 0.0 <= rate <= 1.0:
        raise SystemExit(f"--drop-connect-rate must be in [0, 1], got {rate}")
    changed = 0
    for layer in training_model._flatten_layers(include_self=False):
        if isinstance(layer, keras.layers.Dropout) and DROP_CONNECT_LAYER.fullmatch(layer.name):
            base = getattr(layer, "_keras_drop_connect_rate", layer.rate)
            layer._keras_drop_connect_rate = base
            layer.rate = base * rate / KERAS_DROP_CONNECT_RATE
            changed += 1
    return changed


def compile_model(training_model, generator, args):
    """Adam (:class:`training.optimizers.FusedAdam`) with the paper's clipnorm, the three losses and their weights.

    Args:
        training_model (keras.Model): the model to compile.
        generator: the training generator (its ``model_points_array()`` feeds the transformation loss).
        args (argparse.Namespace): ``lr``, ``loss_weights``, ``run_eagerly`` and optionally
            ``transformation_loss`` (the loss form; "add", the paper's, when absent).
    """
    loss, loss_weights = losses.efficientpose_losses(generator.model_points_array(), loss_weights=args.loss_weights,
                                                     transformation_form=getattr(args, "transformation_loss", "add"))
    training_model.compile(
        optimizer=FusedAdam(learning_rate=args.lr, clipnorm=ADAM_CLIPNORM),
        loss=loss,
        loss_weights=loss_weights,
        run_eagerly=args.run_eagerly,
        # keras' "auto" turns XLA on wherever a GPU is visible. The transformation loss gathers the
        # positive anchors into dynamic shapes (tf.where), which XLA does not compile, and on CPU XLA
        # runs the step about 10x slower than the plain graph.
        jit_compile=False,
    )


def check_input_sizes(training_model, *data_generators):
    """The generators prepare images for the model's input: a mismatch is a bug, caught before training."""
    model_size = int(training_model.inputs[0].shape[1])
    for generator in data_generators:
        if generator.input_size != model_size:
            raise SystemExit(f"internal error: the data is prepared at {generator.input_size} px for a model "
                             f"built at {model_size} px")  # fmt: skip
