"""Runtime analysis in the layout of the paper's Table 5 and Figure 1, and every runtime side by side.

For EfficientPose and the vanilla EfficientDet built by the same code
(``build_EfficientPose(..., pose_heads=False)``) it times, per image:

- preprocessing: ``inference.prepare_inputs`` (training's resize + pad and the camera vector) on a
  decoded 640x480 RGB image (decoding the file is not timed);
- network: ``Predictor.predict`` (backbone, BiFPN, heads and the in-graph NMS);
- end to end: preprocessing + network + decoding the kept detections into poses, i.e. image in,
  poses out. This is ``inference.timed_prediction``, the path inference.py times.

Every configuration is timed in one interleaved (round-robin) run with the same thread settings:
each backend (``--backend``) at each precision (``--precision``: f32, OpenVINO's bf16, int8 from
export.py's quantisation), at batch 1 and, for offline processing, at ``--throughput-batch``
images per call (images/s). The Keras model also runs as built and with a free batch dimension,
beside the folded, fixed-batch model that inference.py runs. The report gives the median, min and
max over ``--runs`` timed runs after ``--warmup`` untimed ones, the thread settings each runtime
reports it used, Table 5 (1 and 8 objects, with and without the pose heads), the end-to-end time
against the number of objects (1..8), and two charts.

The object count is set through the score threshold (``benchmarking``'s module docstring says how);
the detections each timed run returned are recorded and checked.

Example:
    python benchmark.py --threads 2 --runs 30 --output benchmark_output
    python benchmark.py --weights W --backend keras openvino tflite onnx --precision f32 bf16 int8 \\
        --threads 2 --runs 30 --objects 1 --no-vanilla --output benchmark_output
"""
import argparse
import collections
import json
import os
import tempfile

import cli
import outputs

cli.quiet_logs()

import numpy as np

import benchmarking
import runtime
from benchmarking import IMAGE_HEIGHT, IMAGE_WIDTH, LINEMOD_CAMERA, CalibrationError, benchmark_image

# Linemod-Occlusion has 8 annotated objects: the paper's multi-object case.
MULTI_OBJECT_COUNT = 8
SINGLE_OBJECT_COUNT = 1
DEFAULT_NUM_CLASSES = 8
DEFAULT_RUNS = 30
DEFAULT_WARMUP = 5
# Images per call in throughput mode: the batch an offline job would feed.
DEFAULT_THROUGHPUT_BATCH = 8
PRECISIONS = ("f32", "bf16", "int8")
PAPER_TABLE5_NOTE = "paper (2080 Ti GPU, phi=0): EfficientPose/EfficientDet end-to-end 1.33, 8 vs 1 object 1.047"
# The Keras variants: name -> (as built, fixed batch). The default is what inference.py runs:
# batch norms folded, one trace per batch size with the batch fixed.
DEFAULT_VARIANT = "folded-fixed"
KERAS_VARIANTS = {
    DEFAULT_VARIANT: (False, True),
    "folded-free": (False, False),
    "built-fixed": (True, True),
    "built-free": (True, False),
}
EXTRA_KERAS_VARIANTS = tuple(name for name in KERAS_VARIANTS if name != DEFAULT_VARIANT)
EXPORT_VARIANT = "export"
BENCHMARK_JSON = "benchmark.json"
BENCHMARK_PLOT = "runtime_vs_objects.png"
SIDE_BY_SIDE_PLOT = "side_by_side.png"

Config = collections.namedtuple("Config", "model backend precision variant objects batch_size")


# --------------------------------------------------------------------------------------------
# What runs where
# --------------------------------------------------------------------------------------------


def unavailable_reason(backend, precision):
    """Why ``backend`` cannot run at ``precision`` here, or None when it can."""
    if precision == "f32":
        return None
    if precision == "bf16":
        return None if backend == "openvino" else (
            f"{backend} has no bf16 inference mode on the CPU here (OpenVINO's INFERENCE_PRECISION_HINT is the bf16 path)")
    int8 = int8_exporter()
    if isinstance(int8, str):
        return int8
    return int8.reason(backend)


