"""One deterministic training step of the paper recipe, in the original EfficientPose's layout.

What ``debug.py --training-step`` writes (docs/training_step.md): the batch of the images a user
names, the targets in the original generator's layout, the losses, the gradients before clipping and
every variable after one optimiser step, keyed by the original's variable names
(``weights.names``), so that they compare with what the original code computes.
"""
import argparse
import os

import keras
import numpy as np
import tensorflow as tf

import model as model_lib
from core import anchors as anchor_lib
from core import run_config
from core.config import DEFAULT_LEARNING_RATE, IMAGENET_MEAN_RGB, IMAGENET_STD_RGB, LOSS_WEIGHTS
from training.models import compile_model, set_batch_norm_momentum, set_drop_connect_rate
from weights.original import WeightsFormatError, is_original_weights_file, read_original_weights


def image_indices(generator, image_ids, split):
    """Generator indices of image ids (rgb/ file stems), in the order given.

    An id is the stem of the image file (``0003`` for ``rgb/0003.png``; a number matches a stem
    with leading zeros too) or, where stems repeat across BOP scenes, ``SCENE/STEM``.

    Raises:
        ValueError: an id no image of the split has (naming its folder), or one that several have.
    """
    by_key, paths = {}, [generator.image_path(index) for index in range(generator.size())]
    for index, path in enumerate(paths):
        stem = os.path.splitext(os.path.basename(path))[0]
        scene = os.path.basename(os.path.dirname(os.path.dirname(path)))
        keys = {stem, f"{scene}/{stem}"}
        if stem.isdigit():
            keys |= {str(int(stem)), f"{scene}/{int(stem)}"}
        for key in keys:
            by_key.setdefault(key, []).append(index)
    indices = []
    for image_id in image_ids:
        found = by_key.get(image_id, [])
        if not found:
            folders = sorted({os.path.dirname(path) for path in paths})
            shown = ", ".join(folders[:3]) + (f" and {len(folders) - 3} more folders" if len(folders) > 3 else "")
            raise ValueError(f"--images: image id {image_id!r} is not among the {len(paths)} images of the {split} "
                             f"split in {shown or 'the dataset'} (an id is an rgb/ file stem, e.g. "
                             f"{os.path.splitext(os.path.basename(paths[0]))[0] if paths else '0000'})")  # fmt: skip
        if len(found) > 1:
            raise ValueError(f"--images: image id {image_id!r} names {len(found)} images ("
                             + ", ".join(paths[i] for i in found[:3]) + "); give it as SCENE/STEM")
        indices.append(found[0])
    return indices


def paper_recipe_options():
    """The options of train.py's default (paper) recipe that decide what one step computes.

    The paper recipe changes none of train.py's defaults, which are these constants
    (core.config; tests/e2e/test_training_parity.py checks them against train.py's parser).
    """
    return argparse.Namespace(lr=DEFAULT_LEARNING_RATE, loss_weights=dict(LOSS_WEIGHTS), transformation_loss="add", no_freeze_bn=False,
                              freeze_backbone=False, bn_momentum=None,
                              run_eagerly=True)  # one eager step computes what a traced one does, minus the tracing


def network_settings(args):
    """φ, class count, input size, wiring and translation scale of ``--weights``, before anything is built.

    Returns:
        dict: ``phi``, ``num_classes`` (None: the dataset's), ``input_size``, ``original_bifpn_outputs``,
        ``translation_scale`` (None: the default), ``original_file`` (``OriginalWeights`` or None).
    """
    path = args.weights
    if not os.path.isfile(path):
        raise FileNotFoundError(f"--weights {path}: file not found")
    settings = {"phi": args.phi, "num_classes": args.num_classes, "input_size": args.input_size,
                "original_bifpn_outputs": False, "translation_scale": None, "original_file": None}  # fmt: skip
    if path.lower().endswith(".h5") and is_original_weights_file(path):
        try:
            original = read_original_weights(path)
        except WeightsFormatError as error:
            raise ValueError(f"--weights {error}") from error
        if not original.has_pose_heads():
            raise ValueError(f"--weights {path}: {original.describe()}; a training step needs EfficientPose weights")
        file_classes, _ = original.class_count_and_width()
        phis = original.phis()
        if settings["phi"] is None:
            if len(phis) != 1:
                raise ValueError(f"--weights {path}: the file looks like {original.describe()}; pass --phi")
            settings["phi"] = phis[0]
        if settings["num_classes"] is None:
            settings["num_classes"] = file_classes
        settings.update(original_bifpn_outputs=True, original_file=original)
        print(f"--weights {path}: the original EfficientPose's weights ({original.describe()}), with its wiring")
        return settings
    try:
        config = run_config.read_for_model(path)
        if config is not None:
            config.cross_check(phi=args.phi, num_classes=args.num_classes, input_size=args.input_size)
    except run_config.RunConfigError as error:
        raise ValueError(f"--weights {path}: {error}") from error
    if config is not None:
        settings.update(phi=config.phi, num_classes=config.num_classes, input_size=config.input_size,
                        original_bifpn_outputs=config.original_bifpn_outputs,
                        translation_scale=config.translation_scale)  # fmt: skip
    if settings["phi"] is None:
        raise ValueError(f"--weights {path}: no {run_config.FILENAME} beside it; pass the --phi (and --num-classes) "
                         "it was trained with")  # fmt: skip
    return settings


