"""training.data: which split and augmentation each data stream has, and where a resumed stream starts."""
import argparse

import numpy as np
import pytest

import synthesize
from generators.epoch import EpochDataset
from training.data import create_generators, create_validation_dataset, training_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("training_data") / "occlusion")
    synthesize.synthesize(root, layout="occlusion", num_objects=2, num_images=4, seed=5, train_fraction=0.5,
                          width=320, height=240)  # fmt: skip
    return root


def _args(root, **options):
    values = {"dataset_type": "occlusion", "occlusion_path": root, "batch_size": 1, "phi": 0, "input_size": 128,
              "seed": 3, "no_6dof_augmentation": False, "no_color_augmentation": False, "eval_split": "test",
              "steps": 2, "workers": 1, "multiprocessing": False, "max_queue_size": 10}  # fmt: skip
    values.update(options)
    return argparse.Namespace(**values)


def test_evaluation_reads_the_chosen_split_without_augmentation(dataset):
    train_generator, on_test = create_generators(_args(dataset))
    _, on_train = create_generators(_args(dataset, eval_split="train"))
    assert (train_generator.size(), on_test.size(), on_train.size()) == (2, 2, 2)
    np.testing.assert_array_equal(on_train.load_image(0), train_generator.load_image(0))
    assert not np.array_equal(on_test.load_image(0), train_generator.load_image(0))
    # No augmentation and no shuffling: the same batch every time it is asked for.
    np.testing.assert_array_equal(on_test[1][0]["image"], on_test[1][0]["image"])
    validation = create_validation_dataset(_args(dataset))
    np.testing.assert_array_equal(validation[0][0]["image"], on_test[0][0]["image"])


def test_a_resumed_stream_starts_at_the_first_step_after_its_epoch(dataset):
    args = _args(dataset)
    train_generator, _ = create_generators(args)
    uninterrupted = EpochDataset(train_generator, 0, 1, False, 10)
    resumed = training_dataset(args, train_generator, initial_epoch=2)
    for step in range(3):
        assert resumed.sample_indices(step) == uninterrupted.sample_indices(2 * args.steps + step)