def int8_exporter():
    """The int8 quantisation of export.py as a ``benchmarking.CountControlledModel`` exporter, or why not.

    Returns:
        Int8Exporter | str: the exporter, or the reason int8 cannot be timed.
    """
    try:
        import quantization
    except ImportError:
        return "export.py has no int8 quantisation in this checkout (no quantization module)"
    return Int8Exporter(quantization)


class Int8Exporter:
    """Writes int8 exports through ``quantization.export_int8`` (export.py's), calibrated on the benchmark image.

    The calibration set is the benchmark image and its three flips: enough for the layer ranges
    that the speed depends on. Accuracy is measured by evaluate.py on a dataset, not here.

    Args:
        quantization (module): the project's quantisation module.
    """

    def __init__(self, quantization):
        self.quantization = quantization
        self.calibration = None  # (images (N, S, S, 3), camera_parameters (N, 6))

    def reason(self, backend):
        formats = getattr(self.quantization, "INT8_FORMATS", ("openvino",))
        if backend not in formats:
            return f"export.py --precision int8 does not offer {backend} (int8 formats: {', '.join(formats)})"
        return None

    def __call__(self, prediction_model, backend, path, saved_model, batch_size):
        images, cameras = self.calibration
        # NNCF feeds each calibration item to the IR as it is: whole batches of the export's size.
        batches = [{"image": np.repeat(image[None], batch_size, axis=0),
                    "camera_parameters": np.repeat(camera[None], batch_size, axis=0)}
                   for image, camera in zip(images, cameras)]
        self.quantization.export_int8(prediction_model, backend, path, batches, saved_model=saved_model)


# --------------------------------------------------------------------------------------------
# The benchmark
# --------------------------------------------------------------------------------------------


def model_settings(args):
    """(φ, class count, input size, original BiFPN wiring): the command line's, else the run
    configuration (training_info.json) beside --weights, else defaults."""
    config = runtime.read_run_config(args.weights) if args.weights else None
    phi = args.phi if args.phi is not None else (config.phi if config else 0)
    num_classes = args.num_classes if args.num_classes is not None else (
        config.num_classes if config else DEFAULT_NUM_CLASSES)
    input_size = args.input_size if args.input_size is not None else (config.input_size if config else None)
    return int(phi), int(num_classes), input_size, bool(config and config.original_bifpn_outputs)


def build_controlled(args, pose_heads, image_rgb):
    """A ``benchmarking.CountControlledModel`` of EfficientPose or the vanilla EfficientDet, and its input batch."""
    import model as model_lib
    from inference import prepare_inputs

    weights = args.weights if pose_heads else None
    phi, num_classes, input_size, original_wiring = model_settings(args)
    training_model, prediction_model = model_lib.build_EfficientPose(
        phi, num_classes, input_size=input_size, score_threshold=0.0, pose_heads=pose_heads,
        weights=weights, strict_weights=True, original_bifpn_outputs=original_wiring,
    )
    size = int(prediction_model.inputs[0].shape[1])
    image, camera = prepare_inputs(image_rgb, LINEMOD_CAMERA, size, benchmarking.BENCHMARK_TRANSLATION_SCALE)
    controlled = benchmarking.CountControlledModel(training_model, prediction_model, image, camera,
                                                   calibrate=weights is None,
                                                   fold_batch_norm=not args.no_fold_batch_norm)
    return controlled, image


def plan(args, model_name):
    """The configurations of one model, in timing order, and the (backend, precision) pairs that cannot run."""
    configs, unavailable = [], []
    single = (args.objects or [SINGLE_OBJECT_COUNT])[0]
    for backend in args.backend:
        for precision in args.precision:
            reason = unavailable_reason(backend, precision)
            if reason:
                unavailable.append({"backend": backend, "precision": precision, "reason": reason})
                continue
            variant = DEFAULT_VARIANT if backend == "keras" else EXPORT_VARIANT
            # Table 5 and the count curve are f32; other precisions are compared at one count.
            counts = _counts_for(args, backend) if precision == "f32" else [single]
            configs += [Config(model_name, backend, precision, variant, count, 1) for count in counts]
            if model_name != "EfficientPose":
                continue
            if args.throughput_batch > 1:
                configs.append(Config(model_name, backend, precision, variant, single, args.throughput_batch))
            if backend == "keras":
                for name in args.keras_variants:
                    if not (KERAS_VARIANTS[name][0] and args.no_fold_batch_norm):
                        configs.append(Config(model_name, backend, precision, name, single, 1))
    return configs, unavailable


