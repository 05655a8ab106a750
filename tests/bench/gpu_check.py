"""The GPU check: Table 5 on the device, training speed, mixed precision, peak memory and XLA, as one JSON.

``scripts/gpu_check.sh`` runs it; see there for the command. With a GPU it measures (φ=0):

- Table 5 on the device: end to end (640x480 in, poses out) for Keras and the SavedModel, 1 and
  8 objects, EfficientPose and the vanilla EfficientDet (``benchmark.main``);
- training steps per second at 512 with batch 1 and batch 8, with ``mixed_float16`` off and on,
  and the peak GPU memory of each (``tf.config.experimental.get_memory_info``);
- whether XLA compiles the transformation loss, and a training step with ``jit_compile=True``
  (train.py keeps XLA off; this shows whether it could be on).

Without a GPU (or with ``--dry-run``) it runs the same code at toy scale (φ=0 at 128, 2 steps,
eager training steps, batch 1 in float32 and batch 2 in mixed_float16, EfficientPose on Keras
only, 1 object) so that CI keeps it working; its figures mean nothing.
The JSON is rewritten after every section, so a run cut short keeps what it measured.

Example:
    python tests/bench/gpu_check.py --output gpu_check/gpu_check.json
"""
import argparse
import contextlib
import json
import os
import pathlib
import platform
import sys
import tempfile
import time
import types

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO_ROOT))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

PHI = 0
# The paper's φ=0 on a 2080 Ti (Table 5): network and end-to-end milliseconds.
PAPER_2080TI_MS = {"network": 28.2, "end_to_end": 36.4}
# Full scale with a GPU, toy scale without one (checks the code, not the speed).
# The dry mode keeps CI short: one object count, Keras only (test_export covers the SavedModel), no
# vanilla model, eager steps, and one training configuration per policy instead of the whole grid.
POLICIES = ("float32", "mixed_float16")
SCALES = {
    "gpu": {"input_size": 512, "training": [(batch, policy) for batch in (1, 8) for policy in POLICIES],
            "train_steps": 20, "train_warmup": 3, "runs": 30, "warmup": 5, "objects": (1, 8), "vanilla": True,
            "backends": ("keras", "saved_model"), "eager": False, "xla_train_step": True},
    "dry": {"input_size": 128, "training": [(1, "float32"), (2, "mixed_float16")], "train_steps": 2,
            "train_warmup": 0, "runs": 2, "warmup": 0, "objects": (1,), "vanilla": False,
            "backends": ("keras",), "eager": True, "xla_train_step": False},
}
GPU_DEVICE = "GPU:0"
ERROR_CHARACTERS = 300  # of an exception's text kept in the JSON


def device_description():
    """TensorFlow's build and the GPUs it sees."""
    import tensorflow as tf

    gpus = tf.config.list_physical_devices("GPU")
    details = [tf.config.experimental.get_device_details(gpu) for gpu in gpus]
    build = tf.sysconfig.get_build_info()
    return {"tensorflow": tf.__version__, "python": platform.python_version(), "gpus": [gpu.name for gpu in gpus],
            "gpu_names": [detail.get("device_name") for detail in details],
            "cuda_build": build.get("cuda_version"), "cudnn_build": build.get("cudnn_version")}


def _error_text(error):
    # Keras wraps a layer's error in a first line that names only the layer: keep what follows too.
    return f"{type(error).__name__}: {' '.join(str(error).split())[:ERROR_CHARACTERS]}"


def table5_on_device(scale, scratch):
    """Table 5 through benchmark.main (Keras and SavedModel, with and without the pose heads)."""
    import benchmark

    output = os.path.join(scratch, "benchmark")
    benchmark.main(["--phi", str(PHI), "--input-size", str(scale["input_size"]), "--backend", *scale["backends"],
                    "--objects", *map(str, scale["objects"]), "--runs", str(scale["runs"]), "--warmup",
                    str(scale["warmup"]), "--keras-variants", "--throughput-batch", "0", "--output", output,
                    *([] if scale["vanilla"] else ["--no-vanilla"])])
    with open(os.path.join(output, benchmark.BENCHMARK_JSON), encoding="utf-8") as file:
        results = json.load(file)
    rows = [{"model": run["model"], "backend": run["backend"], "objects": run["objects"],
             "detections": run["detections"], **{f"{stage}_ms": run[stage] for stage in ("network", "end_to_end")}}
            for run in results["runs"]]
    return {"rows": rows, "ratios": {backend: block["ratios"] for backend, block in results["table5"].items()}}


