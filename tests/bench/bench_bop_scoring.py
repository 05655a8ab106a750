"""Times BOP19 scoring (VSD, MSSD, MSPD) of 1,000 estimates on 640x480 images (issue 12: < 60 s, one core).

The test split is synthesised once (synthesize.py --layout bop, depth included; its objects have
about 500 vertices) into ``--data`` and reused; only reading the CSV and scoring are timed.

Usage:
    flock /tmp/heavy.lock .venv/bin/python tests/bench/bench_bop_scoring.py [--images 100]
        [--objects 5] [--instances 2] [--data /tmp/bench_bop_scoring]
"""
import os

# One core, as the target says: BLAS and OpenMP pools of one thread.
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse
import pathlib
import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))

import synthesize
from eval.bop import results_io, scoring
from eval.bop.split import BopSplit

TARGET_S = 60.0
# Estimate noise: a few degrees and millimetres, so that the recalls sit between 0 and 1.
ROTATION_NOISE_DEG = 3.0
TRANSLATION_NOISE_MM = 8.0


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=100, help="test images (default: 100)")
    parser.add_argument("--objects", type=int, default=5, help="objects per image (default: 5)")
    parser.add_argument("--instances", type=int, default=2, help="instances of each object per image (default: 2)")
    parser.add_argument("--data", default="/tmp/bench_bop_scoring", help="dataset folder, made once and reused")
    parser.add_argument("--seed", type=int, default=0, help="seed of the dataset and the noise")
    return parser.parse_args(argv)


def _dataset(args):
    root = pathlib.Path(args.data) / f"{args.images}x{args.objects}x{args.instances}_{args.seed}"
    if not (root / "test_targets_bop19.json").is_file():
        start = time.perf_counter()
        synthesize.synthesize(root, layout="bop", num_objects=args.objects, num_images=args.images, seed=args.seed,
                              train_fraction=0.0, width=640, height=480, instances_per_object=args.instances)  # fmt: skip
        print(f"synthesised {args.images} images in {time.perf_counter() - start:.1f} s into {root}")
    return root


def _noisy_estimates(split, targets, rng):
    estimates = results_io.ground_truth_estimates(split, targets, time=0.05)
    for estimate in estimates:
        turn = Rotation.from_rotvec(np.radians(ROTATION_NOISE_DEG) * rng.normal(size=3) / np.sqrt(3)).as_matrix()
        estimate.rotation = turn @ estimate.rotation
        estimate.translation = estimate.translation + rng.normal(0.0, TRANSLATION_NOISE_MM, size=3)
        estimate.score = float(rng.uniform())
    return estimates


def main(argv=None):
    args = parse_args(argv)
    root = _dataset(args)
    split = BopSplit(root, "test")
    targets = split.targets()
    csv = root / "bench_estimates.csv"
    results_io.write_results(csv, _noisy_estimates(split, targets, np.random.default_rng(args.seed)))
    vertices = [len(split.model(obj_id)["points"]) for obj_id in sorted(split.models_info)]
    start = time.perf_counter()
    estimates = results_io.read_results(csv, split)
    scores = scoring.score_results(split, estimates, targets)
    seconds = time.perf_counter() - start
    print(
        f"BOP19 scoring of {scores['num_estimates']} estimates ({scores['num_targets']} targets) on "
        f"{len(targets)} 640x480 images, models of {min(vertices)}-{max(vertices)} vertices, VSD included: "
        f"{seconds:.1f} s on one core (target < {TARGET_S:.0f} s: {'met' if seconds < TARGET_S else 'NOT met'}); "
        f"AR_VSD {scores['AR_VSD']:.3f}, AR_MSSD {scores['AR_MSSD']:.3f}, AR_MSPD {scores['AR_MSPD']:.3f}"
    )
    return seconds


if __name__ == "__main__":
    main()
