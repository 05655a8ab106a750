"""Times eval.metrics.adds on M x M model points (issue 2 target: under 5 ms for M = 500).

Usage:
    flock /tmp/heavy.lock .venv/bin/python tests/bench/bench_adds.py [--points 500] [--calls 200]
"""
import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))

from core.geometry import axis_angle_to_matrix
from eval.metrics import adds

TARGET_MS = 5.0


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=500, help="number of model points M")
    parser.add_argument("--calls", type=int, default=200, help="timed calls (the median is reported)")
    parser.add_argument("--warmup", type=int, default=20, help="untimed calls first")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random model and poses")
    return parser.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    rng = np.random.default_rng(args.seed)
    points = rng.uniform(-50.0, 50.0, size=(args.points, 3))
    R_gt = axis_angle_to_matrix(rng.normal(size=3))
    R_est = axis_angle_to_matrix(rng.normal(scale=0.1, size=3)) @ R_gt
    t_gt = np.array([10.0, -20.0, 800.0])
    t_est = t_gt + rng.normal(scale=5.0, size=3)
    for _ in range(args.warmup):
        adds(R_est, t_est, R_gt, t_gt, points)
    durations_ms = []
    for _ in range(args.calls):
        start = time.perf_counter()
        adds(R_est, t_est, R_gt, t_gt, points)
        durations_ms.append(1e3 * (time.perf_counter() - start))
    median = float(np.median(durations_ms))
    print(
        f"adds on {args.points} x {args.points} points: median {median:.3f} ms, "
        f"p90 {np.percentile(durations_ms, 90):.3f} ms over {args.calls} calls "
        f"(target < {TARGET_MS} ms: {'met' if median < TARGET_MS else 'NOT met'})"
    )
    return median


if __name__ == "__main__":
    main()
