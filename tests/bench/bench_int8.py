"""Accuracy and speed of every precision of a trained model: Keras, OpenVINO f32, bf16, int8 (issue 15).

Exports the model once per precision (int8 in several float-scope variants, each
``runtime.export.quantize.quantize_openvino`` on the training split's images), evaluates every export on the
test split with the evaluator that ``evaluate.py`` runs (ADD(-S) per object and averaged, mean
translation and rotation errors), and times them in one interleaved run (batch 1, ``--threads``,
NMS included, the median of ``--runs``). Writes ``results.json`` and ``results.md`` to
``--output``, plus OpenVINO's per-node profile (``runtime.export.quantize.profile_openvino``) of f32 and
every int8 variant with ``--profile``. Exports are kept in ``--output``/exports and reused.

Run on a quiet machine (on the shared CI box: ``flock /tmp/heavy.lock``):

    python tests/bench/bench_int8.py --weights /tmp/demo_pre/snapshots/phi_0_occlusion_best_ADD\\(-S\\).weights.h5 \\
        --output /tmp/int8_results --profile occlusion /tmp/demo_pre/dataset
"""
import argparse
import json
import os
import pathlib
import statistics
import sys
import time

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO_ROOT))
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

# int8 variants: (float scopes, extra nncf.quantize options); "shipped" adds export.py's own
# (runtime.export.quantize.DEFAULT_FLOAT_SCOPES). Options are spelled as strings so that they print in the JSON.
VARIANTS = {
    "int8-plain": ((), {}),
    "int8-decoding-f32": (("decoding",), {}),
    "int8-pose-heads-f32": (("decoding", "pose_heads"), {}),
    "int8-pose-subnets-f32": (("decoding", "pose_subnets"), {}),
    "int8-pose-heads-f32-mixed": (("decoding", "pose_heads"), {"preset": "mixed"}),
    # Only the backbone and the BiFPN in int8; every head subnet in float.
    "int8-subnets-f32": (("decoding", "pose_subnets", "class_box_subnets"), {}),
    # The pose heads and the class and box subnets in float: backbone, BiFPN and pose subnets int8.
    "int8-class-box-f32": (("decoding", "pose_heads", "class_box_subnets"), {}),
    # Regular convolutions in int8, the depthwise ones in float (AVX2 has no int8 depthwise advantage).
    "int8-no-depthwise": (("decoding", "pose_heads", "depthwise"), {}),
    # nncf.quantize_with_accuracy_control from the plain quantisation: quantisers go back to float
    # until the ADD(-S) of --validation-size training images drops by at most --max-accuracy-drop.
    "int8-accuracy-aware": (("decoding",), {"accuracy_aware": True}),
    "int8-subnets-f32-accuracy-aware": (("decoding", "pose_subnets", "class_box_subnets"), {"accuracy_aware": True}),
}
# Issue 15's acceptance: int8 against Keras.
MAX_AVERAGE_ADD_DROP = 2.0  # points of ADD(-S) [%], averaged over objects
MAX_OBJECT_ADD_DROP = 4.0  # points, any object
MAX_TRANSLATION_GROWTH = 0.10  # relative growth of the mean translation error
MAX_ROTATION_GROWTH_DEGREES = 1.0
WARMUP_RUNS = 3


def _variant_list(text):
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in VARIANTS and name != "shipped"]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown variant(s) {unknown}; choose from {sorted(VARIANTS)} or 'shipped'")
    return names


def _parse_args(argv):
    import generators

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", required=True, help="the trained model (.weights.h5 with training_info.json, or .keras)")
    parser.add_argument("--output", required=True, help="folder for results.json, results.md, profiles and exports")
    parser.add_argument("--calibration-size", type=int, default=300, help="int8 calibration images (default: 300)")
    parser.add_argument("--validation-size", type=int, default=90,
                        help="training images scoring the accuracy-aware variants' candidates (default: 90)")
    parser.add_argument("--max-accuracy-drop", type=float, default=2.0,
                        help="ADD(-S) points the accuracy-aware variants may lose on those images (default: 2.0)")
    parser.add_argument("--max-iterations", type=int, default=None,
                        help="at most this many quantiser groups returned to float (default: no limit)")
    parser.add_argument("--threads", type=int, default=2, help="CPU threads of every runtime (default: 2)")
    parser.add_argument("--runs", type=int, default=30, help="timed runs per model, interleaved (default: 30)")
    parser.add_argument("--variants", type=_variant_list, default=None,
                        help=f"comma-separated int8 variants to measure, of {', '.join(sorted(VARIANTS))} and 'shipped' "
                             "(runtime.export.quantize.DEFAULT_FLOAT_SCOPES); default: all")
    parser.add_argument("--no-keras", action="store_true", help="leave the Keras row out (its evaluation is the slowest)")
    parser.add_argument("--profile", action="store_true", help="write OpenVINO's per-node profile of f32 and each int8")
    parser.add_argument("--rebuild", action="store_true", help="export again even when --output/exports has the file")
    generators.add_dataset_subparsers(parser)
    return parser.parse_args(argv)


