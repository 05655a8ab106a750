"""Network speed and memory benchmark of EfficientPose (issue 4).

Prints, for the φ prediction network (with NMS, under ``tf.function`` with a fixed input
signature) the median time per image with and without the pose heads and their ratio, then the
median time of a training step and its peak RSS. Each memory figure comes from a fresh
subprocess, so that building the other models does not inflate it.

Run on a quiet machine (on the shared CI box: ``flock /tmp/heavy.lock``):

    python tests/bench/bench_network.py --phi 0 --repeats 20
"""
import argparse
import json
import os
import pathlib
import resource
import statistics
import subprocess
import sys
import time

from runtime.folding import fold_batch_normalization

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO_ROOT))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

NUM_CLASSES = 8
# Issue 4's references, measured on the same 2 cores (φ=0, median of 20 under tf.function, with NMS;
# neither installs here, so they are printed beside this run's figures, not rerun).
REFERENCE_MS = {"original EfficientPose (TF 2.21)": (125.0, 95.0), "PAZ port": (130.0, None)}
REFERENCE_TRAIN_STEP_MS, REFERENCE_TRAIN_PEAK_RSS_GB = 590.0, 2.5


def _inputs(batch_size, input_size, seed=0):
    import numpy as np

    rng = np.random.default_rng(seed)
    image = rng.uniform(0, 255, (batch_size, input_size, input_size, 3)).astype("float32")
    camera = np.tile(np.array([[572.4, 573.6, 325.3, 242.0, 1000.0, 0.8]], "float32"), (batch_size, 1))
    return image, camera


def _median_ms(function, repeats, warmup):
    for _ in range(warmup):
        function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1000.0 * statistics.median(times)


def _compiled_predictor(prediction_model, input_size):
    import tensorflow as tf

    signature = [
        tf.TensorSpec((None, input_size, input_size, 3), tf.float32),
        tf.TensorSpec((None, 6), tf.float32),
    ]

    @tf.function(input_signature=signature)
    def predict(image, camera):
        return prediction_model([image, camera], training=False)

    return predict


def measure_inference(phi, batch_size, repeats, warmup):
    """Median ms per call of the prediction network, with and without pose heads, as built
    (``raw``) and with its batch norms folded (``folded``, what inference.py and export.py run).

    The four variants are timed round-robin, so that a background load hits them alike.
    """
    import model

    predictors = {}
    for pose_heads in (True, False):
        _, prediction_model = model.build_EfficientPose(phi, NUM_CLASSES, freeze_bn=True, pose_heads=pose_heads)
        size = prediction_model.inputs[0].shape[1]
        heads = "pose" if pose_heads else "vanilla"
        predictors[f"{heads}_raw"] = _compiled_predictor(prediction_model, size)
        predictors[f"{heads}_folded"] = _compiled_predictor(fold_batch_normalization(prediction_model), size)
    image, camera = _inputs(batch_size, size)

    def call(predict):
        predict(image, camera)["scores"].numpy()  # forces completion

    for _ in range(warmup):
        for predict in predictors.values():
            call(predict)
    times = {name: [] for name in predictors}
    for _ in range(repeats):
        for name, predict in predictors.items():
            start = time.perf_counter()
            call(predict)
            times[name].append(time.perf_counter() - start)
    return {name: 1000.0 * statistics.median(values) for name, values in times.items()}


# Positive and ignored anchors per image: a single Linemod-sized object at 512x512 matches some
# tens of anchors at IoU >= 0.5. Half of the positives are flagged symmetric, so that the ADD and
# the ADD-S paths of the transformation loss both run.
POSITIVE_ANCHORS = 64
IGNORED_ANCHORS = 64


def _targets(training_model, batch_size, seed=0):
    import numpy as np

    rng = np.random.default_rng(seed)
    num_anchors = training_model.output["classification"].shape[1]
    state = np.zeros((batch_size, num_anchors, 1))
    for image_state in state:
        chosen = rng.choice(num_anchors, POSITIVE_ANCHORS + IGNORED_ANCHORS, replace=False)
        image_state[chosen[:POSITIVE_ANCHORS]] = 1.0
        image_state[chosen[POSITIVE_ANCHORS:]] = -1.0
    labels = np.zeros((batch_size, num_anchors, NUM_CLASSES), "float32")
    labels[..., 0] = state[..., 0] == 1
    transformation = np.zeros((batch_size, num_anchors, 11), "float32")
    transformation[..., 0:3] = rng.normal(0, 1, (batch_size, num_anchors, 3))
    transformation[..., 3:6] = [0.0, 0.0, 1000.0]
    transformation[..., 8] = rng.integers(0, 2, (batch_size, num_anchors))
    transformation[..., 10] = state[..., 0]
    return {
        "classification": np.concatenate([labels, state], -1).astype("float32"),
        "regression": np.concatenate([rng.normal(0, 1, (batch_size, num_anchors, 4)), state], -1).astype("float32"),
        "transformation": transformation,
    }


