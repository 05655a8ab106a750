"""Training recipes: the paper's hyper-parameters and the named CPU recipes of ``train.py --recipe``.

A recipe is a set of defaults for train.py's options, keyed by the option's argparse ``dest``.
:func:`validate_recipes` checks every key and value against the parser when it is built, through
the option's own type, so a misspelt key or a value the option would not accept fails at start-up,
naming the recipe. ``--loss-weights``' type, :func:`parse_loss_weights`, lives here too; the
number types are ``core.cli``'s.

Example:
    >>> RECIPES["cpu-demo"]["epochs"], RECIPES["cpu-demo"]["batch_size"]
    (5, 2)
"""
import argparse
import math

from core import cli
from core.config import LOSS_WEIGHTS

# ReduceLROnPlateau of the original train.py, on the mean point distance (mm).
PLATEAU_FACTOR = 0.5
PLATEAU_PATIENCE = 25
PLATEAU_MIN_DELTA = 1e-4
PLATEAU_MIN_LR = 1e-7
PLATEAU_MONITOR = "MixedAveragePointDistanceMean_in_mm"

STRATEGIES = ("default", "mirrored", "multi-worker")

# Named recipes: defaults for the options below, found by the learning benchmarks on 2 CPU cores
# from random initialisation. ``paper`` changes nothing: it is the original's training, step for
# step (tests/e2e/test_training_parity.py): Adam with per-variable clipnorm, batch 1, every batch norm
# frozen except the BiFPN node ones, which the original's freeze_bn leaves training with batch
# statistics and which stay so for fidelity (model._freeze). ``overfit`` and ``cpu-demo``
# deliberately differ from it, because they start from random weights instead of the paper's
# COCO-pretrained ones: EVERY batch norm trains (--no-freeze-bn) with momentum 0.9 instead of
# 0.997, at input 256 instead of φ's 512, with 8 images per batch (cpu-demo: 2), a 10x learning rate with warm-up
# and cosine decay, and no augmentation.
_OVERFIT_RECIPE = {
    "lr": 1e-3,
    "warmup_steps": 25,
    "input_size": 256,
    "batch_size": 8,
    "no_freeze_bn": True,
    "bn_momentum": 0.9,
    "no_color_augmentation": True,
    "no_6dof_augmentation": True,
    "steps": 25,
    "epochs": 20,
    "lr_schedule": "cosine",
}

RECIPES = {
    "paper": {},
    # tests/bench/bench_overfit.py: memorise 8 images of one object (no augmentation).
    # Trainable BN at batch 1 learns fast but its per-image statistics differ from the moving
    # averages inference uses (no detections at evaluation); frozen BN from random weights is an
    # unnormalised network that learns classification very slowly. A batch of all 8 images makes
    # batch and moving statistics agree.
    "overfit": _OVERFIT_RECIPE,
    # make demo (scripts/demo.sh): learn a small, easy synthetic Occlusion-layout dataset (3 objects,
    # 940 training / 60 test images, rotations within 20° of an upright view, depth 390-410 mm) in
    # 5 epochs of 100 steps of 2 images, evaluated after every epoch. Bounded by steps, never by
    # time: the same seed gives the same numbers on a slow and a fast machine. Batch 2 instead of 8:
    # about 3x the updates in the same wall time (on 2 cores a step of 2 images costs about a third
    # of one of 8); the batch norms' statistics of 2 images still match their moving averages (batch 1
    # does not, see ``overfit``). docs/benchmarks.md has what each lever measured.
    "cpu-demo": {**_OVERFIT_RECIPE, "batch_size": 2, "steps": 100, "epochs": 5, "eval_every": 1},
    # SCALE=demo of scripts/custom_objects.sh (docs/custom_objects.md): 3 of the user's CAD models
    # rendered at 600-800 mm, within 30° of a canonical view, 2000 training images; cpu-demo's
    # batch of 2 for 28 epochs of 100 steps (2800 steps, each training image seen 2.8 times; 2000
    # steps reached 19.0% ADD(-S), 2800 reach 27.3% in 35 minutes on 2 cores), evaluated every 4th
    # epoch (an evaluation of the 100 test images adds 10-20 s to its epoch), with the separate
    # transformation loss: over a 200 mm depth range the translation error stays large for long,
    # and under the paper's ADD it drowns the rotation's gradient (core.config); and without the
    # backbone's stochastic depth, noise that a model this far from fitting its training images
    # (27.6% ADD(-S) on them, 26.7% on the test images) does not need: 27.3% instead of 26.7%, in
    # 35 minutes; and with the pose heads started at the training split's mean pose
    # (--pose-prior data: the heads otherwise start at the identity rotation at depth 0, 700 mm and
    # 117° away): the translation error after 400 steps 52 mm instead of 67, and the same 27% at the end.
    # docs/custom_objects.md has what it reaches and the levers measured.
    "cpu-custom": {**_OVERFIT_RECIPE, "batch_size": 2, "steps": 100, "epochs": 28, "eval_every": 4,
                   "transformation_loss": "separate", "drop_connect_rate": 0.0, "pose_prior": "data"},
}




