"""Learning benchmark: φ=0 from random initialisation memorises 8 synthetic images of one object.

A pipeline that cannot overfit a handful of images has a bug (target encoding, loss units,
rotation scaling, camera parameters), so this is the first check of learning. It synthesises a
Linemod-layout dataset with one object and 8 training images, trains with ``train.py --recipe
overfit`` (override anything with extra train.py options after ``--``), evaluates ADD on those same
training images every ``--eval-every`` epochs, and prints the curve, the steps and the wall time.

Usage::

    flock /tmp/heavy.lock .venv/bin/python tests/bench/bench_overfit.py [--out DIR] [--target 0.9]
        [-- extra train.py options, e.g. --lr 3e-4 --epochs 40]
"""
import argparse
import json
import math
import os
import sys
import time

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, REPO_ROOT)

NUM_TRAIN_IMAGES = 8
TARGET_ADD = 0.9


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="/tmp/bench_overfit", help="work folder (dataset, snapshots)")
    parser.add_argument("--seed", type=int, default=0, help="dataset and training seed")
    parser.add_argument("--eval-every", type=int, default=2, help="evaluate every N epochs")
    parser.add_argument("--target", type=float, default=TARGET_ADD, help="ADD to reach (default 0.9)")
    parser.add_argument("--object-kind-seed", type=int, default=0, help="synthesize seed (chooses the object)")
    parser.add_argument("train_options", nargs=argparse.REMAINDER, help="extra train.py options after --")
    return parser.parse_args(argv)


def make_dataset(root, seed):
    """One object, 8 training images (and 2 test images the benchmark does not use)."""
    import synthesize

    if not os.path.isdir(os.path.join(root, "data")):
        synthesize.synthesize(root, layout="linemod", num_objects=1, num_images=NUM_TRAIN_IMAGES + 2, seed=seed,
                              train_fraction=NUM_TRAIN_IMAGES / (NUM_TRAIN_IMAGES + 2))
    return 1  # the first synthetic object takes LM-O id 1


def main(argv=None):
    args = parse_args(argv)
    import train

    dataset = os.path.join(args.out, "dataset")
    object_id = make_dataset(dataset, args.object_kind_seed)
    snapshots = os.path.join(args.out, "snapshots")
    extra = [option for option in args.train_options if option != "--"]
    train_argv = [
        "--recipe", "overfit", "--seed", str(args.seed), "--eval-split", "train",
        "--eval-every", str(args.eval_every), "--snapshot-path", snapshots, "--overwrite",
        "--tensorboard-dir", os.path.join(args.out, "logs"), "--verbose", "2",
        *extra, "linemod", dataset, "--object-id", str(object_id),
    ]  # fmt: skip
    print("train.py " + " ".join(train_argv), flush=True)
    start = time.perf_counter()
    history = train.main(train_argv)
    wall = time.perf_counter() - start
    parsed = train.parse_args(train_argv)
    curve = [
        (epoch + 1, value)
        for epoch, value in enumerate(history.history.get("ADD", []))
        if value is not None and not math.isnan(value)
    ]
    steps_per_epoch = parsed.steps
    print("\nADD on the 8 training images (epoch, step, ADD):")
    reached = None
    for epoch, value in curve:
        print(f"  epoch {epoch:4d}  step {epoch * steps_per_epoch:6d}  ADD {value:.3f}")
        if reached is None and value >= args.target:
            reached = epoch
    best = max((value for _, value in curve), default=float("nan"))
    summary = {
        "train_argv": train_argv,
        "wall_time_s": wall,
        "steps": parsed.epochs * steps_per_epoch,
        "curve": [{"epoch": e, "step": e * steps_per_epoch, "ADD": v} for e, v in curve],
        "best_ADD": best,
        "reached_target_at_step": None if reached is None else reached * steps_per_epoch,
    }
    print(f"\nbest ADD {best:.3f}; target {args.target} "
          f"{'reached at step ' + str(reached * steps_per_epoch) if reached else 'NOT reached'}; "
          f"{summary['steps']} steps in {wall:.0f} s ({wall / 60:.1f} min)")
    with open(os.path.join(args.out, "bench_overfit.json"), "w", encoding="utf-8") as file:
        json.dump(summary, file, indent=2)
    return summary


if __name__ == "__main__":
    main()