def open_config(config, controlled, folder, args, int8):
    """The predictor of one configuration."""
    if config.backend == "keras":
        as_built, fixed_batch = KERAS_VARIANTS[config.variant]
        return controlled.predictor_for(config.objects, batch_sizes=(config.batch_size,), as_built=as_built,
                                        fixed_batch=fixed_batch)
    if config.precision == "int8":
        image, camera = controlled.inputs
        int8.calibration = (benchmarking.calibration_batch(image), np.repeat(camera, 4, axis=0))
    return controlled.export_for(config.objects, config.backend, folder, args.threads, config.precision,
                                 config.batch_size, exporter=int8 if config.precision == "int8" else None)


def run_benchmark(args):
    """All measurements, as a JSON-serialisable dict."""
    image_rgb = benchmark_image(args.image)
    results = {"machine": benchmarking.machine_description(args.threads), "settings": _settings(args), "runs": []}
    models = {"EfficientPose": True} if args.no_vanilla else {"EfficientPose": True, "EfficientDet": False}
    predictors, int8 = {}, int8_exporter()
    with tempfile.TemporaryDirectory() as scratch:
        for model_name, pose_heads in models.items():
            controlled, _ = build_controlled(args, pose_heads, image_rgb)
            configs, unavailable = plan(args, model_name)
            results.setdefault("unavailable", unavailable)
            folder = os.path.join(scratch, model_name)
            os.makedirs(folder, exist_ok=True)
            for config in configs:
                print(f"  preparing {_label(config)}", flush=True)
                predictors[config] = open_config(config, controlled, folder, args, int8)
        print(f"timing {len(predictors)} configurations, interleaved: {args.warmup} warm-up + {args.runs} runs each",
              flush=True)
        records = benchmarking.time_interleaved(predictors, image_rgb, LINEMOD_CAMERA, args.runs, args.warmup,
                                                batch_sizes={config: config.batch_size for config in predictors})
    for config, record in records.items():
        expected = getattr(predictors[config], "expected_detections", config.objects)
        if set(record["detections"]) != {expected}:
            raise CalibrationError(f"{_label(config)}: asked for {expected} detections, runs returned "
                                   f"{sorted(set(record['detections']))}")
        entry = {**config._asdict(), "input_size": predictors[config].input_size,
                 "threads_used": predictors[config].thread_settings(),
                 **benchmarking.summarise_record(record), "raw_ms": record}
        results["runs"].append(entry)
        _print_progress(entry)
    results["table5"] = table5(results["runs"])
    results["side_by_side"] = side_by_side(results["runs"], args.throughput_batch)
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
            "backends": args.backend, "precisions": args.precision, "threads": args.threads,
            "throughput_batch": args.throughput_batch, "weights": args.weights,
            "fold_batch_norm": not args.no_fold_batch_norm}


def _label(config):
    batch = f", batch {config.batch_size}" if config.batch_size > 1 else ""
    return f"{config.model} {config.backend} {config.precision} ({config.variant}), {config.objects} object(s){batch}"


def _print_progress(entry):
    e2e = entry["end_to_end"]
    print(f"  {_label(Config(**{key: entry[key] for key in Config._fields}))}: end to end "
          f"{e2e['median']:.1f} ms [{e2e['min']:.1f}, {e2e['max']:.1f}], detections {entry['detections']}", flush=True)


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


def _find(runs, model, backend, objects, precision="f32", batch_size=1, variant=None):
    for run in runs:
        default = DEFAULT_VARIANT if run["backend"] == "keras" else EXPORT_VARIANT
        if (run["model"], run["backend"], run["objects"], run["precision"], run["batch_size"]) == (
                model, backend, objects, precision, batch_size) and run["variant"] == (variant or default):
            return run
    return None


def table5(runs):
    """Table 5 rows and the ratios the paper discusses, per backend (f32, batch 1)."""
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