def _exports(args, prediction_model, folder, variants, calibration):
    """{row name: .xml}, exporting what ``folder`` lacks."""
    import openvino

    import runtime.metadata as metadata
    from runtime.export import quantize as quantization
    from runtime.export.dispatch import export
    from runtime.export.saved_model import export_saved_model

    folder.mkdir(parents=True, exist_ok=True)
    saved_model = folder / "saved_model_batch1"
    paths = {"OpenVINO f32": folder / "f32.xml", "OpenVINO bf16": folder / "bf16.xml"}
    paths.update({f"OpenVINO {name}": folder / f"{name}.xml" for name in variants})
    if args.rebuild or not paths["OpenVINO f32"].is_file():
        if not saved_model.is_dir():
            export_saved_model(prediction_model, str(saved_model), batch_size=1)
        export(prediction_model, "openvino", str(paths["OpenVINO f32"]), saved_model=str(saved_model),
               overwrite=True)  # fmt: skip
    if args.rebuild or not paths["OpenVINO bf16"].is_file():
        # What export.py --precision bf16 writes: the f32 IR with bf16 recorded in its rt_info.
        model = openvino.Core().read_model(str(paths["OpenVINO f32"]))
        metadata.set_inference_precision(model, "bf16")
        openvino.save_model(model, str(paths["OpenVINO bf16"]), compress_to_fp16=False)
    for name, (patterns, options) in variants.items():
        path = paths[f"OpenVINO {name}"]
        if args.rebuild or not path.is_file():
            start = time.perf_counter()
            model = openvino.Core().read_model(str(paths["OpenVINO f32"]))
            if options.get("accuracy_aware"):
                quantized = _accuracy_aware(args, model, calibration, patterns, int(prediction_model.inputs[0].shape[1]))
            else:
                quantized = quantization.quantize_openvino(model, calibration, patterns, **_nncf_options(options))
            openvino.save_model(quantized, str(path), compress_to_fp16=False)
            print(f"{name}: quantised in {time.perf_counter() - start:.0f} s -> {path}", flush=True)
    return {name: str(path) for name, path in paths.items()}


def _accuracy_aware(args, model, calibration, patterns, input_size):
    from runtime.export import quantize as quantization

    control = quantization.accuracy_control_from_arguments(args, input_size)
    return quantization.quantize_openvino_accuracy_aware(model, calibration, scopes=patterns,
                                                         max_iterations=args.max_iterations, **control)  # fmt: skip


def _nncf_options(options):
    import nncf

    return {key: nncf.QuantizationPreset(value) if key == "preset" else value for key, value in options.items()}


def _summary(results, objects):
    from eval import evaluator

    per_object = {objects[label].name: 100.0 * summary[evaluator.MIXED_ADD_KEY]
                  for label, summary in results["per_object"].items() if summary[evaluator.NUM_INSTANCES_KEY]}
    average = results["average"]
    return {"add_s_per_object": per_object, "add_s_average": 100.0 * average[evaluator.MIXED_ADD_KEY],
            "translation_error_mm": average[evaluator.TRANSLATION_MEAN_KEY],
            "rotation_error_deg": average[evaluator.ROTATION_MEAN_KEY],
            "detected": f"{average[evaluator.NUM_DETECTED_KEY]}/{average[evaluator.NUM_INSTANCES_KEY]}"}


def _runs_as(predictor):
    """The inference precision the runtime really uses (OpenVINO: what the compiled model reports)."""
    compiled = getattr(predictor, "_compiled", None)
    return "f32" if compiled is None else str(compiled.get_property("INFERENCE_PRECISION_HINT"))


