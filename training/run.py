"""What a training run is besides its model: output folders, seed, names, ``training_info.json``.

Example:
    >>> best_checkpoint_name(argparse.Namespace(phi=0, dataset_type="linemod"), "ADD")  # doctest: +SKIP
    'phi_0_linemod_best_ADD.weights.h5'
"""
import importlib.util
import os
import sys
import tempfile

import keras

from core import run_config
from training.checkpoints import LAST_WEIGHTS_FILENAME


class SnapshotPathError(OSError):
    """The snapshot (or log) folder cannot be created or written."""


def check_writable_dir(path, what="--snapshot-path"):
    """Creates ``path`` if needed and proves that a file can be written there.

    Args:
        path (str): the folder.
        what (str): the option name, for the message.

    Raises:
        SnapshotPathError: naming the folder and the reason.
    """
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write_test_"):
            pass
    except OSError as error:
        raise SnapshotPathError(f"{what} {path!r} is not writable: {error.strerror or error}") from error


def prepare_output_folders(args):
    """Creates and checks every folder the run writes to, before any data is read or model built.

    Without the tensorboard package, ``args.tensorboard_dir`` is cleared (with a warning).

    Raises:
        SnapshotPathError: a folder cannot be written.
    """
    check_writable_dir(args.snapshot_path, "--snapshot-path")
    if args.tensorboard_dir and importlib.util.find_spec("tensorboard") is None:
        print("warning: the tensorboard package is not installed (pip install tensorboard); "
              "no TensorBoard logs will be written", file=sys.stderr)  # fmt: skip
        args.tensorboard_dir = ""
    if args.tensorboard_dir:
        check_writable_dir(args.tensorboard_dir, "--tensorboard-dir")
    if args.validation_image_save_path:
        check_writable_dir(args.validation_image_save_path, "--validation-image-save-path")


def seed_everything(args):
    """Seeds weights, shuffling and augmentation with ``args.seed`` (drawn and printed when None)."""
    if args.seed is None:
        args.seed = int.from_bytes(os.urandom(4), "little") % (2**31)
        print(f"seed: {args.seed} (pass --seed {args.seed} to repeat this run)")
    keras.utils.set_random_seed(args.seed)


def input_size_of(args):
    """The network input size this run uses (``run_config.resolve_input_size``)."""
    return run_config.resolve_input_size(args.phi, args.input_size)


def monitored_metric(args, generator):
    """The metric whose best value is checkpointed, as the original chose it."""
    if args.dataset_type == "linemod":
        label = generator.object_id_to_label(args.object_id)
        return "ADD-S" if generator.is_symmetric(label) else "ADD"
    return "ADD(-S)"


def best_checkpoint_name(args, monitor):
    """File name of the best checkpoint, the original's pattern with Keras 3's weights suffix."""
    return f"phi_{args.phi}_{args.dataset_type}_best_{monitor}.weights.h5"


def write_training_info(args, generator, snapshot_path, monitor):
    """The run configuration (``training_info.json``) every command reads next to the checkpoints.

    Returns:
        core.run_config.RunConfig: what was written.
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
        dataset_path=os.path.abspath(dataset_path(args)),
        object_id=getattr(args, "object_id", None),
        monitor=monitor,
        best_checkpoint=best_checkpoint_name(args, monitor),
        last_checkpoint=LAST_WEIGHTS_FILENAME,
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
        path = os.path.join(dataset_path(args), "models", name)
    return os.path.abspath(path) if os.path.isfile(path) else None


def dataset_path(args):
    """The dataset root the dataset subcommand was given ('' when none)."""
    for name in ("linemod_path", "occlusion_path", "bop_path", "dataset_path", "path"):
        if getattr(args, name, None):
            return getattr(args, name)
    return ""
