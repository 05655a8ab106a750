"""Where a train step's time goes: TensorFlow's profiler over a few `train_on_batch` steps, by part.

Builds the training model as train.py does (``--recipe cpu-demo --batch-size 8`` by default: φ=0, input 256,
batch 8, trainable batch norm; ``--paper`` for the paper recipe at 512, batch 1), traces and warms
it up, then records ``--steps`` steps with ``tf.profiler`` and prints two tables from the recorded
op events (the executor threads' op times, summed):

1. the share of op time per part of the network: backbone (convolutions, SiLU), batch norm, BiFPN,
   heads (their GroupNorm apart), the transformation loss (ADD / ADD-S), the other losses, the
   optimizer (Adam and clipnorm); and forward against backward (``gradient_tape/`` ops);
2. the op types that dominate.

Input feeding is measured by tests/bench/bench_train.py (the loader against the step); here the
batches are pre-generated. Op names come from the layer names of model.py; ops TensorFlow creates
outside a layer's name scope (the gradient of SiLU's custom gradient, ``Sigmoid_N``, ``sub_N``) are
counted as "SiLU gradient (unscoped)".

Usage::

    flock /tmp/heavy.lock .venv/bin/python tests/bench/profile_train_step.py [--steps 3] [--paper]
"""
import argparse
import collections
import glob
import os
import subprocess
import sys
import tempfile
import time

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, REPO_ROOT)
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

# (part, test on the lower-cased op name), first match wins.
PARTS = (
    ("optimizer (Adam, clipnorm)", lambda n: "fused_adam" in n or "resourceapplyadam" in n or "clip" in n),
    ("transformation loss (ADD / ADD-S)", lambda n: "compile_loss/transformation" in n),
    ("classification + box losses", lambda n: "compile_loss" in n),
    ("batch norm", lambda n: "_bn/" in n or "_bn:" in n or "batchnorm" in n or "fusedbatchnorm" in n),
    ("heads: GroupNorm", lambda n: ("rotation_net" in n or "translation_net" in n) and "_norm_p" in n),
    ("heads: convs, SiLU, decoding", lambda n: any(k in n for k in (
        "class_net", "box_net", "rotation_net", "translation_net", "classification", "regression", "rotation",
        "translation", "transformation"))),
    ("BiFPN", lambda n: "bifpn" in n or "resample_p" in n),
    ("backbone: convs, SiLU, pooling", lambda n: any(k in n for k in ("stem_", "block", "rescaling", "normalization"))),
    ("SiLU gradient (unscoped)", lambda n: n.split(":")[0].rstrip("0123456789_") in ("sigmoid", "sub", "mul", "add",
                                                                                     "addv2")),
)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3, help="profiled steps (default: 3)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps after tracing (default: 2)")
    parser.add_argument("--paper", action="store_true", help="the paper recipe (input 512, batch 1, frozen BN)")
    parser.add_argument("--out", default=os.path.join(tempfile.gettempdir(), "profile_train_step"),
                        help="work folder: the synthetic dataset and the profiler's trace")
    return parser.parse_args(argv)


def part_of(name):
    lowered = name.lower()
    for part, matches in PARTS:
        if matches(lowered):
            return part
    return "other"


def op_events(trace_dir):
    """(op name, op type, milliseconds) of every TensorFlow op event in the profiler's trace."""
    from tensorflow.tsl.profiler.protobuf import xplane_pb2

    path = glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True)[0]
    space = xplane_pb2.XSpace()
    with open(path, "rb") as handle:
        space.ParseFromString(handle.read())
    for plane in space.planes:
        for line in plane.lines:
            if not line.name.startswith("tf_Compute"):
                continue
            for event in line.events:
                name = plane.event_metadata[event.metadata_id].name
                if ":" not in name or name.startswith(("ExecutorState", "ParallelFor")):
                    continue  # containers of op events, not ops
                yield name, name.rsplit(":", 1)[1], event.duration_ps / 1e9


def share_table(title, totals, total):
    lines = [f"| {title} | share of op time |", "|---|---|"]
    lines += [f"| {key} | {value / total * 100:.1f}% |" for key, value in totals.most_common()]
    return "\n".join(lines)


def main(argv=None):
    args = parse_args(argv)
    root = os.path.join(args.out, "dataset")
    if not os.path.isdir(os.path.join(root, "data")):
        subprocess.run([sys.executable, "synthesize.py", "--out", root, "--layout", "occlusion", "--num-objects", "3",
                        "--num-images", "24", "--seed", "0", "--width", "320", "--height", "240", "--quiet"],
                       check=True, cwd=REPO_ROOT)  # fmt: skip
    import train

    recipe = [] if args.paper else ["--recipe", "cpu-demo", "--batch-size", "8"]  # the figures of docs/benchmarks.md
    train_args = train.parse_args([*recipe, "--seed", "0", "--tensorboard-dir", "", "--snapshot-path",
                                   os.path.join(args.out, "snapshot"), "occlusion", root])  # fmt: skip
    import keras
    import tensorflow as tf

    from training.data import create_generators, training_dataset
    from training.models import build_models, compile_model

    keras.utils.set_random_seed(0)
    train_generator, _ = create_generators(train_args)
    training_model, _ = build_models(train_args, train_generator.num_classes())
    compile_model(training_model, train_generator, train_args)
    dataset = training_dataset(train_args, train_generator, 0)
    batches = [dataset[index] for index in range(2)]
    start = time.perf_counter()
    training_model.train_on_batch(*batches[0])
    first = time.perf_counter() - start
    for index in range(args.warmup):
        training_model.train_on_batch(*batches[index % 2])
    trace_dir = os.path.join(args.out, "trace")
    subprocess.run(["rm", "-rf", trace_dir], check=True)
    tf.profiler.experimental.start(trace_dir)
    start = time.perf_counter()
    for index in range(args.steps):
        training_model.train_on_batch(*batches[index % 2])
    wall = (time.perf_counter() - start) / args.steps
    tf.profiler.experimental.stop()

    parts, directions, types = collections.Counter(), collections.Counter(), collections.Counter()
    for name, op_type, milliseconds in op_events(trace_dir):
        parts[part_of(name)] += milliseconds
        directions["backward (gradient ops)" if name.startswith("gradient_tape/") else "forward, loss, optimizer"] += \
            milliseconds
        types[op_type] += milliseconds
    total = sum(parts.values())
    size, batch = train_args.input_size or 512, train_args.batch_size
    print(f"φ=0, input {size}, batch {batch}, {'paper recipe' if args.paper else 'cpu-demo recipe'}; "
          f"first step (trace + first run) {first:.1f} s; {wall * 1000:.0f} ms per profiled step, "
          f"{total / args.steps:.0f} ms of op time per step summed over the executor threads")
    print()
    print(share_table("part", parts, total))
    print()
    print(share_table("direction", directions, total))
    print()
    top = collections.Counter(dict(types.most_common(12)))
    print(share_table("op type (top 12)", top, total))


if __name__ == "__main__":
    main()