def parse_loss_weights(text):
    """``--loss-weights``: 'name=value,...' over :data:`LOSS_WEIGHTS` (names not given keep theirs).

    A weight must be a number >= 0 (0 turns that loss off). NaN is let through on purpose: it makes
    the first step's loss NaN, which stops the run at once with a message (the NaN guard's test).
    """
    weights, given = dict(LOSS_WEIGHTS), set()
    for item in text.split(","):
        if not item.strip():
            continue
        name, _, value = item.partition("=")
        name, value = name.strip(), value.strip()
        if name not in weights or not value:
            raise argparse.ArgumentTypeError(
                f"expected name=value pairs with names {sorted(weights)}, got {item.strip()!r}"
            )
        if name in given:
            raise argparse.ArgumentTypeError(f"{name} is given twice")
        try:
            number = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: {value!r} is not a number") from None
        if number < 0 or number == math.inf:
            raise argparse.ArgumentTypeError(f"{name}: {value} must be a finite number >= 0")
        weights[name] = number
        given.add(name)
    return weights






# The Python type of each option type's values, for the recipes' type check.
VALUE_KINDS = {
    int: int, float: float, cli.positive_int: int, cli.non_negative_int: int, cli.thread_count: int,
    cli.positive_float: float, cli.probability: float, cli.momentum: float, cli.input_size: int, cli.seed: int,
}  # fmt: skip


def _option_text(key, value):
    flag = "--" + key.replace("_", "-")
    if value is True:
        return flag
    if isinstance(value, dict):
        return f"{flag} " + ",".join(f"{name}={weight:g}" for name, weight in value.items())
    return f"{flag} {value:g}" if isinstance(value, float) else f"{flag} {value}"


def recipe_help():
    """One line per recipe with the options it sets, for ``--help``."""
    lines = []
    for name, settings in RECIPES.items():
        described = " ".join(_option_text(key, value) for key, value in settings.items())
        lines.append(f"{name}: {described or 'the paper recipe (the defaults)'}")
    return "; ".join(lines)


class RecipeError(ValueError):
    """A recipe names an option train.py does not have, or a value the option refuses."""


def validate_recipes(parser, recipes=None):
    """Checks every recipe key against ``parser``'s options and every value against the option's type.

    Args:
        parser (argparse.ArgumentParser): train.py's parser.
        recipes (dict | None): name -> settings (default: :data:`RECIPES`).

    Raises:
        RecipeError: the recipe, the key and what is wrong.
    """
    actions = {action.dest: action for action in parser._actions}  # argparse has no public lookup by dest
    for name, settings in (RECIPES if recipes is None else recipes).items():
        for key, value in settings.items():
            action = actions.get(key)
            if action is None or key in ("help", "recipe"):
                raise RecipeError(f"recipe {name!r}: {key!r} is not an option of train.py")
            if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
                if not isinstance(value, bool):
                    raise RecipeError(f"recipe {name!r}: {key} = {value!r}; the flag takes True or False")
                continue
            if action.choices is not None and value not in action.choices:
                raise RecipeError(f"recipe {name!r}: {key} = {value!r}; choose from {list(action.choices)}")
            _check_value(name, key, value, action.type)


def _check_value(recipe, key, value, kind):
    """The recipe's value goes through the option's own type, as the same text on the command line would."""
    if kind is None or kind is str:
        return
    expected = VALUE_KINDS.get(kind)
    if expected is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                 or (expected is int and not isinstance(value, int))):
        raise RecipeError(f"recipe {recipe!r}: {key} = {value!r}; expected {expected.__name__}")
    if isinstance(value, dict):
        text = ",".join(f"{name}={number!r}" for name, number in value.items())
    else:
        text = repr(value) if isinstance(value, float) else str(value)
    try:
        kind(text)
    except (argparse.ArgumentTypeError, ValueError, TypeError) as error:
        raise RecipeError(f"recipe {recipe!r}: {key} = {value!r}; {error}") from None
