"""Training throughput: φ=0 train steps per second at batch 1, peak RSS, and loader overlap.

Measures, in one process on the same compiled train step:

1. steps on pre-generated batches (loading excluded): median step time and steps/s;
2. steps fed by the training PyDataset with ``--workers`` loader threads (6D + colour
   augmentation on, as in the paper recipe): the median interval between consecutive steps, which
   includes any wait for data. The ratio shows whether the loader is the bottleneck (aim: <= 1.10);
3. the peak resident set size of the process.

Reference (issue 5): the original EfficientPose on TF 2.21 takes a median 590 ms per step (Adam,
batch 1, φ=0 at 512) with a peak RSS of 2.5 GB on these 2 cores.

Usage::

    flock /tmp/heavy.lock .venv/bin/python tests/bench/bench_train.py [--steps 30] [--workers 2]
        [--input-size 512] [--no-freeze-bn]
"""
import argparse
import os
import resource
import subprocess
import sys
import time

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, REPO_ROOT)
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import numpy as np

ORIGINAL_MEDIAN_MS = 590.0
ORIGINAL_PEAK_RSS_GB = 2.5
MAX_LOADER_SLOWDOWN = 1.10
# Distinct pre-generated batches, cycled (a few suffice: the step time does not depend on the
# image, and each batch holds ~8 MB of targets that would otherwise inflate the peak RSS).
CACHED_BATCHES = 4
ROUNDS = 2


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="/tmp/bench_train", help="work folder for the synthetic dataset")
    parser.add_argument("--steps", type=int, default=30, help="timed steps per measurement")
    parser.add_argument("--warmup", type=int, default=3, help="untimed steps after tracing")
    parser.add_argument("--workers", type=int, default=2, help="loader threads for measurement 2")
    parser.add_argument("--input-size", type=int, default=512, help="network input size")
    parser.add_argument("--batch-size", type=int, default=1)
    parser.add_argument("--no-freeze-bn", action="store_true", help="trainable batch norm")
    return parser.parse_args(argv)


class StepTimer:
    """Records the wall time at the end of every train batch."""

    def __init__(self):
        import keras

        class _Callback(keras.callbacks.Callback):
            def __init__(self, stamps):
                super().__init__()
                self.stamps = stamps

            def on_train_batch_end(self, batch, logs=None):
                self.stamps.append(time.perf_counter())

        self.stamps = []
        self.callback = _Callback(self.stamps)

    def intervals_ms(self, skip):
        stamps = np.asarray(self.stamps)
        return np.diff(stamps)[skip:] * 1000.0


def _first_batches(train, generator, count):
    from generators.epoch import EpochDataset

    loader = EpochDataset(generator, 0, 1, False, 10)
    return [loader[index] for index in range(count)]


def _cached_dataset(batches):
    import keras

    class _Cached(keras.utils.PyDataset):
        def __init__(self):
            super().__init__(workers=1)

        @property
        def num_batches(self):
            return None  # endless: cycles through ``batches``

        def __len__(self):
            return len(batches)

        def __getitem__(self, index):
            return batches[index % len(batches)]

    return _Cached()


def main(argv=None):
    args = parse_args(argv)
    import train
    from generators.epoch import EpochDataset

    root = os.path.join(args.out, "dataset")
    if not os.path.isdir(os.path.join(root, "data")):
        # In a subprocess, so that rendering does not count in this process' peak RSS.
        code = ("import sys, synthesize; synthesize.synthesize(sys.argv[1], "
                "layout='linemod', num_objects=1, num_images=24, seed=0, train_fraction=0.5)")
        subprocess.run([sys.executable, "-c", code, root],
                       check=True, cwd=REPO_ROOT)
    train_argv = ["--input-size", str(args.input_size), "--batch-size", str(args.batch_size), "--seed", "0",
                  "--workers", str(args.workers)]
    if args.no_freeze_bn:
        train_argv.append("--no-freeze-bn")
    train_args = train.parse_args(train_argv + ["linemod", root, "--object-id", "1"])
    import keras

    keras.utils.set_random_seed(0)
    import generators

    generator = generators.create_generator(train_args, train=True, batch_size=args.batch_size,
                                            input_size=args.input_size, seed=0)
    training_model, _ = train.build_models(train_args, generator.num_classes())
    train.compile_model(training_model, generator, train_args)

    # Trace and warm up first, then time the two feeds alternately in ROUNDS rounds, so that a
    # slow start or a drifting background load does not favour one of them.
    cached = _cached_dataset(_first_batches(train, generator, CACHED_BATCHES))
    timer = StepTimer()
    trace_start = time.perf_counter()
    training_model.fit(cached, steps_per_epoch=args.warmup + 1, epochs=1, verbose=0, callbacks=[timer.callback],
                       shuffle=False)
    trace_s = timer.stamps[0] - trace_start
    cached_ms, workers_ms = [], []
    steps_per_round = max(1, args.steps // ROUNDS)
    for round_index in range(ROUNDS):
        timer = StepTimer()
        training_model.fit(cached, steps_per_epoch=steps_per_round + 1, epochs=1, verbose=0,
                           callbacks=[timer.callback], shuffle=False)
        cached_ms.extend(timer.intervals_ms(skip=0))
        threaded = EpochDataset(generator, round_index * (steps_per_round + 1), args.workers, False, 10)
        timer = StepTimer()
        training_model.fit(threaded, steps_per_epoch=steps_per_round + 1, epochs=1, verbose=0,
                           callbacks=[timer.callback], shuffle=False)
        workers_ms.extend(timer.intervals_ms(skip=0))
    cached_ms, workers_ms = np.asarray(cached_ms), np.asarray(workers_ms)

    peak_rss_bytes = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    peak_rss_gb = peak_rss_bytes / 1e9
    cached_median = float(np.median(cached_ms))
    workers_median = float(np.median(workers_ms))
    ratio = workers_median / cached_median
    print(f"φ=0, input {args.input_size}, batch {args.batch_size}, BN {'trainable' if args.no_freeze_bn else 'frozen'}, "
          f"{os.cpu_count()} CPUs; first step (trace + compile) {trace_s:.1f} s")
    print(f"pre-generated batches: median {cached_median:.0f} ms/step (min {cached_ms.min():.0f}, "
          f"max {cached_ms.max():.0f}), {1000.0 / cached_median:.2f} steps/s over {len(cached_ms)} steps "
          f"(original: {ORIGINAL_MEDIAN_MS:.0f} ms)")
    print(f"--workers {args.workers} with 6D + colour augmentation: median {workers_median:.0f} ms/step "
          f"(min {workers_ms.min():.0f}, max {workers_ms.max():.0f}); ratio {ratio:.3f} "
          f"({'OK' if ratio <= MAX_LOADER_SLOWDOWN else 'over'} the {MAX_LOADER_SLOWDOWN:.2f} limit)")
    print(f"single-image load + augmentation + targets: {_load_time_ms(generator):.0f} ms")
    print(f"peak RSS {peak_rss_gb:.2f} GB = {peak_rss_bytes / 2**20:.0f} MiB (original: {ORIGINAL_PEAK_RSS_GB} GB)")
    return {"cached_median_ms": cached_median, "workers_median_ms": workers_median, "ratio": ratio,
            "peak_rss_gb": peak_rss_gb, "trace_s": trace_s}


def _load_time_ms(generator, repeats=10):
    start = time.perf_counter()
    for index in range(repeats):
        generator.load_sample(index % generator.size())
    return (time.perf_counter() - start) / repeats * 1000.0


if __name__ == "__main__":
    main()
