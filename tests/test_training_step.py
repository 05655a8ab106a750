"""training.step: the paper recipe's options are train.py's defaults; image ids map to indices."""
import types

import pytest

import train
from training import recipes
from training.step import image_indices, paper_recipe_options


def test_paper_recipe_options_are_train_pys_defaults():
    parser = train.build_parser()
    parser.set_defaults(**recipes.RECIPES["paper"])
    options = paper_recipe_options()
    for name in ("lr", "loss_weights", "no_freeze_bn", "freeze_backbone", "bn_momentum"):
        assert getattr(options, name) == parser.get_default(name), name
    assert options.run_eagerly


def test_image_ids_are_file_stems_in_the_order_given():
    paths = ["/d/data/08/rgb/0003.png", "/d/data/08/rgb/0224.png", "/d/data/08/rgb/0010.png"]
    generator = types.SimpleNamespace(image_path=lambda index: paths[index], size=lambda: len(paths))
    assert image_indices(generator, ["0224", "3", "08/0010"], "train") == [1, 0, 2]
    with pytest.raises(ValueError, match=r"image id '0999' is not among the 3 images of the train split"):
        image_indices(generator, ["0999"], "train")
