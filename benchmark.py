"""Runtime analysis in the layout of the paper's Table 5 and Figure 1, on the machine it runs on.

For EfficientPose and the vanilla EfficientDet built by the same code
(``build_EfficientPose(..., pose_heads=False)``) it times, per image:

- preprocessing: ``inference.prepare_inputs`` (training's resize + pad and the camera vector) on a
  decoded 640x480 RGB image (decoding the file is not timed);
- network: ``Predictor.predict`` (backbone, BiFPN, heads and the in-graph NMS);
- end to end: preprocessing + network + decoding the kept detections into poses
  (``inference.valid_detections`` and the rotation matrices), i.e. image in, poses out.

It reports the median with min and max over ``--runs`` timed runs after ``--warmup`` untimed ones,
for single-object (1) and multi-object (8, Linemod-Occlusion's count) images, and the end-to-end
time against the number of objects 1..8 (PNG plot and JSON).

**How the object count is controlled.** A randomly initialised network has no real objects to
find, so the count is set through the score threshold: (1) the batch-norm statistics are
calibrated on the benchmark image and its flips (:func:`calibrate_batch_norm`; an untrained
EfficientNet in inference mode shrinks activations to ~1e-10 and every score equals the class
prior, so there is nothing to rank); (2) the prediction model runs once with threshold 0 and NMS returns its kept
scores s_1 > s_2 > ...; (3) for k objects the threshold is set to (s_k + s_(k+1)) / 2. Greedy NMS
keeps a box depending only on higher-scored boxes, so exactly the same k detections survive.
The number of detections each timed run returns is recorded (``detections`` in the JSON) and
checked. Layer sizes, not weight values, set the cost of the dense network, so calibrated random
weights time like trained ones; a trained model can be given with ``--weights``.

Example:
    python benchmark.py --threads 2 --runs 30 --output benchmark_output
    python benchmark.py --threads 2 --backend keras onnx openvino --output benchmark_output
"""
import argparse
import contextlib
import json
import os
import platform
import tempfile
import time

import cli
import outputs

cli.quiet_logs()

import numpy as np

import runtime

# Linemod-Occlusion has 8 annotated objects: the paper's multi-object case.
MULTI_OBJECT_COUNT = 8
SINGLE_OBJECT_COUNT = 1
IMAGE_HEIGHT, IMAGE_WIDTH = 480, 640
# Linemod's camera (docs/CONVENTIONS.md; lmo_sample/README.md).
LINEMOD_CAMERA = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
DEFAULT_NUM_CLASSES = 8
DEFAULT_RUNS = 30
DEFAULT_WARMUP = 5
PAPER_TABLE5_NOTE = "paper (2080 Ti GPU, phi=0): EfficientPose/EfficientDet end-to-end 1.33, 8 vs 1 object 1.047"


class CalibrationError(RuntimeError):
    """The model's scores do not allow choosing a threshold that keeps exactly k detections."""


# --------------------------------------------------------------------------------------------
# Controlling the number of detections
# --------------------------------------------------------------------------------------------


def calibration_batch(image):
    """The image and its three flips: a batch for :func:`calibrate_batch_norm`.

    The deepest pyramid level is 1x1 at small inputs; statistics over a single image would give
    such a channel zero variance, and a network whose normalisation divides by sqrt(ε) there turns
    1e-7 of float noise into visible output differences between runtimes. Four related images give
    every channel a non-zero spread, so the calibrated network is well conditioned.

    Args:
        image (np.ndarray): (1, S, S, 3) preprocessed image.

    Returns:
        np.ndarray: (4, S, S, 3).
    """
    single = np.asarray(image)[0]
    return np.stack([single, single[:, ::-1], single[::-1], single[::-1, ::-1]])