def _cpu():
    """The CPU's name and the int8/bf16 instruction sets OpenVINO's kernels can use."""
    flags, name = set(), "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as file:
            for line in file:
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                elif line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    wanted = ("avx2", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_int8", "amx_bf16")
    return {"name": name, "cores": os.cpu_count(), "isa": [flag for flag in wanted if flag in flags]}


def _meets_targets(row, keras):
    drops = [keras["add_s_per_object"][name] - value for name, value in row["add_s_per_object"].items()]
    return bool(keras["add_s_average"] - row["add_s_average"] <= MAX_AVERAGE_ADD_DROP
                and max(drops) <= MAX_OBJECT_ADD_DROP
                and row["translation_error_mm"] <= (1.0 + MAX_TRANSLATION_GROWTH) * keras["translation_error_mm"]
                and row["rotation_error_deg"] <= keras["rotation_error_deg"] + MAX_ROTATION_GROWTH_DEGREES)


def _time_interleaved(predictors, image, camera, runs):
    """Median, min and max ms of each predictor, the runs interleaved (one round over all each time)."""
    times = {name: [] for name in predictors}
    for predictor in predictors.values():
        for _ in range(WARMUP_RUNS):
            predictor.predict(image, camera)
    for _ in range(runs):
        for name, predictor in predictors.items():
            start = time.perf_counter()
            predictor.predict(image, camera)
            times[name].append(1000.0 * (time.perf_counter() - start))
    return {name: {"median_ms": statistics.median(values), "min_ms": min(values), "max_ms": max(values)}
            for name, values in times.items()}


def _markdown(rows, object_names):
    header = ["model", *[f"{name} ADD(-S)" for name in object_names], "ADD(-S) avg", "t err [mm]", "R err [°]",
              "detected", "runs as", "median [ms]", "× f32", "meets targets"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, row in rows.items():
        cells = [name, *[f"{row['add_s_per_object'][object_name]:.1f}" for object_name in object_names],
                 f"{row['add_s_average']:.1f}", f"{row['translation_error_mm']:.1f}", f"{row['rotation_error_deg']:.2f}",
                 row["detected"], row["runs_as"], f"{row['median_ms']:.1f} ({row['min_ms']:.1f}–{row['max_ms']:.1f})",
                 f"{row['ratio_to_f32']:.2f}", {True: "yes", False: "no", None: "reference"}[row["meets_targets"]]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _profile_markdown(profiles):
    lines = []
    for name, profile in profiles.items():
        lines.append(f"\n### {name}\n\n| node type | ms | | kernel | ms |\n|---|---|---|---|---|")
        types, kernels = list(profile["by_type"].items())[:12], list(profile["by_kernel"].items())[:12]
        for index in range(max(len(types), len(kernels))):
            left = f"{types[index][0]} | {types[index][1]:.2f}" if index < len(types) else " | "
            right = f"{kernels[index][0]} | {kernels[index][1]:.2f}" if index < len(kernels) else " | "
            lines.append(f"| {left} | | {right} |")
    return "\n".join(lines)


def main(argv=None):
    args = _parse_args(argv)
    import runtime

    runtime.configure_tensorflow_threads(args.threads)
    import generators
    from eval import evaluator
    from runtime.export import quantize as quantization

    output = pathlib.Path(args.output)
    prediction_model = runtime.load_keras_model(args.weights)
    input_size = int(prediction_model.inputs[0].shape[1])
    test_reader = generators.create_generator(args, train=False, input_size=input_size, six_dof_augmentation=False,
                                              color_augmentation=False, shuffle=False)  # fmt: skip
    objects = evaluator.object_infos_from_reader(test_reader)
    names = args.variants if args.variants is not None else sorted(VARIANTS) + ["shipped"]
    variants = {name: VARIANTS[name] for name in names if name in VARIANTS}
    if "shipped" in names:
        variants["int8-shipped"] = (quantization.DEFAULT_FLOAT_SCOPES, {})
    calibration = quantization.calibration_from_arguments(args, input_size)
    paths = _exports(args, prediction_model, output / "exports", variants, calibration)
    predictors = {} if args.no_keras else {"Keras": runtime.KerasPredictor(prediction_model)}
    predictors.update({name: runtime.load_predictor(path, threads=args.threads) for name, path in paths.items()})
    rows = {}
    for name, predictor in predictors.items():
        start = time.perf_counter()
        results = evaluator.evaluate(predictor, test_reader, input_size, objects=objects,
                                     translation_scale=test_reader.translation_scale, progress=False)  # fmt: skip
        rows[name] = _summary(results, objects)
        rows[name]["settings"] = predictor.thread_settings() if hasattr(predictor, "thread_settings") else {}
        rows[name]["runs_as"] = _runs_as(predictor)
        print(f"{name}: ADD(-S) {rows[name]['add_s_average']:.1f} ({time.perf_counter() - start:.0f} s)", flush=True)
    sample = quantization.network_inputs(test_reader, 0)
    timings = _time_interleaved(predictors, sample["image"], sample["camera_parameters"], args.runs)
    reference = rows.get("Keras")
    for name, row in rows.items():
        row.update(timings[name])
        row["ratio_to_f32"] = row["median_ms"] / timings["OpenVINO f32"]["median_ms"]
        row["meets_targets"] = None if reference is None or name == "Keras" else _meets_targets(row, reference)
    object_names = list(next(iter(rows.values()))["add_s_per_object"])
    table = _markdown(rows, object_names)
    payload = {"cpu": _cpu(), "weights": os.path.abspath(args.weights), "dataset": args.dataset_type, "test_images": test_reader.size(),
               "calibration_images": len(calibration), "threads": args.threads, "runs": args.runs,
               "variants": {name: {"float_scopes": list(patterns), "nncf_options": options}
                            for name, (patterns, options) in variants.items()},
               "rows": rows, "exports": paths}  # fmt: skip
    if args.profile:
        profile_names = ["OpenVINO f32", *[f"OpenVINO {name}" for name in variants]]
        payload["profiles"] = {name: quantization.profile_openvino(paths[name], sample, threads=args.threads)
                               for name in profile_names}
        table += "\n\n## OpenVINO per-node profile (ms per inference)\n" + _profile_markdown(payload["profiles"])
    (output / "results.json").write_text(json.dumps(payload, indent=2, default=str))
    (output / "results.md").write_text(table + "\n")
    print(f"CPU: {payload['cpu']}\n{table}")
    return payload


if __name__ == "__main__":
    main()
