"""Training speed beside the original EfficientPose: fit images/s, first step, data pipeline, peak RSS.

One run, two settings of φ=0 (3 synthetic objects, Occlusion layout, 640×480 images):

- ``512/1``: input 512, batch 1, the paper recipe (frozen batch norm, Adam 1e-4, clipnorm 0.001);
- ``256/8``: input 256, batch 8, ``--recipe cpu-demo``'s settings (every batch norm trainable,
  momentum 0.9; what ``make demo`` trains).

For each setting it prints:

1. ours: the median ``fit`` step on pre-generated batches (loading excluded) as ms/step and
   images/s, the first step (trace + compile), and the cores the process kept busy (below 2 on 2
   cores means other processes took a share);
2. the original network (``--original DIR``): its driver runs in a subprocess on tf_keras, is
   built, traced and warmed up while ours waits, and then times ``train_on_batch`` steps in chunks
   that alternate with ours, so that both see the same background load; its median step, first
   step and peak RSS, and the ratio ours / original;
3. the data pipeline with 6D and colour augmentation on: the training stream's load + augment +
   targets (``generators.epoch.EpochDataset``, what ``fit`` consumes) called from 1 and 2 threads as
   PyDataset's workers call it, as images/s in all and per worker, and the ratio data time / step
   time (one worker), i.e. how many workers keep this step fed; a GPU user divides the data time
   per batch by the GPU's step time;
4. the loader overlap: ``fit`` fed by ``--workers`` loader threads against pre-generated batches
   (the ratio shows whether the loader holds the step back here);
5. the peak resident set size of our process and of the original's.

At the top: the CPU model name and its ISA flags (avx2, avx512f, AMX, ...), the thread settings
and the load average (other processes share these cores). tests/bench/README.md explains the
setup of ``--original``.

Usage::

    flock /tmp/heavy.lock .venv/bin/python tests/bench/bench_train.py [--original /tmp/original]
        [--steps 8] [--warmup 2] [--workers 2] [--data-images 32] [--settings 512/1,256/8]
"""
import argparse
import concurrent.futures
import gc
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, REPO_ROOT)
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import numpy as np

# (label, input size, batch size, train.py recipe). cpu-demo sets --no-freeze-bn and --bn-momentum 0.9.
SETTINGS = {
    "512/1": (512, 1, "paper"),
    "256/8": (256, 8, "cpu-demo"),
}
NUM_OBJECTS = 3
NUM_IMAGES = 16  # synthetic images (14 train, 2 test); enough distinct samples for the pipeline
CACHED_BATCHES = 4  # distinct pre-generated batches, cycled (the step time does not depend on the image)
ROUNDS = 2  # ours, the original and the loader-fed steps alternate in this many rounds
ISA_FLAGS = ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile", "amx_bf16", "amx_int8")
ORIGINAL_DRIVER = "step_time.py"
ISSUE_GOAL = 0.5  # issue 24: a train step <= 0.5x the original's
ORIGINAL_HOWTO = """\
  set it up once, outside this repository (tests/bench/README.md has the details):
    git clone https://github.com/ybkscht/EfficientPose DIR/code     # commit 64b7119
    python -m pip install --target DIR/lib tf_keras==2.21.0 keras-applications==1.0.8 typeguard==2.13.3 --no-deps
    patch DIR/code for TF 2.21 as ../shared/data/original_training/README.md lists (NumPy compute_overlap,
      is_keras_tensor from the injected backend, the subnets' `level` input, the RandAugment import)
    put the step-time driver at DIR/step_time.py (builds the original's φ=0 model, compiles it as its
      train.py does with legacy Adam(1e-4, clipnorm=0.001), times train_on_batch; its --serve protocol
      is in tests/bench/README.md)
  then: python tests/bench/bench_train.py --original DIR"""


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(tempfile.gettempdir(), "bench_train"),
                        help="work folder (the synthetic dataset is made there once and reused)")
    parser.add_argument("--original", metavar="DIR",
                        help="scratch folder of the original EfficientPose (code/, lib/, step_time.py); "
                             "without it the original is not measured")
    parser.add_argument("--steps", type=int, default=8, help="timed steps per network and setting (default 8)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps after the first (default 2)")
    parser.add_argument("--workers", type=int, default=2, help="loader threads of the overlap measurement")
    parser.add_argument("--data-images", type=int, default=32, help="images per data-pipeline measurement")
    parser.add_argument("--settings", default=",".join(SETTINGS), help="which settings (default: 512/1,256/8)")
    parser.add_argument("--original-no-freeze-bn", action="store_true",
                        help="run the original's 256/8 with its --no-freeze-bn too (as cpu-demo; default: "
                             "its train.py default, frozen batch norm, at both settings)")
    parser.add_argument("--original-timeout", type=float, default=600.0,
                        help="seconds the original's driver may take to answer (build + first step, or a chunk)")
    args = parser.parse_args(argv)
    args.settings = [name.strip() for name in args.settings.split(",") if name.strip()]
    for name in args.settings:
        if name not in SETTINGS:
            parser.error(f"--settings: unknown setting {name!r} (choose from {', '.join(SETTINGS)})")
    if min(args.steps, args.workers, args.data_images) < 1 or args.warmup < 0:
        parser.error("--steps, --workers and --data-images must be >= 1, --warmup >= 0")
    if args.original is not None:
        for part in (ORIGINAL_DRIVER, os.path.join("code", "model.py"), os.path.join("lib", "tf_keras")):
            if not os.path.exists(os.path.join(args.original, part)):
                parser.error(f"--original {args.original}: no {part} there\n{ORIGINAL_HOWTO}")
    return args