def calibrate_batch_norm(training_model, image, camera_parameters):
    """Sets every BatchNormalization's moving statistics to its batch statistics on one input.

    One training-mode pass with momentum 0 (and dropout off, so that training and inference mode
    compute the same function) over :func:`calibration_batch` of the image. In inference mode
    activations then keep their scale and scores vary from anchor to anchor, as in a trained
    network (an untrained EfficientNet in inference mode shrinks them to ~1e-10 instead).

    Args:
        training_model (keras.Model): the training model (shares its layers with the prediction
            model).
        image (np.ndarray): (1, S, S, 3) preprocessed image.
        camera_parameters (np.ndarray): (1, 6).
    """
    import keras

    norms = [layer for layer in training_model.layers if isinstance(layer, keras.layers.BatchNormalization)]
    dropouts = [layer for layer in training_model.layers if isinstance(layer, keras.layers.Dropout)]
    momenta, rates = [layer.momentum for layer in norms], [layer.rate for layer in dropouts]
    frozen = [layer.trainable for layer in norms]
    batch = calibration_batch(image)
    cameras = np.repeat(np.asarray(camera_parameters, np.float32), len(batch), axis=0)
    try:
        for layer in norms:
            layer.momentum, layer.trainable = 0.0, True
        for layer in dropouts:
            layer.rate = 0.0
        training_model([batch, cameras], training=True)
    finally:
        for layer, momentum, trainable in zip(norms, momenta, frozen):
            layer.momentum, layer.trainable = momentum, trainable
        for layer, rate in zip(dropouts, rates):
            layer.rate = rate


def threshold_for_count(kept_scores, count):
    """The score threshold that keeps exactly the ``count`` best of NMS's kept detections.

    Args:
        kept_scores (np.ndarray): scores NMS kept at threshold 0, best first (padding < 0).
        count (int): k.

    Returns:
        float: (s_k + s_(k+1)) / 2.

    Raises:
        CalibrationError: fewer than k + 1 kept scores, or s_k == s_(k+1).
    """
    scores = np.sort(np.asarray(kept_scores, np.float64)[np.asarray(kept_scores) >= 0])[::-1]
    if len(scores) <= count:
        raise CalibrationError(f"NMS kept {len(scores)} detections, need more than {count} to choose a threshold")
    if scores[count - 1] <= scores[count]:
        raise CalibrationError(f"scores {count} and {count + 1} tie ({scores[count]:.6g}): no threshold keeps exactly {count}")
    return float(0.5 * (scores[count - 1] + scores[count]))


def nearest_count_threshold(kept_scores, count):
    """A threshold for exactly ``count`` detections, or for the nearest count the scores allow.

    A trained model's scores saturate at 1.0 on many anchors of a noise image, so several kept
    detections can tie and no threshold separates them; then the nearest count that a threshold can
    keep is used (the report shows the detections every row really had).

    Args:
        kept_scores (np.ndarray): scores NMS kept at threshold 0, best first (padding < 0).
        count (int): the wanted k.

    Returns:
        tuple[float, int]: the threshold and the count it keeps.
    """
    try:
        return threshold_for_count(kept_scores, count), count
    except CalibrationError:
        pass
    scores = np.sort(np.asarray(kept_scores, np.float64)[np.asarray(kept_scores) >= 0])[::-1]
    if len(scores) == 0:
        raise CalibrationError("NMS kept no detection at threshold 0: nothing to time")
    feasible = [k for k in range(1, len(scores)) if scores[k - 1] > scores[k]] + [len(scores)]
    achieved = min(feasible, key=lambda k: (abs(k - count), -k))
    threshold = 0.5 * (scores[achieved - 1] + scores[achieved]) if achieved < len(scores) else 0.5 * scores[-1]
    return float(threshold), achieved


def widest_gap_count(kept_scores, max_count):
    """The k <= ``max_count`` whose threshold has the widest margin to its neighbouring scores.

    Used by the export parity tests, so that float noise between runtimes cannot flip the set.

    Args:
        kept_scores (np.ndarray): scores NMS kept at threshold 0, best first.
        max_count (int): the largest k considered.

    Returns:
        tuple[int, float]: k and the gap s_k - s_(k+1).
    """
    scores = np.sort(np.asarray(kept_scores, np.float64)[np.asarray(kept_scores) >= 0])[::-1]
    gaps = scores[:max_count] - scores[1 : max_count + 1]
    best = int(np.argmax(gaps))
    return best + 1, float(gaps[best])


