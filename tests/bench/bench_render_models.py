"""Images per second of ``synthesize.py --models`` with real LM-O models (render + write one image).

Target (issue 14): at least 10 images/s at 640x480 with 3 objects on the 2-core CI machine. The
LM-O models have 5-45k faces; the default picks ape (12k), cat (31k) and driller (25k faces).
Loading the ASCII PLYs is a one-off cost, reported apart. Run under the heavy lock:

    flock /tmp/heavy.lock .venv/bin/python tests/bench/bench_render_models.py
"""

import argparse
import pathlib
import sys
import tempfile
import time

import numpy as np

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO_ROOT))

import synthesize

TARGET_IMAGES_PER_SECOND = 10.0
DEFAULT_MODELS = REPO_ROOT.parent / "shared" / "data" / "lmo_sample" / "bop" / "models"
DEFAULT_OBJECT_IDS = "1,6,8"


def bench(args, out_dir, **photo_options):
    """Per-image seconds of ``Synthesizer.add_image`` and the seconds to load the models."""
    start = time.perf_counter()
    synthesizer = synthesize.Synthesizer(
        out_dir, layout=args.layout, num_images=args.num_images + args.warmup, seed=args.seed,
        width=args.width, height=args.height, models_dir=args.models,
        object_ids=[int(i) for i in args.object_ids.split(",")], **photo_options,
    )  # fmt: skip
    load_seconds = time.perf_counter() - start
    seconds = []
    for image_id in range(args.num_images + args.warmup):
        start = time.perf_counter()
        synthesizer.add_image(image_id)
        if image_id >= args.warmup:
            seconds.append(time.perf_counter() - start)
    synthesizer.finish()
    faces = [len(obj.mesh.faces) for obj in synthesizer.objects]
    return np.array(seconds), load_seconds, faces


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default=str(DEFAULT_MODELS), help="BOP or Linemod models folder")
    parser.add_argument("--object-ids", default=DEFAULT_OBJECT_IDS, help=f"(default: {DEFAULT_OBJECT_IDS})")
    parser.add_argument("--layout", default="bop", choices=synthesize.LAYOUTS)
    parser.add_argument("--num-images", type=int, default=20, help="timed images (default: 20)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed images first (default: 2)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if not pathlib.Path(args.models).is_dir():
        print(f"skipped: no models folder at {args.models}")
        return {}
    results = {}
    variants = {"plain": {}, "varied+blur+noise": {"lighting": "varied", "blur": 1.0, "noise": 3.0}}
    for name, options in variants.items():
        with tempfile.TemporaryDirectory() as out_dir:
            seconds, load_seconds, faces = bench(args, out_dir, **options)
        rate = 1.0 / np.median(seconds)
        results[name] = rate
        verdict = "ok" if rate >= TARGET_IMAGES_PER_SECOND else "BELOW TARGET"
        print(
            f"{args.layout} {args.width}x{args.height}, objects {args.object_ids} ({'/'.join(map(str, faces))} faces), "
            f"{name}: median {1000 * np.median(seconds):.1f} ms/img (p90 {1000 * np.percentile(seconds, 90):.1f}) "
            f"-> {rate:.1f} img/s [target >= {TARGET_IMAGES_PER_SECOND:.0f}: {verdict}]; models loaded in {load_seconds:.1f} s"
        )
    return results


if __name__ == "__main__":
    main()