def side_by_side(runs, throughput_batch):
    """One row per EfficientPose (backend, precision, variant) at batch 1 and the first count timed.

    Returns:
        dict: ``rows`` (median/min/max end to end, images/s at batch 1 and in throughput mode,
        detections, threads used) and ``keras_ratios`` (free over fixed batch, as built over folded).
    """
    batch_one = [r for r in runs if r["model"] == "EfficientPose" and r["batch_size"] == 1]
    if not batch_one:
        return {"rows": [], "keras_ratios": {}}
    objects = batch_one[0]["objects"]
    rows = []
    for run in (r for r in batch_one if r["objects"] == objects):
        throughput = next((r for r in runs if r["model"] == "EfficientPose" and r["batch_size"] == throughput_batch
                           and (r["backend"], r["precision"], r["variant"], r["objects"]) ==
                           (run["backend"], run["precision"], run["variant"], objects)), None) if throughput_batch > 1 else None
        rows.append({"backend": run["backend"], "precision": run["precision"], "variant": run["variant"],
                     "objects": objects, **{key: run["end_to_end"][key] for key in ("median", "min", "max")},
                     "images_per_s_batch1": run["images_per_s"],
                     "images_per_s_throughput": throughput["images_per_s"] if throughput else None,
                     "detections": run["detections"], "threads_used": run["threads_used"]})
    medians = {row["variant"]: row["median"] for row in rows if row["backend"] == "keras" and row["precision"] == "f32"}
    ratios = {}
    for slow, fast, name in (("folded-free", DEFAULT_VARIANT, "folded_free_over_fixed_batch"),
                             ("built-free", "built-fixed", "as_built_free_over_fixed_batch"),
                             ("built-fixed", DEFAULT_VARIANT, "as_built_over_folded_fixed_batch")):
        if slow in medians and fast in medians:
            ratios[name] = medians[slow] / medians[fast]
    return {"rows": rows, "keras_ratios": ratios}


def format_side_by_side(results):
    """The printed side-by-side table, the runtimes' thread settings, the unavailable pairs and the Keras ratios."""
    block, settings = results["side_by_side"], results["settings"]
    if not block["rows"]:
        return ""
    batch = settings["throughput_batch"]
    lines = [(f"\nSide by side, EfficientPose, {block['rows'][0]['objects']} object(s), one interleaved run, "
             f"{settings['runs']} runs, --threads {settings['threads'] or 'default'} (end to end ms, 640x480 in, poses out)"),
             (f"{'backend':12s}{'precision':10s}{'variant':14s}{'median':>8s}{'min':>8s}{'max':>8s}"
             f"{'img/s b1':>10s}{f'img/s b{batch}':>10s}  detections")]
    for row in block["rows"]:
        throughput = f"{row['images_per_s_throughput']:10.1f}" if row["images_per_s_throughput"] else f"{'-':>10s}"
        lines.append(f"{row['backend']:12s}{row['precision']:10s}{row['variant']:14s}{row['median']:8.1f}"
                     f"{row['min']:8.1f}{row['max']:8.1f}{row['images_per_s_batch1']:10.1f}{throughput}  {row['detections']}")
    for missing in results.get("unavailable", []):
        lines.append(f"{missing['backend']:12s}{missing['precision']:10s}not available: {missing['reason']}")
    lines.append("thread settings each runtime reported it used:")
    seen = set()
    for row in block["rows"]:
        text = ", ".join(f"{key}={value}" for key, value in row["threads_used"].items())
        if (row["backend"], row["precision"], text) not in seen:
            seen.add((row["backend"], row["precision"], text))
            lines.append(f"  {row['backend']} {row['precision']}: {text}")
        used = row["threads_used"].get("ov_inference_precision")
        if row["precision"] == "bf16" and used not in (None, "bf16"):
            lines.append(f"  note: OpenVINO ran the bf16 row in {used}: this CPU has no bf16 arithmetic (AVX512-BF16/AMX)")
    for name, value in block["keras_ratios"].items():
        lines.append(f"  keras {name.replace('_', ' ')}: {value:.3f}x")
    return "\n".join(lines)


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
                         for s in benchmarking.STAGES]
                lines.append(f"{model_name:14s}{count:>8d}  {cells[0]:>22s}  {cells[1]:>24s}  {cells[2]:>24s}  {entry['fps']:6.1f}")
        for name, value in block["ratios"].items():
            lines.append(f"  {name}: {value:.3f}")
    lines.append(PAPER_TABLE5_NOTE)
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Charts
# --------------------------------------------------------------------------------------------


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _title(results):
    machine = results["machine"]
    return (f"phi={results['settings']['phi']}, {machine['cpu'][:40]}, "
            f"{machine['threads_requested'] or 'all'} threads")