class CountControlledModel:
    """A Keras prediction model whose score threshold is set to keep exactly k detections.

    Args:
        training_model (keras.Model): for the batch-norm calibration (None: leave as is).
        prediction_model (keras.Model): the model to control.
        image (np.ndarray): (1, S, S, 3) preprocessed benchmark image.
        camera_parameters (np.ndarray): (1, 6).
        calibrate (bool): calibrate batch norm first (random weights need it).
        fold_batch_norm (bool): control a copy with the batch norms folded into the convolutions
            (``model.fold_batch_normalization``), as inference.py and export.py run it.
    """

    def __init__(self, training_model, prediction_model, image, camera_parameters, calibrate=True,
                 fold_batch_norm=True):
        import model as model_lib

        if calibrate:
            calibrate_batch_norm(training_model, image, camera_parameters)
        # Folded once, after calibration: every predictor and export below shares the copy.
        self.model = model_lib.fold_batch_normalization(prediction_model) if fold_batch_norm else prediction_model
        self._inputs = (image, camera_parameters)
        self._saved_models = {}  # threshold -> batch-1 SavedModel shared by the converters
        self._backend_scores = {}  # (backend, precision) -> that runtime's kept scores at threshold 0
        runtime.set_score_threshold(self.model, 0.0)
        outputs = runtime.KerasPredictor(self.model, fold_batch_norm=False).predict(image, camera_parameters)
        self.kept_scores = outputs["scores"][0]

    def predictor_for(self, count):
        """A fresh KerasPredictor that keeps ``count`` detections, or the nearest count the scores
        allow (:func:`nearest_count_threshold`); the threshold is traced in."""
        threshold, achieved = nearest_count_threshold(self.kept_scores, count)
        if achieved != count:
            print(f"  note: the model's scores tie, so {achieved} detections are timed where {count} were asked for")
        runtime.set_score_threshold(self.model, threshold)
        predictor = runtime.KerasPredictor(self.model, fold_batch_norm=False)
        # Trace now: every predictor shares self.model, whose threshold the next count changes.
        predictor.predict(*self._inputs)
        predictor.expected_detections = achieved
        return predictor

    def export_for(self, count, backend, folder, threads=None, openvino_precision=runtime.OPENVINO_DEFAULT_PRECISION):
        """Exports the model with the threshold for ``count`` and opens it with ``backend``.

        The threshold comes from the Keras model's scores. A runtime whose scores differ by more
        than the gap around the threshold (OpenVINO at bf16 precision) returns another count; the
        threshold is then chosen again from that runtime's own scores, read from an export at
        threshold 0, so that every timed configuration returns exactly ``count`` detections.
        """
        def open_export(threshold, name):
            runtime.set_score_threshold(self.model, threshold)
            path = os.path.join(folder, f"{backend}_{name}{export.DEFAULT_EXTENSIONS[backend]}")
            if backend != "saved_model" and threshold not in self._saved_models:
                self._saved_models[threshold] = export.export_saved_model(
                    self.model, os.path.join(folder, f"batch1_saved_model_{len(self._saved_models)}"), batch_size=1)
            export.export(self.model, backend, path, saved_model=self._saved_models.get(threshold))
            return runtime.load_predictor(path, backend=backend, threads=threads, openvino_precision=openvino_precision)

        def detections(predictor):
            return int(np.sum(predictor.predict(*self._inputs)["scores"][0] >= 0))

        import export

        threshold, achieved = nearest_count_threshold(self.kept_scores, count)
        predictor = open_export(threshold, str(count))
        predictor.expected_detections = achieved
        if detections(predictor) == achieved:
            return predictor
        key = (backend, openvino_precision)
        if key not in self._backend_scores:
            self._backend_scores[key] = open_export(0.0, "all").predict(*self._inputs)["scores"][0]
        threshold, achieved = nearest_count_threshold(self._backend_scores[key], count)
        predictor = open_export(threshold, f"{count}_own_scores")
        predictor.expected_detections = achieved
        if detections(predictor) != achieved:
            raise CalibrationError(f"{backend}: no threshold keeps exactly {count} detections, even one chosen from its own scores")
        return predictor


# --------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------


