"""The data streams of a training run: augmented training batches, evaluation and validation data.

Example:
    >>> train_generator, evaluation_generator = create_generators(args)  # doctest: +SKIP
"""
import generators
from generators.epoch import EpochDataset


def create_generators(args):
    """The training generator and the evaluation reader/generator.

    Returns:
        tuple: ``(train_generator, evaluation_generator)``; the evaluation one has no augmentation
        and no shuffling, on ``--eval-split``.
    """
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


def training_dataset(args, train_generator, initial_epoch):
    """The training batches as a function of the step, from the first step after ``initial_epoch``.

    A resumed run thereby sees the batches an uninterrupted run sees (``generators.epoch``).
    """
    return EpochDataset(
        train_generator, initial_epoch * args.steps, args.workers, args.multiprocessing, args.max_queue_size
    )


def create_validation_dataset(args):
    """The test split as a finite PyDataset with targets, for ``--compute-val-loss``."""
    return generators.create_generator(
        args, train=False, batch_size=args.batch_size, phi=args.phi, input_size=args.input_size,
        six_dof_augmentation=False, color_augmentation=False, shuffle=False, seed=args.seed,
    )  # fmt: skip