# --------------------------------------------------------------------------- machine


def cpu_description():
    """(model name, {flag: present}) from /proc/cpuinfo ('unknown' where there is none)."""
    model, flags = "unknown", set()
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and model == "unknown":
                    model = value.strip()
                elif key.strip() == "flags" and not flags:
                    flags = set(value.split())
    except OSError:
        pass
    return model, {flag: flag in flags for flag in ISA_FLAGS}


def load_average():
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def print_machine():
    model, flags = cpu_description()
    have = " ".join(flag for flag, present in flags.items() if present) or "none"
    lack = " ".join(flag for flag, present in flags.items() if not present) or "none"
    print(f"CPU: {model}, {os.cpu_count()} logical CPUs; ISA flags: {have} (not: {lack})")
    threads = {name: os.environ.get(name, "unset") for name in
               ("TF_NUM_INTRAOP_THREADS", "TF_NUM_INTEROP_THREADS", "ONEDNN_MAX_CPU_ISA")}
    print("env: " + ", ".join(f"{name}={value}" for name, value in threads.items())
          + f"; load average (1 min) {load_average():.2f} at the start")


# --------------------------------------------------------------------------- ours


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

    def intervals_ms(self):
        return np.diff(np.asarray(self.stamps)) * 1000.0


def cached_dataset(batches):
    """An endless PyDataset cycling through pre-generated ``batches`` (no loading)."""
    import keras

    class _Cached(keras.utils.PyDataset):
        def __init__(self):
            super().__init__(workers=1)

        @property
        def num_batches(self):
            return None

        def __len__(self):
            return len(batches)

        def __getitem__(self, index):
            return batches[index % len(batches)]

    return _Cached()


def make_dataset(root):
    """The synthetic Occlusion-layout dataset (rendered in a subprocess: it does not count in the
    peak RSS)."""
    if os.path.isdir(os.path.join(root, "data")):
        return
    code = ("import sys, synthesize; synthesize.synthesize(sys.argv[1], layout='occlusion', "
            f"num_objects={NUM_OBJECTS}, num_images={NUM_IMAGES}, seed=0, train_fraction=0.875)")
    subprocess.run([sys.executable, "-c", code, root], check=True, cwd=REPO_ROOT)