def save_plot(results, path):
    """End to end (median, min-max bars) against the number of objects, one line per model/backend (f32)."""
    plt = _pyplot()
    figure, axis = plt.subplots(figsize=(6.4, 4.2))
    for model_name, backend in sorted({(r["model"], r["backend"]) for r in results["runs"]}):
        entries = [_find(results["runs"], model_name, backend, count) for count in range(1, MULTI_OBJECT_COUNT + 1)]
        entries = [entry for entry in entries if entry]
        if not entries:
            continue
        medians = np.array([r["end_to_end"]["median"] for r in entries])
        low = medians - np.array([r["end_to_end"]["min"] for r in entries])
        high = np.array([r["end_to_end"]["max"] for r in entries]) - medians
        axis.errorbar([r["objects"] for r in entries], medians, yerr=[low, high], marker="o", capsize=3,
                      label=f"{model_name} ({backend})")
    axis.set_xlabel("objects per image")
    axis.set_ylabel("end-to-end time per image [ms]")
    axis.set_title(_title(results), fontsize=9)
    axis.set_xticks(range(1, MULTI_OBJECT_COUNT + 1))
    axis.set_ylim(bottom=0)
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def save_side_by_side_plot(results, path):
    """Bar chart: end to end at batch 1 (median, min-max whiskers) and images/s, one bar per runtime row."""
    rows = results["side_by_side"]["rows"]
    plt = _pyplot()
    figure, (latency, throughput) = plt.subplots(1, 2, figsize=(10, 0.45 * len(rows) + 1.6), sharey=True)
    labels = [f"{r['backend']} {r['precision']}" + ("" if r["variant"] in (DEFAULT_VARIANT, EXPORT_VARIANT)
                                                    else f" ({r['variant']})") for r in rows]
    positions = np.arange(len(rows))
    medians = np.array([r["median"] for r in rows])
    whiskers = [medians - [r["min"] for r in rows], np.array([r["max"] for r in rows]) - medians]
    latency.barh(positions, medians, xerr=whiskers, capsize=3, color="tab:blue")
    latency.set_yticks(positions, labels, fontsize=8)
    latency.invert_yaxis()
    latency.set_xlabel("end to end, batch 1 [ms] (median, min-max)")
    batch = results["settings"]["throughput_batch"]
    height = 0.4
    throughput.barh(positions - height / 2, [r["images_per_s_batch1"] for r in rows], height, label="batch 1")
    throughput.barh(positions + height / 2, [r["images_per_s_throughput"] or 0 for r in rows], height,
                    label=f"batch {batch}")
    throughput.set_xlabel("images/s")
    throughput.legend(fontsize=8)
    for axis in (latency, throughput):
        axis.grid(alpha=0.3, axis="x")
    figure.suptitle(_title(results), fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def build_parser():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="See the module docstrings of benchmark and benchmarking for how the "
                                            "object count is controlled.")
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
    parser.add_argument("--threads", type=int,
                        help="CPU threads for every runtime: TensorFlow's intra- and inter-op pools, ONNX Runtime's "
                             "intra-op threads, OpenVINO's INFERENCE_NUM_THREADS, TFLite's num_threads (default: each "
                             "runtime's own choice); the report prints what each used")
    parser.add_argument("--backend", nargs="+", default=["keras"], choices=runtime.BACKENDS,
                        help="runtimes to time; exports are made on the fly (default: keras)")
    parser.add_argument("--precision", nargs="+", default=["f32"], choices=PRECISIONS,
                        help="precisions to time on every backend that offers them: f32; bf16 (OpenVINO's inference "
                             "precision, fast on CPUs with AVX512-BF16/AMX, outside the 1e-3 parity of f32); int8 "
                             "(export.py's quantisation, calibrated on the benchmark image). Pairs a backend does not "
                             "offer are listed as not available (default: f32)")
    parser.add_argument("--objects", type=int, nargs="+",
                        help="object counts (default: 1..8 for keras, 1 and 8 for exports); bf16, int8, the Keras "
                             "variants and throughput mode run at the first")
    parser.add_argument("--throughput-batch", type=int, default=DEFAULT_THROUGHPUT_BATCH,
                        help="images per call in throughput mode, for images/s of offline processing; 0 or 1 skips "
                             "it (default: %(default)s)")
    parser.add_argument("--no-vanilla", action="store_true", help="skip the vanilla EfficientDet")
    parser.add_argument("--keras-variants", nargs="*", default=list(EXTRA_KERAS_VARIANTS), choices=EXTRA_KERAS_VARIANTS,
                        metavar="VARIANT",
                        help="Keras variants timed at batch 1 beside folded-fixed (batch norms folded, batch fixed "
                             "per trace: what inference.py runs): folded-free (one trace with a free batch "
                             "dimension, whose batched NMS is slower), built-fixed and built-free (batch norms not "
                             "folded); give none to skip them (default: all three)")
    parser.add_argument("--no-fold-batch-norm", action="store_true",
                        help="time the Keras models as built, without folding their batch norms into the "
                             "convolutions (inference.py folds them; folding speeds up the shared backbone and "
                             "BiFPN, not the pose heads' group norms, so it raises the pose / vanilla ratio)")
    parser.add_argument("--openvino-precision", choices=("f32", "bf16"),
                        help="older spelling of --precision for OpenVINO: times only that precision")
    parser.add_argument("--output", default="benchmark_output",
                        help="folder for benchmark.json and the charts; an existing one that this command did not "
                             "write is refused")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --output folder whatever it holds")
    return parser


