"""training.recipes: the loss-weight parser, the number types train.py uses, and recipes checked through the types."""
import argparse

import pytest

import train
from core import cli
from core.config import LOSS_WEIGHTS
from training import recipes


@pytest.mark.parametrize("kind, good, bad", [
    (cli.momentum, {"0": 0.0, "0.9": 0.9, "0.997": 0.997}, {"1": r"not in \[0, 1\)", "2": r"not in \[0, 1\)",
                                                              "-0.1": r"^-0.1 is not in \[0, 1\)$", "x": "'x' is not a number"}),
    (cli.input_size, {"128": 128, "512": 512, "1536": 1536},
     {"100": "e.g. 128$", "200": "e.g. 128 or 256", "0": "e.g. 128$", "-128": "e.g. 128$", "12.8": "not a whole number"}),
    (cli.seed, {"0": 0, "4294967295": 2**32 - 1}, {"-1": r"not in \[0, 4294967295\]", "4294967296": "not in"}),
])  # fmt: skip
def test_option_types_accept_their_range_and_say_what_is_wrong(kind, good, bad):
    for text, value in good.items():
        assert kind(text) == value and type(kind(text)) is type(value)
    for text, message in bad.items():
        with pytest.raises(argparse.ArgumentTypeError, match=message):
            kind(text)


def test_loss_weights_name_the_weight_and_the_bad_value():
    assert recipes.parse_loss_weights("transformation=0.5") == {**LOSS_WEIGHTS, "transformation": 0.5}
    assert recipes.parse_loss_weights(" classification = 2 , ") == {**LOSS_WEIGHTS, "classification": 2.0}
    assert recipes.parse_loss_weights("regression=0")["regression"] == 0.0  # turns that loss off
    for text, message in [
        ("classification=abc", "^classification: 'abc' is not a number$"),
        ("regression=-1", "^regression: -1 must be a finite number >= 0$"),
        ("regression=inf", "regression: inf must be"),
        ("rotation=1", r"names \['classification', 'regression', 'transformation'\], got 'rotation=1'"),
        ("classification", "got 'classification'"),
        ("regression=1,regression=2", "regression is given twice"),
    ]:
        with pytest.raises(argparse.ArgumentTypeError, match=message):
            recipes.parse_loss_weights(text)


def test_recipe_values_go_through_the_options_types():
    parser = train.build_parser()  # validates the shipped recipes
    for bad, message in [
        ({"bn_momentum": 1.5}, r"recipe 'bad': bn_momentum = 1.5; 1.5 is not in \[0, 1\)"),
        ({"input_size": 200}, r"recipe 'bad': input_size = 200; 200 is not a positive multiple of 128"),
        ({"input_size": 256.0}, r"recipe 'bad': input_size = 256.0; expected int"),
        ({"time_budget": -1.0}, r"recipe 'bad': time_budget = -1.0; -1.0 must be a positive number"),
        ({"score_threshold": 1.5}, r"recipe 'bad': score_threshold = 1.5; 1.5 is not in \[0, 1\]"),
        ({"warmup_steps": -3}, r"recipe 'bad': warmup_steps = -3; -3 must be 0 or more"),
        ({"loss_weights": {"classification": -1.0}}, r"loss_weights = .*classification: -1.0 must be a finite"),
        ({"lr": True}, r"recipe 'bad': lr = True; expected float"),
    ]:
        with pytest.raises(recipes.RecipeError, match=message):
            recipes.validate_recipes(parser, {"bad": bad})
    recipes.validate_recipes(parser, {"good": {"lr": 1, "input_size": 384, "bn_momentum": 0.0, "seed": 3,
                                               "loss_weights": {"transformation": 0.5}}})  # fmt: skip


def test_the_custom_objects_demo_is_bounded_by_steps_and_its_poses_are_not_trivial():
    """SCALE=demo of scripts/custom_objects.sh (issue 23): the cpu-custom recipe runs a fixed number of
    steps; the rendered poses span >= 30° of rotation and >= 200 mm of depth within 600-1200 mm."""
    import pathlib
    import re

    args = train.parse_args(["--recipe", "cpu-custom", "bop", "."])
    assert args.time_budget is None
    assert (args.epochs, args.steps, args.batch_size, args.input_size) == (28, 100, 2, 256)
    assert args.drop_connect_rate == 0.0 and args.transformation_loss == "separate" and args.pose_prior == "data"
    assert train.parse_args(["bop", "."]).pose_prior == "zero"  # the original's start, outside the recipe
    script = (pathlib.Path(__file__).resolve().parents[1] / "scripts" / "custom_objects.sh").read_text()
    assert "--time-budget" not in script
    demo = script[script.index("\n  demo)"):script.index(";;", script.index("\n  demo)"))]
    render = re.search(r'RENDER="\$\{RENDER:-(.*)\}"', demo).group(1)
    value = {name: float(number) for name, number in re.findall(r"--([a-z-]+) ([0-9.]+)", render)}
    assert value["max-rotation-deg"] >= 30
    assert value["min-depth"] >= 600 and value["max-depth"] <= 1200 and value["max-depth"] - value["min-depth"] >= 200
    assert 'RECIPE="${RECIPE:-cpu-custom}"' in demo


def test_the_demo_is_bounded_by_steps_not_time():
    """make demo runs every epoch of its recipe on every machine: no time budget in the recipe or the script."""
    import pathlib

    import train

    args = train.parse_args(["--recipe", "cpu-demo", "occlusion", "."])
    assert args.time_budget is None
    assert (args.epochs, args.steps, args.batch_size) == (5, 100, 2)
    script = (pathlib.Path(__file__).resolve().parents[1] / "scripts" / "demo.sh").read_text()
    assert "--time-budget" not in script