def train_args(name, root, out, workers):
    import train

    input_size, batch_size, recipe = SETTINGS[name]
    return train.parse_args([
        "--recipe", recipe, "--input-size", str(input_size), "--batch-size", str(batch_size), "--seed", "0",
        "--workers", str(workers), "--snapshot-path", os.path.join(out, "snapshots"), "occlusion", root,
    ])  # fmt: skip


def data_pipeline(generator, batch_size, images, thread_counts=(1, 2)):
    """Images/s of the training stream's batches (load + 6D and colour augmentation + targets +
    collation) with ``threads`` threads calling it, as PyDataset's workers do."""
    from generators.epoch import EpochDataset

    batches = max(1, math.ceil(images / batch_size))
    results = {}
    stream = EpochDataset(generator, start_batch=0, workers=1)
    stream[0]  # untimed: first reads, lazily built tables
    for index, threads in enumerate(thread_counts):
        # Other samples (other passes, other augmentation draws) for each thread count.
        stream = EpochDataset(generator, start_batch=1 + index * batches, workers=threads)
        start = time.perf_counter()
        with concurrent.futures.ThreadPoolExecutor(threads) as pool:
            list(pool.map(stream.__getitem__, range(batches)))
        seconds = time.perf_counter() - start
        results[threads] = batches * batch_size / seconds
    return results


def build_ours(name, root, args):
    """Our model built and compiled exactly as train.py does it, its training generator with 6D and
    colour augmentation on (whatever the recipe says: the data pipeline is measured with them), and
    the compile/build time."""
    import training

    options = train_args(name, root, args.out, args.workers)
    options.no_6dof_augmentation = options.no_color_augmentation = False
    training.seed_everything(options)
    generator, _ = training.create_generators(options)
    start = time.perf_counter()
    training_model, _ = training.build_models(options, generator.num_classes())
    training.compile_model(training_model, generator, options)
    return options, generator, training_model, time.perf_counter() - start


def fit_steps(training_model, dataset, count):
    """``count`` timed steps of ``fit`` (one more is run: its fit start-up is left out): the step
    intervals in ms and the cores used (process CPU time / wall time over the whole fit)."""
    timer = StepTimer()
    wall, cpu = time.perf_counter(), time.process_time()
    training_model.fit(dataset, steps_per_epoch=count + 1, epochs=1, verbose=0, callbacks=[timer.callback],
                       shuffle=False)
    return list(timer.intervals_ms()), (time.process_time() - cpu) / (time.perf_counter() - wall)