def _peak_memory_reset(on_gpu):
    import tensorflow as tf

    if on_gpu:
        tf.config.experimental.reset_memory_stats(GPU_DEVICE)


def _peak_memory_mib(on_gpu):
    import tensorflow as tf

    return tf.config.experimental.get_memory_info(GPU_DEVICE)["peak"] / 2**20 if on_gpu else None


def _compiled_training_model(input_size, policy, jit_compile, eager):
    import keras
    import numpy as np
    from bench_network import NUM_CLASSES

    import losses
    import model
    import train
    import training

    keras.mixed_precision.set_global_policy(policy)
    try:
        training_model, _ = model.build_EfficientPose(PHI, NUM_CLASSES, input_size=input_size, freeze_bn=True)
    finally:
        keras.mixed_precision.set_global_policy("float32")
    model_points = np.random.default_rng(0).normal(0, 50, (NUM_CLASSES, 500, 3)).astype("float32")
    loss, loss_weights = losses.efficientpose_losses(model_points)
    training_model.compile(optimizer=training.FusedAdam(1e-4, clipnorm=train.ADAM_CLIPNORM), loss=loss,
                           loss_weights=loss_weights, jit_compile=jit_compile, run_eagerly=eager)
    return training_model


def training_speed(scale, batch_size, policy, on_gpu, jit_compile=False):
    """Training steps per second (after warm-up steps) and the peak GPU memory of one configuration."""
    import keras
    from bench_network import _inputs, _targets

    keras.utils.clear_session(free_memory=True)
    _peak_memory_reset(on_gpu)
    entry = {"batch_size": batch_size, "policy": policy, "input_size": scale["input_size"],
             "jit_compile": jit_compile, "eager": scale["eager"] and not jit_compile}
    try:
        training_model = _compiled_training_model(scale["input_size"], policy, jit_compile, entry["eager"])
        image, camera = _inputs(batch_size, scale["input_size"])
        targets = _targets(training_model, batch_size)
        start = time.perf_counter()
        for _ in range(scale["train_warmup"]):
            training_model.train_on_batch([image, camera], targets)
        entry["first_steps_s"] = time.perf_counter() - start
        start = time.perf_counter()
        for _ in range(scale["train_steps"]):
            logs = training_model.train_on_batch([image, camera], targets, return_dict=True)
        seconds = time.perf_counter() - start
        entry.update({"steps": scale["train_steps"], "steps_per_s": scale["train_steps"] / seconds,
                      "loss": float(logs["loss"]), "peak_gpu_memory_mib": _peak_memory_mib(on_gpu), "error": None})
    except Exception as error:  # noqa: BLE001  (a failing configuration is a finding, recorded in the JSON)
        entry.update({"steps_per_s": None, "peak_gpu_memory_mib": None, "error": _error_text(error)})
    return entry


