"""Dataset readers; the command-line dataset subcommands shared by train.py, evaluate.py, debug.py.

``import generators`` stays light (no TensorFlow): the readers are imported when a generator is
created.

Example:
    >>> import argparse
    >>> parser = argparse.ArgumentParser()
    >>> add_dataset_subparsers(parser)
    >>> parser.parse_args(["linemod", "data/Linemod_preprocessed", "--object-id", "8"]).object_id
    8
"""
import argparse

from core import cli

DATASET_TYPES = ("linemod", "occlusion", "bop")
# Command-line options passed on to keras.utils.PyDataset when a command defines them.
_PYDATASET_OPTIONS = {"workers": "workers", "multiprocessing": "use_multiprocessing", "max_queue_size": "max_queue_size"}


def add_dataset_subparsers(parser):
    """Adds the ``linemod PATH --object-id N | occlusion PATH | bop PATH`` subcommands.

    The chosen one is stored in ``args.dataset_type``; the root in ``args.linemod_path``,
    ``args.occlusion_path`` or ``args.bop_path``.

    Args:
        parser (argparse.ArgumentParser): the command's parser.

    Returns:
        argparse._SubParsersAction: the subparsers, for commands that add options.
    """
    subparsers = parser.add_subparsers(
        title="dataset", dest="dataset_type", metavar="{linemod,occlusion,bop}",
        help="dataset layout (see README.md, Datasets)",
    )
    subparsers.required = True
    linemod = subparsers.add_parser("linemod", help="Linemod_preprocessed, one object (data/NN)")
    linemod.add_argument("linemod_path", help="the Linemod_preprocessed folder")
    linemod.add_argument("--object-id", type=cli.positive_int, required=True, help="Linemod object id, e.g. 8 for the driller")
    occlusion = subparsers.add_parser("occlusion", help="Occlusion-Linemod (Linemod_preprocessed/data/02), all objects")
    occlusion.add_argument("occlusion_path", help="the Linemod_preprocessed folder holding data/02")
    bop = subparsers.add_parser("bop", help="BOP layout (scene_gt.json, mask/, models_info.json)")
    bop.add_argument("bop_path", help="the BOP dataset folder (with models/ and the split folders)")
    bop.add_argument("--train-split", default=None,
                     help="training split folder (default: the first of train, train_pbr, train_real, train_synt)")
    bop.add_argument("--test-split", default="test", help="test split folder (default: test)")
    bop.add_argument("--object-ids", type=_object_ids, default=None,
                     help="comma-separated BOP object ids to train or evaluate, in class order (default: every "
                          "object of models_info.json); instances of other objects are not read")
    bop.add_argument("--min-visible-fraction", type=cli.probability, default=None,
                     help="training split: skip instances with visib_fract (scene_gt_info.json) below this "
                          "(default: 0.1, BOP's rule that only instances at least 10%% visible are targets; the "
                          "test split keeps all, its BOP19 targets decide what counts)")
    return subparsers


def _object_ids(text):
    """``--object-ids 1,5,6`` -> [1, 5, 6]."""
    try:
        ids = [int(value) for value in text.split(",") if value.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not ids or min(ids) < 1 or len(set(ids)) != len(ids):
        raise argparse.ArgumentTypeError(f"expected distinct BOP object ids >= 1, got {text!r}")
    return ids


def create_generator(args, train=True, **kwargs):
    """The reader chosen by :func:`add_dataset_subparsers`' arguments.

    Args:
        args (argparse.Namespace): parsed command line.
        train (bool): the training split (and training defaults) when True.
        **kwargs: passed to the generator (batch_size, phi, input_size, augmentation switches,
            seed, ...). ``workers``, ``multiprocessing`` and ``max_queue_size`` are taken from
            ``args`` when the command defines them and ``kwargs`` does not.

    Returns:
        generators.common.Generator
    """
    for option, keyword in _PYDATASET_OPTIONS.items():
        if keyword not in kwargs and getattr(args, option, None) is not None:
            kwargs[keyword] = getattr(args, option)
    if kwargs.get("input_size") is None:
        kwargs.pop("input_size", None)
    if args.dataset_type == "linemod":
        from generators.linemod import LinemodGenerator

        return LinemodGenerator(args.linemod_path, object_id=args.object_id, train=train, **kwargs)
    if args.dataset_type == "occlusion":
        from generators.occlusion import OcclusionGenerator

        return OcclusionGenerator(args.occlusion_path, train=train, **kwargs)
    if args.dataset_type == "bop":
        from generators.bop import BOPGenerator

        split = getattr(args, "train_split", None) if train else getattr(args, "test_split", "test")
        if train:  # the test split keeps every instance: its BOP19 targets decide what counts
            kwargs.setdefault("min_visible_fraction", getattr(args, "min_visible_fraction", None))
        if getattr(args, "object_ids", None):
            kwargs.setdefault("object_ids", args.object_ids)
        return BOPGenerator(args.bop_path, train=train, split=split, **kwargs)
    raise ValueError(f"unknown dataset type {args.dataset_type!r}; expected one of {DATASET_TYPES}")