def _timed_run(predictor, image_rgb, camera_matrix, translation_scale):
    """One image in, poses out: (preprocessing, network, end to end) in ms and the pose count."""
    from geometry import axis_angle_to_matrix
    from inference import prepare_inputs, valid_detections

    start = time.perf_counter()
    image, camera = prepare_inputs(image_rgb, camera_matrix, predictor.input_size, translation_scale)
    preprocessed = time.perf_counter()
    outputs = predictor.predict(image, camera)
    predicted = time.perf_counter()
    detections = valid_detections(outputs)
    if "rotations" in detections:
        axis_angle_to_matrix(detections["rotations"])
    finished = time.perf_counter()
    times = (1000.0 * (preprocessed - start), 1000.0 * (predicted - preprocessed), 1000.0 * (finished - start))
    return times, len(detections["scores"])


def time_pipeline(predictors, image_rgb, camera_matrix, runs, warmup, translation_scale=1000.0):
    """Times preprocessing, network and end to end, interleaving the configurations.

    Every predictor gets ``warmup`` untimed runs; then each of the ``runs`` rounds runs every
    predictor once, so that a slow drift of the machine (other load, clock changes) is shared by
    all configurations instead of biasing whichever ran last.

    Args:
        predictors (dict[Hashable, runtime.Predictor]): the configurations.
        image_rgb (np.ndarray): (H, W, 3) RGB uint8, already decoded.
        camera_matrix (np.ndarray): (3, 3).
        runs (int): timed rounds.
        warmup (int): untimed runs per predictor first.
        translation_scale (float): as in training.

    Returns:
        dict: per key, ``preprocessing``, ``network``, ``end_to_end`` lists of ms and
        ``detections`` (the number of poses each timed run returned).
    """
    records = {key: {"preprocessing": [], "network": [], "end_to_end": [], "detections": []} for key in predictors}
    for predictor in predictors.values():
        for _ in range(warmup):
            _timed_run(predictor, image_rgb, camera_matrix, translation_scale)
    for _ in range(runs):
        for key, predictor in predictors.items():
            (pre, net, total), count = _timed_run(predictor, image_rgb, camera_matrix, translation_scale)
            record = records[key]
            record["preprocessing"].append(pre)
            record["network"].append(net)
            record["end_to_end"].append(total)
            record["detections"].append(count)
    return records


def summarise(values):
    """Median, min and max of a list of ms."""
    values = np.asarray(values, np.float64)
    return {"median": float(np.median(values)), "min": float(values.min()), "max": float(values.max())}


def summarise_record(record):
    """Per-stage summaries, FPS from the median end to end, and the detection counts."""
    summary = {stage: summarise(record[stage]) for stage in ("preprocessing", "network", "end_to_end")}
    summary["fps"] = 1000.0 / summary["end_to_end"]["median"]
    summary["detections"] = sorted(set(record["detections"]))
    summary["runs"] = len(record["end_to_end"])
    return summary


# --------------------------------------------------------------------------------------------
# Machine description
# --------------------------------------------------------------------------------------------


def cpu_model():
    """The CPU model name from /proc/cpuinfo (or platform's), and the usable core count."""
    name = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as file:
            for line in file:
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return name, cores


def machine_description(threads):
    """CPU (or GPU), cores, thread settings and library versions, as a dict."""
    name, cores = cpu_model()
    description = {
        "cpu": name,
        "usable_cores": cores,
        "threads_requested": threads,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "python": platform.python_version(),
    }
    try:
        import tensorflow as tf

        description["tensorflow"] = tf.__version__
        description["tf_intra_op_threads"] = tf.config.threading.get_intra_op_parallelism_threads()
        description["tf_inter_op_threads"] = tf.config.threading.get_inter_op_parallelism_threads()
        description["gpus"] = [device.name for device in tf.config.list_physical_devices("GPU")]
    except ImportError:
        pass
    for module in ("onnxruntime", "openvino"):
        with contextlib.suppress(ImportError):
            description[module] = __import__(module).__version__
    return description


# --------------------------------------------------------------------------------------------
# The benchmark
# --------------------------------------------------------------------------------------------


