"""Images per second of synthesize.py (render + write every file of one image).

Target (issue 3): at least 10 images/s at 640x480 with 3 objects on the 2-core CI machine.
Run under the heavy lock so other jobs do not pollute the timing:

    flock /tmp/heavy.lock .venv/bin/python tests/bench/bench_synthesize.py
"""

import argparse
import pathlib
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))

import synthesize

TARGET_IMAGES_PER_SECOND = 10.0


def bench_layout(layout, args, out_dir):
    """Per-image seconds of ``Synthesizer.add_image``, and the one-off ``finish`` time."""
    extra = {"instances_per_object": args.instances} if layout == "bop" else {}
    synthesizer = synthesize.Synthesizer(
        out_dir, layout=layout, num_objects=args.num_objects, num_images=args.num_images + args.warmup,
        seed=args.seed, width=args.width, height=args.height, **extra,
    )  # fmt: skip
    seconds = []
    for image_id in range(args.num_images + args.warmup):
        start = time.perf_counter()
        synthesizer.add_image(image_id)
        if image_id >= args.warmup:
            seconds.append(time.perf_counter() - start)
    start = time.perf_counter()
    synthesizer.finish()
    return np.array(seconds), time.perf_counter() - start


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", nargs="+", choices=synthesize.LAYOUTS, default=list(synthesize.LAYOUTS))
    parser.add_argument("--num-objects", type=int, default=3, help="objects per image (default: 3)")
    parser.add_argument("--num-images", type=int, default=20, help="timed images per layout (default: 20)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed images first (default: 2)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--instances", type=int, default=1, help="instances per object in the bop layout (default: 1)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    results = {}
    print(f"synthesize: {args.width}x{args.height}, {args.num_objects} objects, median over {args.num_images} images")
    for layout in args.layouts:
        with tempfile.TemporaryDirectory() as out_dir:
            seconds, finish = bench_layout(layout, args, out_dir)
        rate = 1.0 / np.median(seconds)
        results[layout] = rate
        verdict = "ok" if rate >= TARGET_IMAGES_PER_SECOND else "BELOW TARGET"
        print(
            f"  {layout:<9s} median {1000 * np.median(seconds):6.1f} ms/img  (p90 {1000 * np.percentile(seconds, 90):6.1f} ms)"
            f"  -> {rate:5.1f} img/s  [target >= {TARGET_IMAGES_PER_SECOND:.0f}: {verdict}]  finish {1000 * finish:.0f} ms"
        )
    return results


if __name__ == "__main__":
    main()