def is_previous_output(path):
    """A folder this command wrote: its JSON and charts, nothing else."""
    return os.path.isdir(path) and set(os.listdir(path)) <= {BENCHMARK_JSON, BENCHMARK_PLOT, SIDE_BY_SIDE_PLOT}


def main(argv=None):
    """Command-line entry point; prints the machine, the side-by-side table, Table 5 and the ratios; returns 0."""
    args = build_parser().parse_args(argv)
    if args.openvino_precision:
        args.precision = [args.openvino_precision]
    outputs.check_output(args.output, is_previous_output, args.overwrite)
    if any(count < 1 or count > 99 for count in args.objects or []):
        raise SystemExit("--objects: counts must be in 1..99")
    if args.throughput_batch < 0:
        raise SystemExit("--throughput-batch: must be 0 (off) or a positive batch size")
    runtime.configure_tensorflow_threads(args.threads)
    machine = benchmarking.machine_description(args.threads)
    print(f"CPU: {machine['cpu']} ({machine['usable_cores']} usable cores); threads: "
          f"{args.threads or 'runtime default'} (TF intra {machine.get('tf_intra_op')}, "
          f"inter {machine.get('tf_inter_op')}); GPUs: {machine.get('gpus') or 'none'}")
    results = run_benchmark(args)
    print(format_side_by_side(results))
    print(format_table5(results))
    with outputs.atomic_output(args.output, is_previous_output, args.overwrite) as folder:
        os.makedirs(folder)
        with open(os.path.join(folder, BENCHMARK_JSON), "w", encoding="utf-8") as file:
            json.dump(results, file, indent=2)
        save_plot(results, os.path.join(folder, BENCHMARK_PLOT))
        if results["side_by_side"]["rows"]:
            save_side_by_side_plot(results, os.path.join(folder, SIDE_BY_SIDE_PLOT))
    print(f"\nwrote {BENCHMARK_JSON}, {BENCHMARK_PLOT} and {SIDE_BY_SIDE_PLOT} in {args.output}")
    return 0


if __name__ == "__main__":
    cli.run(main)