def train_step_child(phi, batch_size, repeats, warmup):
    """Runs train steps in this process; returns median ms and peak RSS (MiB)."""
    import numpy as np

    import losses
    import model
    import train
    import training

    training_model, _ = model.build_EfficientPose(phi, NUM_CLASSES, freeze_bn=True)
    model_points = np.random.default_rng(0).normal(0, 50, (NUM_CLASSES, 500, 3)).astype("float32")
    loss, loss_weights = losses.efficientpose_losses(model_points)
    # The optimiser of train.py: Adam (fused update) at lr 1e-4 with clipnorm 0.001.
    training_model.compile(
        optimizer=training.FusedAdam(1e-4, clipnorm=train.ADAM_CLIPNORM), loss=loss, loss_weights=loss_weights
    )
    size = training_model.inputs[0].shape[1]
    image, camera = _inputs(batch_size, size)
    targets = _targets(training_model, batch_size)
    rss_before_step = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    step_ms = _median_ms(lambda: training_model.train_on_batch([image, camera], targets), repeats, warmup)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"train_step_ms": step_ms, "peak_rss_mib": peak, "rss_before_first_step_mib": rss_before_step}


def measure_train_step(phi, batch_size, repeats, warmup):
    command = [
        sys.executable, __file__, "--child", "--phi", str(phi), "--batch-size", str(batch_size),
        "--repeats", str(repeats), "--warmup", str(warmup),
    ]  # fmt: skip
    completed = subprocess.run(command, check=True, capture_output=True, text=True)
    return json.loads(completed.stdout.strip().splitlines()[-1])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--phi", type=int, default=0)
    parser.add_argument("--batch-size", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=20, help="timed calls (median)")
    parser.add_argument("--warmup", type=int, default=3, help="untimed calls first")
    parser.add_argument("--train-repeats", type=int, default=10, help="timed train steps (median)")
    parser.add_argument("--skip-train", action="store_true", help="only the inference figures")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.child:
        print(json.dumps(train_step_child(args.phi, args.batch_size, args.repeats, args.warmup)))
        return 0

    import tensorflow as tf

    print(f"phi={args.phi} batch={args.batch_size} TF {tf.__version__} "
          f"threads intra={tf.config.threading.get_intra_op_parallelism_threads()} (0 = default) "
          f"cpus={os.cpu_count()}")
    inference = measure_inference(args.phi, args.batch_size, args.repeats, args.warmup)
    for variant, label in (("folded", "batch norms folded (inference.py, export.py)"), ("raw", "as built")):
        pose, vanilla = inference[f"pose_{variant}"], inference[f"vanilla_{variant}"]
        print(f"prediction network, {label}, median of {args.repeats}: with pose heads {pose:.1f} ms, "
              f"vanilla EfficientDet {vanilla:.1f} ms, pose / vanilla {pose / vanilla:.2f}x")
    if args.phi == 0 and args.batch_size == 1:
        for name, (pose, vanilla) in REFERENCE_MS.items():
            vanilla_text = f", vanilla {vanilla:.0f} ms ({pose / vanilla:.2f}x)" if vanilla else ""
            print(f"  reference, {name}: with pose heads {pose:.0f} ms{vanilla_text}; this run's folded network is "
                  f"{'faster' if inference['pose_folded'] < pose else 'slower'}")
    if not args.skip_train:
        train = measure_train_step(args.phi, args.batch_size, args.train_repeats, 2)
        print(f"train step (train.py's FusedAdam, clipnorm 0.001; {POSITIVE_ANCHORS} positive anchors): "
              f"{train['train_step_ms']:.0f} ms (median of {args.train_repeats}); reference, original: "
              f"{REFERENCE_TRAIN_STEP_MS:.0f} ms")
        print(f"peak RSS of a train step (subprocess): {train['peak_rss_mib']:.0f} MiB = "
              f"{train['peak_rss_mib'] * 2**20 / 1e9:.2f} GB (after build+compile, before the first step: "
              f"{train['rss_before_first_step_mib']:.0f} MiB); reference, original: {REFERENCE_TRAIN_PEAK_RSS_GB} GB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