def build_training_step_model(args, settings, generator, options):
    """The training model of ``--weights`` (strictly loaded), frozen and compiled as train.py does.

    Drop-connect is switched off (rate 0), so that the step is deterministic.
    """
    try:
        training_model, _ = model_lib.build_EfficientPose(
            settings["phi"], settings["num_classes"], input_size=settings["input_size"],
            freeze_bn=not options.no_freeze_bn, freeze_backbone=options.freeze_backbone, weights=args.weights,
            strict_weights=True, original_bifpn_outputs=settings["original_bifpn_outputs"],
        )  # fmt: skip
    except (model_lib.WeightsUnavailableError, model_lib.WeightsMismatchError, ValueError, OSError) as error:
        raise ValueError(f"--weights {args.weights} as φ={settings['phi']} with {settings['num_classes']} "
                         f"classes: {error}") from error
    if options.bn_momentum is not None:
        set_batch_norm_momentum(training_model, options.bn_momentum)
    set_drop_connect_rate(training_model, 0.0)  # the backbone's drop-connect: random per step
    compile_model(training_model, generator, options)
    return training_model


def original_layout_targets(inputs, targets, generator, indices):
    """The batch in the layout of the original generator's ``compute_inputs_targets`` (fixture batch.npz).

    The image becomes the original's normalised input ((x / 255 − mean) / std, zero padding), and
    the transformation target its 9 columns [r / π (3), t (3), is_symmetric, class, state]. Rows of
    anchors that are not positive hold zeros here (the original fills them; no loss reads them).
    """
    image = (inputs["image"].astype(np.float64) / 255.0 - IMAGENET_MEAN_RGB) / IMAGENET_STD_RGB
    transformation = targets["transformation"]
    original = np.zeros(transformation.shape[:-1] + (9,), np.float32)
    original[..., 0:3] = transformation[..., anchor_lib.ROTATION_COLUMNS].astype(np.float64) / np.pi
    original[..., 3:6] = transformation[..., anchor_lib.TRANSLATION_COLUMNS]
    original[..., 6] = transformation[..., anchor_lib.SYMMETRIC_COLUMN]
    original[..., 7] = transformation[..., anchor_lib.CLASS_COLUMN]
    original[..., 8] = transformation[..., anchor_lib.STATE_COLUMN]
    return {
        "image": image.astype(np.float32),
        "camera_parameters": inputs["camera_parameters"].astype(np.float32),
        "classification_target": targets["classification"].astype(np.float32),
        "regression_target": targets["regression"].astype(np.float32),
        "transformation_target": original,
        "model_3d_points": generator.model_points_array().astype(np.float32),
        "image_path": np.array([generator.image_path(index) for index in indices]),
    }


def compute_training_step(training_model, inputs, targets):
    """One training step, its parts written out: losses and gradients, then the optimiser's step.

    The gradient pass and the step both start from the same weights: the training-mode forward
    pass updates the moving statistics of the trainable batch norms, so those are put back before
    ``train_on_batch`` (the fit path: compiled losses, clipping, Adam) takes the step.

    Returns:
        tuple: (losses dict, gradients list in ``trainable_variables`` order, train_on_batch logs).
    """
    start = [keras.ops.convert_to_numpy(variable) for variable in training_model.weights]
    with tf.GradientTape() as tape:
        outputs = training_model(inputs, training=True)
        total = training_model.compute_loss(x=inputs, y=targets, y_pred=outputs, training=True)
    losses = {f"loss_{key}": float(loss(targets[key], outputs[key])) for key, loss in training_model.loss.items()}
    losses["loss_total"] = float(total)
    gradients = tape.gradient(total, training_model.trainable_variables)
    for variable, value in zip(training_model.weights, start):
        variable.assign(value)
    logs = training_model.train_on_batch(inputs, targets, return_dict=True)
    return losses, [None if gradient is None else keras.ops.convert_to_numpy(gradient) for gradient in gradients], logs