def xla_loss_check(input_size):
    """Compiles the transformation loss alone with XLA (``jit_compile=True``) and compares it with the graph."""
    import numpy as np
    import tensorflow as tf
    from bench_network import NUM_CLASSES, _targets

    import losses
    from core import anchors

    # _targets reads only the anchor count off the model: the anchors of the input say it without a build.
    num_anchors = len(anchors.anchors_for_shape((input_size, input_size))[0])
    shapes = types.SimpleNamespace(output={"classification": types.SimpleNamespace(shape=(1, num_anchors, NUM_CLASSES))})
    targets = _targets(shapes, 1)["transformation"]
    predictions = np.random.default_rng(1).normal(0, 1, targets[..., :-2].shape).astype("float32")
    points = np.random.default_rng(0).normal(0, 50, (NUM_CLASSES, 500, 3)).astype("float32")
    loss = losses.transformation_loss(points)
    reference = float(tf.function(loss)(targets, predictions))
    try:
        value = float(tf.function(loss, jit_compile=True)(targets, predictions))
    except Exception as error:  # noqa: BLE001  (XLA refusing the loss is the answer sought)
        return {"status": "fails", "error": _error_text(error), "graph_loss": reference}
    status = "works" if np.isclose(value, reference, rtol=1e-4) else "differs"
    return {"status": status, "error": None, "graph_loss": reference, "xla_loss": value}


def write(result, path):
    """Writes the JSON atomically (a run cut short keeps the previous complete file)."""
    staged = f"{path}.partial"
    with open(staged, "w", encoding="utf-8") as file:
        json.dump(result, file, indent=2)
    os.replace(staged, path)


def summary_lines(result):
    """What the log ends with: the figures against the paper's 2080 Ti."""
    lines = [(f"mode: {result['mode']} ({', '.join(result['device']['gpu_names'] or ['no GPU'])}); "
             f"{result['elapsed_s']:.0f} s")]
    for row in result.get("table5", {}).get("rows", []):
        lines.append(f"  table 5 {row['model']:13s} {row['backend']:11s} {row['objects']} object(s): network "
                     f"{row['network_ms']['median']:.1f} ms, end to end {row['end_to_end_ms']['median']:.1f} ms "
                     f"(paper 2080 Ti: {PAPER_2080TI_MS['network']} / {PAPER_2080TI_MS['end_to_end']} ms, EfficientPose)")
    for entry in result.get("training", []):
        speed = f"{entry['steps_per_s']:.2f} steps/s" if entry["steps_per_s"] else f"failed: {entry['error']}"
        memory = f", peak GPU memory {entry['peak_gpu_memory_mib']:.0f} MiB" if entry["peak_gpu_memory_mib"] else ""
        lines.append(f"  training batch {entry['batch_size']} {entry['policy']}{' XLA' if entry['jit_compile'] else ''}: "
                     f"{speed}{memory}")
    if "xla" in result:
        lines.append(f"  XLA: loss {result['xla']['loss']['status']}, train step {result['xla']['train_step']}")
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", default="gpu_check.json", help="the JSON to write (default: %(default)s)")
    parser.add_argument("--dry-run", action="store_true",
                        help="toy scale even when a GPU is present (the scale used without one)")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    import tensorflow as tf

    on_gpu = bool(tf.config.list_physical_devices("GPU")) and not args.dry_run
    mode = "gpu" if on_gpu else "dry"
    scale = SCALES[mode]
    result = {"mode": mode, "device": device_description(), "phi": PHI,
              "settings": json.loads(json.dumps(scale)),
              "paper_2080ti_ms": PAPER_2080TI_MS, "elapsed_s": 0.0}
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)

    def section(name, compute):
        print(f"== {name} ({time.perf_counter() - started:.0f} s so far)", flush=True)
        result[name] = compute()
        result["elapsed_s"] = time.perf_counter() - started
        write(result, args.output)

    with tempfile.TemporaryDirectory() as scratch:
        section("table5", lambda: table5_on_device(scale, scratch))
    section("training", lambda: [training_speed(scale, batch, policy, on_gpu) for batch, policy in scale["training"]])

    def xla():
        check = {"loss": xla_loss_check(scale["input_size"]), "train_step": "not run (dry mode: eager steps)"}
        if scale["xla_train_step"]:
            step = training_speed(scale, 1, "float32", on_gpu, jit_compile=True)
            check["train_step"] = "works" if step["error"] is None else "fails"
            check["train_step_details"] = step
        return check

    section("xla", xla)
    for line in summary_lines(result):
        print(line)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    with contextlib.suppress(BrokenPipeError):
        sys.exit(main())