def benchmark_image(path=None, seed=0):
    """A decoded 640x480 RGB image: ``path`` resized to 640x480, or reproducible noise."""
    import cv2

    if path is None:
        return np.random.default_rng(seed).integers(0, 256, (IMAGE_HEIGHT, IMAGE_WIDTH, 3), dtype=np.uint8)
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise SystemExit(f"--image {path}: unreadable image")
    if bgr.shape[:2] != (IMAGE_HEIGHT, IMAGE_WIDTH):
        bgr = cv2.resize(bgr, (IMAGE_WIDTH, IMAGE_HEIGHT), interpolation=cv2.INTER_LINEAR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def model_settings(args):
    """(φ, class count, input size, original BiFPN wiring): the command line's, else the training_info.json beside --weights, else defaults."""
    info = (runtime.read_training_info(args.weights) or {}) if args.weights else {}
    phi = args.phi if args.phi is not None else info.get("phi", 0)
    num_classes = args.num_classes if args.num_classes is not None else info.get("num_classes", DEFAULT_NUM_CLASSES)
    input_size = args.input_size if args.input_size is not None else info.get("input_size")
    return int(phi), int(num_classes), input_size, bool(info.get("original_bifpn_outputs", False))


def build_controlled(args, pose_heads, image_rgb):
    """(CountControlledModel, input size) for EfficientPose or the vanilla EfficientDet."""
    import model as model_lib
    from inference import prepare_inputs

    weights = args.weights if pose_heads else None
    phi, num_classes, input_size, original_wiring = model_settings(args)
    training_model, prediction_model = model_lib.build_EfficientPose(
        phi, num_classes, input_size=input_size, score_threshold=0.0, pose_heads=pose_heads,
        weights=weights, strict_weights=True, original_bifpn_outputs=original_wiring,
    )
    size = int(prediction_model.inputs[0].shape[1])
    image, camera = prepare_inputs(image_rgb, LINEMOD_CAMERA, size, 1000.0)
    controlled = CountControlledModel(training_model, prediction_model, image, camera, calibrate=weights is None,
                                      fold_batch_norm=not args.no_fold_batch_norm)
    return controlled


def run_benchmark(args):
    """All measurements, as a JSON-serialisable dict."""
    image_rgb = benchmark_image(args.image)
    results = {"machine": machine_description(args.threads), "settings": _settings(args), "runs": []}
    models = {"EfficientPose": True} if args.no_vanilla else {"EfficientPose": True, "EfficientDet": False}
    predictors = {}
    with tempfile.TemporaryDirectory() as scratch:
        for model_name, pose_heads in models.items():
            controlled = build_controlled(args, pose_heads, image_rgb)
            for backend in args.backend:
                for count in _counts_for(args, backend):
                    if backend == "keras":
                        predictors[model_name, backend, count] = controlled.predictor_for(count)
                    else:
                        folder = os.path.join(scratch, model_name)
                        os.makedirs(folder, exist_ok=True)
                        predictors[model_name, backend, count] = controlled.export_for(
                            count, backend, folder, args.threads, args.openvino_precision)
        print(f"timing {len(predictors)} configurations, interleaved: {args.warmup} warm-up + {args.runs} runs each",
              flush=True)
        records = time_pipeline(predictors, image_rgb, LINEMOD_CAMERA, args.runs, args.warmup)
    for (model_name, backend, count), record in records.items():
        expected = getattr(predictors[model_name, backend, count], "expected_detections", count)
        if set(record["detections"]) != {expected}:
            raise CalibrationError(
                f"{model_name} on {backend}: asked for {expected} detections, runs returned {sorted(set(record['detections']))}"
            )
        entry = {"model": model_name, "backend": backend, "objects": count,
                 "input_size": predictors[model_name, backend, count].input_size, **summarise_record(record),
                 "raw_ms": record}
        results["runs"].append(entry)
        _print_progress(entry)
    results["table5"] = table5(results["runs"])
    return results


def _counts_for(args, backend):
    if args.objects:
        return args.objects
    if backend == "keras":
        return list(range(1, MULTI_OBJECT_COUNT + 1))
    # Exported graphs have the threshold baked in: one export per count, so only Table 5's two.
    return [SINGLE_OBJECT_COUNT, MULTI_OBJECT_COUNT]


def _settings(args):
    phi, num_classes, input_size, _ = model_settings(args)
    return {"phi": phi, "input_size": input_size, "num_classes": num_classes, "runs": args.runs,
            "warmup": args.warmup, "image": args.image or f"random {IMAGE_WIDTH}x{IMAGE_HEIGHT}",
            "backends": args.backend, "weights": args.weights,
            "openvino_precision": getattr(args, "openvino_precision", runtime.OPENVINO_DEFAULT_PRECISION),
            "fold_batch_norm": not getattr(args, "no_fold_batch_norm", False)}


def _print_progress(entry):
    e2e = entry["end_to_end"]
    print(f"  {entry['model']:13s} {entry['backend']:11s} {entry['objects']} object(s): end to end "
          f"{e2e['median']:.1f} ms [{e2e['min']:.1f}, {e2e['max']:.1f}], detections {entry['detections']}", flush=True)


def _find(runs, model, backend, objects):
    return next((r for r in runs if r["model"] == model and r["backend"] == backend and r["objects"] == objects), None)


def table5(runs):
    """Table 5 rows and the ratios the paper discusses, per backend."""
    table = {}
    for backend in sorted({r["backend"] for r in runs}):
        pose_1 = _find(runs, "EfficientPose", backend, SINGLE_OBJECT_COUNT)
        pose_8 = _find(runs, "EfficientPose", backend, MULTI_OBJECT_COUNT)
        det_1 = _find(runs, "EfficientDet", backend, SINGLE_OBJECT_COUNT)
        det_8 = _find(runs, "EfficientDet", backend, MULTI_OBJECT_COUNT)
        ratios = {}
        if pose_1 and det_1:
            ratios["pose_over_vanilla_single"] = pose_1["end_to_end"]["median"] / det_1["end_to_end"]["median"]
        if pose_8 and det_8:
            ratios["pose_over_vanilla_multi"] = pose_8["end_to_end"]["median"] / det_8["end_to_end"]["median"]
        if pose_1 and pose_8:
            ratios["pose_multi_over_single"] = pose_8["end_to_end"]["median"] / pose_1["end_to_end"]["median"]
        if pose_1:
            ratios["preprocessing_share_single"] = pose_1["preprocessing"]["median"] / pose_1["end_to_end"]["median"]
        table[backend] = {"ratios": ratios}
    return table


def format_table5(results):
    """The printed Table 5: one block per backend."""
    lines = []
    for backend, block in results["table5"].items():
        lines.append(f"\nTable 5 layout, backend {backend} (median [min, max] ms over {results['settings']['runs']} runs)")
        lines.append(f"{'model':14s}{'objects':>8s}  {'preprocessing':>22s}  {'network':>24s}  {'end to end':>24s}  {'FPS':>6s}")
        for model_name in ("EfficientPose", "EfficientDet"):
            for count in (SINGLE_OBJECT_COUNT, MULTI_OBJECT_COUNT):
                entry = _find(results["runs"], model_name, backend, count)
                if entry is None:
                    continue
                cells = [f"{entry[s]['median']:7.1f} [{entry[s]['min']:6.1f},{entry[s]['max']:6.1f}]"
                         for s in ("preprocessing", "network", "end_to_end")]
                lines.append(f"{model_name:14s}{count:>8d}  {cells[0]:>22s}  {cells[1]:>24s}  {cells[2]:>24s}  {entry['fps']:6.1f}")
        for name, value in block["ratios"].items():
            lines.append(f"  {name}: {value:.3f}")
    lines.append(PAPER_TABLE5_NOTE)
    return "\n".join(lines)


def save_plot(results, path):
    """End to end (median, min-max bars) against the number of objects, one line per model/backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6.4, 4.2))
    series = sorted({(r["model"], r["backend"]) for r in results["runs"]})
    for model_name, backend in series:
        entries = sorted((r for r in results["runs"] if r["model"] == model_name and r["backend"] == backend),
                         key=lambda r: r["objects"])
        counts = [r["objects"] for r in entries]
        medians = np.array([r["end_to_end"]["median"] for r in entries])
        low = medians - np.array([r["end_to_end"]["min"] for r in entries])
        high = np.array([r["end_to_end"]["max"] for r in entries]) - medians
        axis.errorbar(counts, medians, yerr=[low, high], marker="o", capsize=3, label=f"{model_name} ({backend})")
    machine = results["machine"]
    axis.set_xlabel("objects per image")
    axis.set_ylabel("end-to-end time per image [ms]")
    axis.set_title(f"phi={results['settings']['phi']}, {machine['cpu'][:40]}, {machine['threads_requested'] or 'all'} threads",
                   fontsize=9)
    axis.set_xticks(range(1, MULTI_OBJECT_COUNT + 1))
    axis.set_ylim(bottom=0)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def build_parser():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="See the module docstring for how the object count is controlled.")
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    parser.add_argument("--phi", type=int, default=None, choices=range(8), metavar="{0..7}",
                        help="φ (default: the training_info.json beside --weights, else 0)")
    parser.add_argument("--input-size", type=int, help="network input side (default: φ's, 512 at φ=0)")
    parser.add_argument("--num-classes", type=int, default=None,
                        help=f"classes (default: the training_info.json beside --weights, else {DEFAULT_NUM_CLASSES}, as Occlusion)")
    parser.add_argument("--weights", help="trained EfficientPose weights (default: random, batch-norm calibrated)")
    parser.add_argument("--image", help="benchmark image, resized to 640x480 (default: random 640x480 noise)")
    parser.add_argument("--runs", type=int, default=DEFAULT_RUNS, help="timed runs (default: %(default)s)")
    parser.add_argument("--warmup", type=int, default=DEFAULT_WARMUP, help="untimed runs first (default: %(default)s)")
    parser.add_argument("--threads", type=int, help="CPU threads for every runtime (default: the runtime's choice)")
    parser.add_argument("--backend", nargs="+", default=["keras"], choices=runtime.BACKENDS,
                        help="runtimes to time; exports are made on the fly (default: keras)")
    parser.add_argument("--objects", type=int, nargs="+",
                        help="object counts (default: 1..8 for keras, 1 and 8 for exports)")
    parser.add_argument("--no-vanilla", action="store_true", help="skip the vanilla EfficientDet")
    parser.add_argument("--no-fold-batch-norm", action="store_true",
                        help="time the Keras models as built, without folding their batch norms into the "
                             "convolutions (inference.py folds them; folding speeds up the shared backbone and "
                             "BiFPN, not the pose heads' group norms, so it raises the pose / vanilla ratio)")
    parser.add_argument("--openvino-precision", choices=("f32", "bf16"), default=runtime.OPENVINO_DEFAULT_PRECISION,
                        help="OpenVINO inference precision: f32 (default, matches Keras within 1e-3) or bf16 "
                             "(faster on CPUs with AVX512-BF16/AMX; its 8-bit mantissa is outside the 1e-3 parity of f32)")
    parser.add_argument("--output", default="benchmark_output",
                        help="folder for benchmark.json and the plot; an existing one that this command did not "
                             "write is refused")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --output folder whatever it holds")
    return parser


BENCHMARK_JSON = "benchmark.json"
BENCHMARK_PLOT = "runtime_vs_objects.png"


def is_previous_output(path):
    """A folder this command wrote: its JSON and plot, nothing else."""
    return os.path.isdir(path) and set(os.listdir(path)) <= {BENCHMARK_JSON, BENCHMARK_PLOT}


def main(argv=None):
    """Command-line entry point; prints the machine, Table 5 and the ratios; returns 0."""
    args = build_parser().parse_args(argv)
    outputs.check_output(args.output, is_previous_output, args.overwrite)
    if any(count < 1 or count > 99 for count in args.objects or []):
        raise SystemExit("--objects: counts must be in 1..99")
    runtime.configure_tensorflow_threads(args.threads)
    machine = machine_description(args.threads)
    print(f"CPU: {machine['cpu']} ({machine['usable_cores']} usable cores); threads: "
          f"{args.threads or 'runtime default'} (TF intra {machine.get('tf_intra_op_threads')}, "
          f"inter {machine.get('tf_inter_op_threads')}); GPUs: {machine.get('gpus') or 'none'}")
    results = run_benchmark(args)
    print(format_table5(results))
    with outputs.atomic_output(args.output, is_previous_output, args.overwrite) as folder:
        os.makedirs(folder)
        with open(os.path.join(folder, BENCHMARK_JSON), "w", encoding="utf-8") as file:
            json.dump(results, file, indent=2)
        save_plot(results, os.path.join(folder, BENCHMARK_PLOT))
    print(f"\nwrote {os.path.join(args.output, BENCHMARK_JSON)} and {os.path.join(args.output, BENCHMARK_PLOT)}")
    return 0


if __name__ == "__main__":
    cli.run(main)
