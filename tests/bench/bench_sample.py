"""Median time of one training sample at φ=0 on one core.

One sample = load a 640x480 real image and its mask, 6D and colour augmentation, preprocessing
and the targets over all 49,104 anchors (issue 3 target: median <= 40 ms on one core).

    taskset -c 0 python tests/bench/bench_sample.py --root ../shared/data/lmo_sample/bop
"""
import argparse
import os
import statistics
import sys
import time

# One core: set before NumPy/OpenCV start their thread pools.
for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(variable, "1")

import cv2

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..")))

TARGET_MS = 40.0


def build_parser():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    repo = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
    parser.add_argument("--root", default=os.path.join(repo, "..", "shared", "data", "lmo_sample", "bop"),
                        help="BOP dataset root (default: the real LM-O sample)")
    parser.add_argument("--layout", choices=("bop", "occlusion"), default="bop",
                        help="reader: bop (--root is the BOP folder) or occlusion (Linemod_preprocessed)")
    parser.add_argument("--split", default="test", help="BOP split folder (default: test)")
    parser.add_argument("--repeats", type=int, default=5, help="passes over the images (default: 5)")
    parser.add_argument("--phi", type=int, default=0, help="EfficientPose phi (default: 0)")
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    cv2.setNumThreads(1)
    if args.layout == "bop":
        from generators.bop import BOPGenerator

        generator = BOPGenerator(args.root, train=True, split=args.split, phi=args.phi,
                                 six_dof_augmentation=True, color_augmentation=True)
    else:
        from generators.occlusion import OcclusionGenerator

        generator = OcclusionGenerator(args.root, train=True, phi=args.phi,
                                       six_dof_augmentation=True, color_augmentation=True)
    generator.load_sample(0)  # warm-up: imports, caches
    times = []
    for repeat in range(args.repeats):
        generator.epoch = repeat
        for image_index in range(generator.size()):
            start = time.perf_counter()
            sample = generator.load_sample(image_index)
            times.append((time.perf_counter() - start) * 1000.0)
            assert sample["targets"]["transformation"].shape[0] == len(generator.anchors)
    median = statistics.median(times)
    print(f"reader {type(generator).__name__}, {generator.size()} images x {args.repeats}, "
          f"input {generator.input_size}, {len(generator.anchors)} anchors, "
          f"objects per image {len(generator.load_annotations(0)['labels'])}")
    print(f"per-sample time: median {median:.1f} ms, p90 {sorted(times)[int(0.9 * len(times))]:.1f} ms, "
          f"min {min(times):.1f} ms (target <= {TARGET_MS:.0f} ms)")
    return median


if __name__ == "__main__":
    main()