def measure(name, root, args):
    """Ours and (with ``--original``) the original at setting ``name``: each traced and warmed up
    on its own, then timed in alternating chunks, so that both see the same background load."""
    import keras

    from generators.epoch import EpochDataset

    options, generator, training_model, build_s = build_ours(name, root, args)
    loader = EpochDataset(generator, 0, 1)
    cached = cached_dataset([loader[index] for index in range(CACHED_BATCHES)])
    timer = StepTimer()
    start = time.perf_counter()
    training_model.fit(cached, steps_per_epoch=args.warmup + 1, epochs=1, verbose=0,
                       callbacks=[timer.callback], shuffle=False)
    first_step_s = timer.stamps[0] - start
    original = OriginalServer(name, args) if args.original is not None else None
    cached_ms, loader_ms, cores = [], [], []
    per_round = max(1, args.steps // ROUNDS)
    try:
        for round_index in range(ROUNDS):
            times, used = fit_steps(training_model, cached, per_round)
            cached_ms += times
            cores.append(used)
            if original is not None:
                original.steps(per_round)
            threaded = EpochDataset(generator, 100 + round_index * per_round, args.workers, False, 10)
            loader_ms += fit_steps(training_model, threaded, max(1, per_round // 2))[0]
    finally:
        original_result = original.close() if original is not None else None
    pipeline = data_pipeline(generator, options.batch_size, args.data_images)
    ours = {
        "network": "ours", "input_size": options.input_size, "batch_size": options.batch_size,
        "freeze_bn": not options.no_freeze_bn, "bn_momentum": options.bn_momentum, "recipe": SETTINGS[name][2],
        "trainable_variables": len(training_model.trainable_variables), "build_s": build_s,
        "first_step_s": first_step_s, "median_ms": float(np.median(cached_ms)),
        "min_ms": float(np.min(cached_ms)), "max_ms": float(np.max(cached_ms)), "steps": len(cached_ms),
        "cores_used": float(np.mean(cores)), "loader_median_ms": float(np.median(loader_ms)),
        "loader_steps": len(loader_ms), "pipeline": pipeline, "peak_rss_mib": peak_rss_mib(),
    }
    ours["images_per_s"] = options.batch_size * 1000.0 / ours["median_ms"]
    del training_model, cached, loader, generator
    keras.backend.clear_session()
    gc.collect()
    return ours, original_result


def peak_rss_mib():
    """This process' peak resident set so far (VmHWM; ru_maxrss where there is no /proc)."""
    try:
        with open("/proc/self/status") as handle:
            for line in handle:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# --------------------------------------------------------------------------- the original


class OriginalServer:
    """The original's driver (``DIR/step_time.py --serve``) in a subprocess: built, traced and
    warmed up on start, then timing steps on request. Failures are printed, not raised: the
    original is a reference, and ours is still reported without it."""

    def __init__(self, name, args):
        input_size, batch_size, _ = SETTINGS[name]
        command = [sys.executable, os.path.join(args.original, ORIGINAL_DRIVER), "--serve",
                   "--input-size", str(input_size), "--batch-size", str(batch_size),
                   "--num-classes", str(NUM_OBJECTS), "--warmup", str(args.warmup)]
        if args.original_no_freeze_bn and name == "256/8":
            command.append("--no-freeze-bn")
        root = os.path.abspath(args.original)
        env = dict(os.environ, TF_USE_LEGACY_KERAS="1", TF_CPP_MIN_LOG_LEVEL="3",
                   PYTHONPATH=os.pathsep.join([os.path.join(root, "lib"), os.path.join(root, "code")]))
        self.name, self.timeout, self.failed = name, args.original_timeout, None
        self.log = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 (closed by close()); its stderr
        self.process = subprocess.Popen(command, cwd=root, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        stderr=self.log, text=True, bufsize=1)
        self._read("READY")

    def _read(self, prefix):
        """The payload of the next stdout line that starts with ``prefix`` (None after a failure)."""
        if self.failed:
            return None
        timed_out = threading.Event()

        def kill():  # a hung driver: killed, its stdout ends
            timed_out.set()
            self.process.kill()

        watchdog = threading.Timer(self.timeout, kill)
        watchdog.start()
        try:
            for line in self.process.stdout:
                if line.startswith(prefix + " "):
                    return json.loads(line[len(prefix) + 1:])
        finally:
            watchdog.cancel()
        self.process.kill()
        self.process.wait()
        self.log.seek(0)
        tail = "\n".join(self.log.read().strip().splitlines()[-8:])
        why = (f"no answer within --original-timeout {self.timeout:g} s" if timed_out.is_set()
               else f"exit {self.process.returncode}")
        self.failed = f"original {self.name}: failed ({why}); its last lines:\n{tail}"
        print(self.failed)
        return None

    def _send(self, line):
        if not self.failed:
            try:
                self.process.stdin.write(line + "\n")
                self.process.stdin.flush()
            except BrokenPipeError:
                pass  # it died: the next _read reports it

    def steps(self, count):
        self._send(f"steps {count}")
        self._read("TIMES")

    def close(self):
        """The driver's summary over all timed steps (None if it failed)."""
        self._send("quit")
        result = self._read("STEP_TIME_JSON")
        if self.process.poll() is None:
            self.process.wait(timeout=60)
        self.log.close()
        return result


# --------------------------------------------------------------------------- report


def _bn(result):
    if result["freeze_bn"]:
        return "frozen BN"
    momentum = result.get("bn_momentum")
    return "trainable BN" + (f" (momentum {momentum:g})" if momentum is not None else "")


def report(name, ours, original, args):
    print(f"\n== {name}: input {ours['input_size']}, batch {ours['batch_size']}, recipe {ours['recipe']}")
    print(f"ours      {ours['median_ms']:6.0f} ms/step = {ours['images_per_s']:5.2f} images/s  "
          f"(min {ours['min_ms']:.0f}, max {ours['max_ms']:.0f}, {ours['steps']} steps, {ours['cores_used']:.2f} "
          f"cores busy; {_bn(ours)}, {ours['trainable_variables']} trainable variables)")
    print(f"          first step (trace) {ours['first_step_s']:.1f} s, build + compile {ours['build_s']:.1f} s")
    if original is None:
        print("original  not measured (pass --original DIR)" if args.original is None
              else "original  no result (see above)")
    else:
        print(f"original  {original['median_ms']:6.0f} ms/step = {original['images_per_s']:5.2f} images/s  "
              f"(min {original['min_ms']:.0f}, max {original['max_ms']:.0f}, {original['steps']} steps, "
              f"{original['cores_used']:.2f} cores busy; {_bn(original)}, {original['trainable_variables']} "
              f"trainable variables; positive anchors per batch {original['positives_per_batch']})")
        print(f"          first step (trace) {original['first_step_s']:.1f} s, build + compile "
              f"{original['build_s']:.1f} s; peak RSS {original['peak_rss_mib']:.0f} MiB")
        ratio = ours["median_ms"] / original["median_ms"]
        print(f"ratio     ours / original: step time {ratio:.2f} (issue 24's goal: <= {ISSUE_GOAL}), "
              f"first step {ours['first_step_s'] / original['first_step_s']:.2f}")
    pipeline, batch = ours["pipeline"], ours["batch_size"]
    data_ms_per_batch = batch * 1000.0 / pipeline[1]
    feed_ratio = data_ms_per_batch / ours["median_ms"]
    rates = ", ".join(f"{threads} worker{'s' if threads > 1 else ''} {rate:.1f} images/s ({rate / threads:.1f} "
                      f"per worker)" for threads, rate in pipeline.items())
    print(f"data      6D + colour augmentation, load + augment + targets: {rates}; "
          f"{data_ms_per_batch:.0f} ms per batch of {batch} on one worker")
    print(f"          data time / step time {feed_ratio:.2f} (one worker): {max(1, math.ceil(feed_ratio))} "
          f"worker(s) keep this step fed; a step of T ms (a GPU's) needs ceil({data_ms_per_batch:.0f} / T)")
    print(f"loader    fit fed by --workers {args.workers}: median {ours['loader_median_ms']:.0f} ms/step over "
          f"{ours['loader_steps']} steps = {ours['loader_median_ms'] / ours['median_ms']:.2f}x the "
          "pre-generated step (the workers share the step's cores)")


def main(argv=None):
    args = parse_args(argv)
    print_machine()
    os.makedirs(args.out, exist_ok=True)
    root = os.path.join(args.out, "dataset")
    make_dataset(root)
    start = time.perf_counter()
    results = {}
    for name in args.settings:
        print(f"measuring {name}{' (ours and the original, alternating)' if args.original else ''} ...", flush=True)
        results[name] = measure(name, root, args)
    for name, (ours, original) in results.items():
        report(name, ours, original, args)
    print()
    if args.original is None:
        print("original: not measured (pass --original DIR to time the original network beside ours)\n"
              + ORIGINAL_HOWTO)
    rss = ", ".join(f"{ours['peak_rss_mib']:.0f} MiB after {name}" for name, (ours, _) in results.items())
    print(f"peak RSS of our process (with the data pipeline): {rss}")
    print(f"total {time.perf_counter() - start:.0f} s; load average (1 min) {load_average():.2f} at the end")
    return results


if __name__ == "__main__":
    main()
