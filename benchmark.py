"""Runtime analysis in the layout of the paper's Table 5 and Figure 1, and every runtime side by side.

For EfficientPose and the vanilla EfficientDet built by the same code
(``build_EfficientPose(..., pose_heads=False)``) it times, per image:

- preprocessing: ``runtime.prediction.prepare_inputs`` (training's resize + pad and the camera
  vector) on a decoded 640x480 RGB image (decoding the file is not timed);
- network: ``Predictor.predict`` (backbone, BiFPN, heads and the in-graph NMS);
- end to end: preprocessing + network + decoding the kept detections into poses, i.e. image in,
  poses out. This is ``runtime.prediction.timed_prediction``, the path inference.py times.

Every configuration is timed in one interleaved (round-robin) run with the same thread settings:
each backend (``--backend``) at each precision (``--precision``: f32, OpenVINO's bf16, int8 from
export.py's quantisation), at batch 1 and, for offline processing, at ``--throughput-batch``
images per call (images/s). The Keras model also runs as built and with a free batch dimension,
beside the folded, fixed-batch model that inference.py runs. The report gives the median, min and
max over ``--runs`` timed runs after ``--warmup`` untimed ones, the thread settings each runtime
reports it used, Table 5 (1 and 8 objects, with and without the pose heads), the end-to-end time
against the number of objects (1..8), and two charts.

The object count is set through the score threshold (``runtime.benchmarking``'s module docstring
says how); the detections each timed run returned are recorded and checked. The tables and charts
are ``runtime.benchmark_report``'s.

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

from core import cli, outputs

cli.quiet_logs()

from runtime.benchmark_report import (
    DEFAULT_VARIANT,
    EXPORT_VARIANT,
    KERAS_VARIANTS,
    MULTI_OBJECT_COUNT,
    SINGLE_OBJECT_COUNT,
    format_side_by_side,
    format_table5,
    save_plot,
    save_side_by_side_plot,
    side_by_side,
    table5,
)
from runtime.export.common import INT8_FORMATS, unavailable_reason  # noqa: F401  (also benchmark.unavailable_reason)
from runtime.predictors import BACKENDS, configure_tensorflow_threads
from runtime.timing import (
    BENCHMARK_TRANSLATION_SCALE,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    LINEMOD_CAMERA,
    benchmark_image,
    machine_description,
    summarise_record,
    time_interleaved,
)
from weights.formats import check_model_file

DEFAULT_NUM_CLASSES = 8
MAX_OBJECTS = 99  # --objects: detections one count-controlled model can be set to return
DEFAULT_RUNS = 30
DEFAULT_WARMUP = 5
# Images per call in throughput mode: the batch an offline job would feed.
DEFAULT_THROUGHPUT_BATCH = 8
PRECISIONS = ("f32", "bf16", "int8")
EXTRA_KERAS_VARIANTS = tuple(name for name in KERAS_VARIANTS if name != DEFAULT_VARIANT)
BENCHMARK_JSON = "benchmark.json"
BENCHMARK_PLOT = "runtime_vs_objects.png"
SIDE_BY_SIDE_PLOT = "side_by_side.png"

Config = collections.namedtuple("Config", "model backend precision variant objects batch_size")


# The model's settings where neither the command line nor the training_info.json beside --weights gives them.
SETTING_DEFAULTS = {"phi": 0, "num_classes": DEFAULT_NUM_CLASSES, "input_size": None, "original_bifpn_outputs": False}


def model_settings(args, verbose=False):
    """(φ, class count, input size, original BiFPN wiring): the command line's, else the run
    configuration (training_info.json) beside --weights, else defaults (``core.cli.resolve_settings``)."""
    settings, _ = cli.resolve_settings(args, cli.model_config(args.weights), SETTING_DEFAULTS, verbose=verbose)
    return int(settings["phi"]), int(settings["num_classes"]), settings["input_size"], settings["original_bifpn_outputs"]


def build_controlled(args, pose_heads, image_rgb):
    """A ``CountControlledModel`` of EfficientPose (random, or ``--weights``) or the vanilla EfficientDet, and its input batch."""
    import model as model_lib
    from runtime.benchmarking import CountControlledModel
    from runtime.loading import load_keras_model
    from runtime.prediction import prepare_inputs

    phi, num_classes, input_size, original_wiring = model_settings(args)
    trained = bool(pose_heads and args.weights)
    if trained:  # the one path from a file to a model; no batch-norm calibration, so no training model
        training_model, prediction_model = None, load_keras_model(args.weights, phi, num_classes, input_size, 0.0)
    else:
        training_model, prediction_model = model_lib.build_EfficientPose(
            phi, num_classes, input_size=input_size, score_threshold=0.0, pose_heads=pose_heads,
            original_bifpn_outputs=original_wiring,
        )
    size = int(prediction_model.inputs[0].shape[1])
    image, camera = prepare_inputs(image_rgb, LINEMOD_CAMERA, size, BENCHMARK_TRANSLATION_SCALE)
    controlled = CountControlledModel(training_model, prediction_model, image, camera, calibrate=not trained,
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
        int8.calibrate_on(*controlled.inputs)
    return controlled.export_for(config.objects, config.backend, folder, args.threads, config.precision,
                                 config.batch_size, exporter=int8 if config.precision == "int8" else None)


def run_benchmark(args):
    """All measurements, as a JSON-serialisable dict."""
    from runtime.benchmarking import CalibrationError, Int8Exporter

    image_rgb = benchmark_image(args.image)
    results = {"machine": machine_description(args.threads), "settings": _settings(args), "runs": []}
    models = {"EfficientPose": True} if args.no_vanilla else {"EfficientPose": True, "EfficientDet": False}
    predictors, int8 = {}, Int8Exporter()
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
        records = time_interleaved(predictors, image_rgb, LINEMOD_CAMERA, args.runs, args.warmup,
                                   batch_sizes={config: config.batch_size for config in predictors})
    for config, record in records.items():
        expected = getattr(predictors[config], "expected_detections", config.objects)
        if set(record["detections"]) != {expected}:
            raise CalibrationError(f"{_label(config)}: asked for {expected} detections, runs returned "
                                   f"{sorted(set(record['detections']))}")
        entry = {**config._asdict(), "input_size": predictors[config].input_size,
                 "threads_used": predictors[config].thread_settings(),
                 **summarise_record(record), "raw_ms": record}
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


def build_parser():
    parser = cli.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="See the module docstrings of benchmark and runtime.benchmarking for how "
                                       "the object count is controlled.")
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    cli.add_model_options(
        parser, "trained EfficientPose Keras weights (.weights.h5, .keras; default: random, batch-norm calibrated); "
        f"without them --num-classes defaults to {DEFAULT_NUM_CLASSES}, as Occlusion",
        include=("weights", "phi", "num_classes", "input_size", "threads"), required_weights=False,
        threads_help="CPU threads for every runtime: TensorFlow's intra- and inter-op pools, ONNX Runtime's intra-op "
                     "threads, OpenVINO's INFERENCE_NUM_THREADS, TFLite's num_threads (default: each runtime's own "
                     "choice); the report prints what each used",
    )  # fmt: skip
    parser.add_argument("--image", help="benchmark image, resized to 640x480 (default: random 640x480 noise)")
    parser.add_argument("--runs", type=cli.positive_int, default=DEFAULT_RUNS, help="timed runs (default: %(default)s)")
    parser.add_argument("--warmup", type=cli.non_negative_int, default=DEFAULT_WARMUP,
                        help="untimed runs first (default: %(default)s)")
    parser.add_argument("--backend", nargs="+", default=["keras"], choices=BACKENDS,
                        help="runtimes to time; exports are made on the fly (default: keras)")
    parser.add_argument("--precision", nargs="+", default=["f32"], choices=PRECISIONS,
                        help="precisions to time on every backend that offers them: f32; bf16 (OpenVINO's inference "
                             "precision, fast on CPUs with AVX512-BF16/AMX, outside the 1e-3 parity of f32); int8 "
                             "(export.py's quantisation, calibrated on the benchmark image). Pairs a backend does not "
                             "offer are listed as not available (default: f32)")
    parser.add_argument("--objects", type=cli.number_in(1, MAX_OBJECTS, int), nargs="+",
                        help="object counts (default: 1..8 for keras, 1 and 8 for exports); bf16, int8, the Keras "
                             "variants and throughput mode run at the first")
    parser.add_argument("--throughput-batch", type=cli.non_negative_int, default=DEFAULT_THROUGHPUT_BATCH,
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
    # The cheap checks, before TensorFlow loads: the output, the files, the run configuration.
    outputs.check_output(args.output, is_previous_output, args.overwrite)
    cli.check_exists(args.image, "--image")
    benchmark_image(args.image)  # decodes: an unreadable image fails here, not after TensorFlow
    if args.weights is not None:  # Keras weights: the benchmark makes each --backend's export itself
        cli.check_keras_weights(args.weights, "benchmark.py", "; it makes each --backend's export itself")
        check_model_file(args.weights)
    model_settings(args, verbose=args.verbose)
    configure_tensorflow_threads(args.threads)
    machine = machine_description(args.threads)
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
