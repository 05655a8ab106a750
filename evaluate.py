"""Evaluates a trained EfficientPose model on a dataset and prints the paper's tables.

Usage::

    python evaluate.py --weights W [--phi P] [--input-size S] [--output FILE.json] [--plot FILE.png]
        linemod PATH --object-id N | occlusion PATH | bop PATH
    python evaluate.py --score-bop-results CSV bop PATH [--test-split test] [--targets FILE]
        [--output scores.json]

For the ``bop`` dataset the BOP19 average recalls are printed beside ADD(-S), and
``--bop-results OUT.csv`` (or a folder, for BOP's ``efficientpose_DATASET-SPLIT.csv``) writes the
model's BOP19 results file; with a targets file only the target images are predicted.
``--score-bop-results`` scores any method's BOP19 results file (no model, no ``--weights``) with
the BOP19 average recalls AR_VSD (when the split has ``depth/``), AR_MSSD, AR_MSPD and AR; see
eval/bop_results.py.

``--phi``, ``--input-size`` and ``--score-threshold`` default to the ``training_info.json`` that
train.py writes beside its checkpoints, when there is one, and otherwise to φ=0 at its table size.
The test split is evaluated without augmentation.

Output: the per-object ADD(-S) row in the layout of the paper's Table 2 (Linemod) and Table 3
(Occlusion), objects as columns and symmetric objects marked ``*``, then one row per object with
every metric (ADD, ADD-S, 2D projection, 5 cm 5°, box AP, translation and rotation errors, mean point
distances, detections). ``--output`` writes all of it, plus the per-instance distances, as JSON;
``--plot`` saves the ADD(-S) accuracy against the threshold (fraction of the diameter) as a PNG.
"""
import argparse
import json
import math
import os
import sys
import time
import warnings

import cli
import outputs
import run_config

cli.quiet_logs()

import numpy as np
from tqdm import tqdm

from eval import evaluator

# Thresholds of the accuracy-versus-threshold plot, as fractions of the diameter.
PLOT_THRESHOLDS = np.linspace(0.0, 0.5, 101)


def build_parser():
    """The argument parser (dataset subcommands from ``generators``)."""
    import generators

    parser = argparse.ArgumentParser(description="Evaluate an EfficientPose model and print the metrics table.")

    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing --output / --plot that this command did not write (otherwise "
                             "such a file is refused before the evaluation starts)")
    parser.add_argument("--weights", default=None,
                        help="the model: train.py's .weights.h5, a .keras model, the original EfficientPose's .h5, "
                             "or an export (SavedModel folder, .onnx, .xml, .tflite) with its training_info.json; "
                             "required unless --score-bop-results is given")
    parser.add_argument("--bop-results", metavar="OUT", default=None,
                        help="bop dataset: write the BOP19 results CSV here (a folder gets "
                             "efficientpose_DATASET-SPLIT.csv); only target images are predicted when "
                             "test_targets_bop19.json or --targets is there, time is per image from the loaded "
                             "image to the final poses")
    parser.add_argument("--score-bop-results", metavar="CSV", default=None,
                        help="score this BOP19 results file (scene_id,im_id,obj_id,score,R,t,time) against the "
                             "bop dataset's --test-split instead of evaluating a model; --output writes the JSON "
                             "(keys AR_MSSD, AR_MSPD, AR_VSD (null without depth/), AR, per_object)")
    parser.add_argument("--phi", type=int, default=None, choices=range(8),
                        help="scaling coefficient φ (default: from training_info.json, else 0)")
    parser.add_argument("--input-size", type=int, default=None,
                        help="network input size (default: from training_info.json, else the φ table's)")
    parser.add_argument("--score-threshold", type=float, default=None,
                        help=f"detection score threshold (default: from training_info.json, else {run_config.DEFAULT_SCORE_THRESHOLD})")
    parser.add_argument("--split", choices=("test", "train"), default="test", help="split to evaluate (default: test)")
    parser.add_argument("--output", default=None, help="write every number to this JSON file")
    parser.add_argument("--plot", default=None, help="save the ADD(-S) accuracy-vs-threshold curve to this PNG")
    parser.add_argument("--validation-image-save-path", default=None,
                        help="save every image with ground-truth and predicted cuboids here")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    subparsers = generators.add_dataset_subparsers(parser)
    _add_bop_scoring_options(subparsers)
    return parser


def _add_bop_scoring_options(subparsers):
    """``--targets`` for bop, and ``--output`` accepted after the dataset as well (BOP's usage)."""
    subparsers.choices["bop"].add_argument(
        "--targets", default=None,
        help="BOP19 targets file for the BOP19 scores and --bop-results (default: test_targets_bop19.json in PATH "
             "when present, else every ground-truth instance with visib_fract > 0)",
    )  # fmt: skip
    for subparser in subparsers.choices.values():
        # SUPPRESS: given here it sets args.output, absent it leaves the top-level value alone.
        subparser.add_argument("--output", default=argparse.SUPPRESS, help="same as --output before the dataset")


def _run_config(weights):
    import runtime

    try:
        return runtime.read_run_config(weights)
    except runtime.ModelLoadError as error:
        raise SystemExit(str(error)) from error


def resolve_settings(args):
    """φ, input size and score threshold: the command line, else training_info.json, else defaults."""
    config = _run_config(args.weights)
    phi = args.phi if args.phi is not None else (config.phi if config else 0)
    input_size = args.input_size if args.input_size is not None else (config.input_size if config else None)
    input_size = run_config.resolve_input_size(phi, input_size)
    # None: the model's own, decided by runtime.load_predictor (the training run's, else the default
    # for Keras weights; the run's or the export's NMS threshold for an export).
    return phi, int(input_size), args.score_threshold


def load_prediction_model(weights, phi, num_classes, input_size, score_threshold):
    """The model as a ``runtime.Predictor``: Keras weights (loaded strictly; the original's ``.h5``
    converted in memory) or any export (SavedModel, ONNX, OpenVINO, TFLite) with the
    ``training_info.json`` beside it. A model that does not fit the dataset stops with what differs."""
    import runtime

    try:
        predictor = runtime.load_predictor(weights, phi=phi, num_classes=num_classes, input_size=input_size,
                                           score_threshold=score_threshold)  # fmt: skip
    except (runtime.ModelLoadError, FileNotFoundError, ValueError) as error:
        raise SystemExit(f"--weights: {error}") from error
    if predictor.input_size != input_size:
        raise SystemExit(f"--weights {weights}: the model's input is {predictor.input_size}, the data is prepared "
                         f"for {input_size} (--input-size or its training_info.json)")  # fmt: skip
    config = _run_config(weights)
    recorded = config.num_classes if config else None
    if predictor.backend != "keras" and recorded is not None and recorded != num_classes:
        raise SystemExit(f"--weights {weights}: its training_info.json says {recorded} classes, the dataset has "
                         f"{num_classes} objects")  # fmt: skip
    return predictor


# --------------------------------------------------------------------------- tables


def _percent(value):
    return "   -  " if value is None or not math.isfinite(value) else f"{100.0 * value:6.2f}"


def _mean_std(mean, std):
    if not math.isfinite(mean):
        return "      -      "
    return f"{mean:6.1f} ± {std:5.1f}"


def _object_label(info):
    name = info.name + ("*" if info.symmetric else "")
    return name if info.object_id is None else f"{info.object_id:02d} {name}"


def paper_table(results, objects):
    """ADD(-S) in % with objects as columns, as the paper's Table 2 / Table 3 (symmetric: ``*``)."""
    labels = [label for label, summary in results["per_object"].items() if summary[evaluator.NUM_INSTANCES_KEY]]
    names = [objects[label].name + ("*" if objects[label].symmetric else "") for label in labels] + ["Average"]
    values = [results["per_object"][label][evaluator.MIXED_ADD_KEY] for label in labels]
    values.append(results["average"][evaluator.MIXED_ADD_KEY])
    widths = [max(len(name), 6) for name in names]
    header = "Method        | " + " | ".join(name.rjust(width) for name, width in zip(names, widths))
    row = "ADD(-S) [%]   | " + " | ".join(_percent(value).strip().rjust(width) for value, width in zip(values, widths))
    return "\n".join([header, "-" * len(header), row])


def metrics_table(results, objects):
    """One row per object with every metric, then the average."""
    header = (
        f"{'Object':<18} {'ADD(-S)':>7} {'ADD':>7} {'ADD-S':>7} {'2D-5px':>7} {'5cm5°':>7} {'AP':>7} "
        f"{'t error [mm]':>15} {'R error [°]':>15} {'ADD(-S) dist [mm]':>17} {'detected':>9}"
    )
    lines = [header, "-" * len(header)]
    rows = [(_object_label(objects[label]), summary) for label, summary in results["per_object"].items()
            if summary[evaluator.NUM_INSTANCES_KEY]]
    average = dict(results["average"], AP=results["average"][evaluator.MEAN_AP_KEY])
    for name, summary in rows + [("Average", average)]:
        lines.append(
            f"{name:<18} {_percent(summary[evaluator.MIXED_ADD_KEY]):>7} {_percent(summary[evaluator.ADD_KEY]):>7} "
            f"{_percent(summary[evaluator.ADDS_KEY]):>7} {_percent(summary[evaluator.PROJ2D_KEY]):>7} "
            f"{_percent(summary[evaluator.CM_DEGREE_KEY]):>7} {_percent(summary[evaluator.AP_KEY]):>7} "
            f"{_mean_std(summary[evaluator.TRANSLATION_MEAN_KEY], summary[evaluator.TRANSLATION_STD_KEY]):>15} "
            f"{_mean_std(summary[evaluator.ROTATION_MEAN_KEY], summary[evaluator.ROTATION_STD_KEY]):>15} "
            f"{_mean_std(summary[evaluator.MIXED_DISTANCE_MEAN_KEY], summary[evaluator.MIXED_DISTANCE_STD_KEY]):>17} "
            f"{summary[evaluator.NUM_DETECTED_KEY]:>4}/{summary[evaluator.NUM_INSTANCES_KEY]:<4}"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------- files


def _finite(value):
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def results_to_json(results, objects, settings):
    """Every number of an evaluation as JSON-ready data (NaN and inf as null)."""
    per_object = {}
    for label, summary in results["per_object"].items():
        info = objects[label]
        distances = results["distances"][label]
        per_object[info.name] = {
            "label": int(label),
            "object_id": info.object_id,
            "symmetric": bool(info.symmetric),
            "diameter": float(info.diameter),
            "metrics": {key: _finite(value) for key, value in summary.items()},
            "per_instance_distances": {key: [_finite(float(v)) for v in distances[key]] for key in ("add", "adds")},
        }
    return {
        "settings": settings,
        "average": {key: _finite(value) for key, value in results["average"].items()},
        "per_object": per_object,
    }


def save_plot(results, objects, path, thresholds=PLOT_THRESHOLDS):
    """ADD(-S) accuracy against the threshold (fraction of the diameter), one curve per object."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(7, 4.5))
    curves = []
    for label, distances in results["distances"].items():
        if len(distances["mixed"]) == 0:
            continue
        curve = evaluator.accuracy_curve(distances["mixed"], distances["diameter"], thresholds)
        curves.append(curve)
        axes.plot(thresholds, 100.0 * curve, label=_object_label(objects[label]))
    if curves:
        axes.plot(thresholds, 100.0 * np.mean(curves, axis=0), "k--", label="Average")
    axes.axvline(0.1, color="grey", linewidth=0.8)
    axes.set_xlabel("threshold (fraction of the object diameter)")
    axes.set_ylabel("ADD(-S) accuracy [%]")
    axes.set_ylim(0, 100)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


# --------------------------------------------------------------------------- BOP19


def score_bop_results(args):
    """``--score-bop-results``: prints the BOP19 table; writes ``--output`` JSON; returns the scores."""
    from eval import bop_results

    if args.dataset_type != "bop":
        raise SystemExit(f"--score-bop-results needs the bop dataset subcommand, got {args.dataset_type}")
    try:
        split = bop_results.BopSplit(args.bop_path, args.test_split)
        targets = split.targets(args.targets)
        with warnings.catch_warnings(record=True) as caught:  # printed as one line each, below
            warnings.simplefilter("always")
            estimates = bop_results.read_results(args.score_bop_results, split)
        for warning in caught:
            print(f"warning: {warning.message}", file=sys.stderr)
        scores = bop_results.score_results(split, estimates, targets)
    except bop_results.BopResultsError as error:
        raise SystemExit(str(error)) from error
    vsd_note = "" if scores["AR_VSD"] is not None else " (no depth/: no VSD)"
    print(f"\nBOP19 scores of {args.score_bop_results} on {split.split_dir}: {scores['num_estimates']} estimates, "
          f"{scores['num_targets']} targets{vsd_note}\n")
    print(bop_results.format_scores(scores))
    if args.output:
        outputs.write_text(args.output, json.dumps(scores, indent=2), **_output_rule("scores", args))
        print(f"\nscores written to {args.output}")
    return scores


def predict_timed(prediction_model, reader, input_size, indices, progress=True, on_image=None):
    """:func:`eval.evaluator.predict_reader` over ``indices``, timing each image for BOP19.

    The time runs from the loaded image to the final poses (preprocessing, network, rotation
    matrices); one untimed call first keeps the graph tracing out of the first image's time.

    Returns:
        tuple: predictions (with ``rotation_matrices``), ground truths, seconds per image.
    """
    from geometry import axis_angle_to_matrix

    predictions, ground_truths, times = [], [], []
    for count, index in enumerate(tqdm(indices, desc="Evaluating", disable=not progress, leave=False)):
        image = reader.load_image(index)
        truth = evaluator.ground_truth_record(reader, index)
        if count == 0:
            evaluator.predict_image(prediction_model, image, truth["camera_matrix"], input_size, reader.translation_scale)
        start = time.perf_counter()
        prediction = evaluator.predict_image(
            prediction_model, image, truth["camera_matrix"], input_size, reader.translation_scale
        )
        prediction["rotation_matrices"] = axis_angle_to_matrix(np.asarray(prediction["rotations"]).reshape(-1, 3))
        times.append(time.perf_counter() - start)
        predictions.append(prediction)
        ground_truths.append(truth)
        if on_image is not None:
            on_image(index, image, prediction, truth)
    return predictions, ground_truths, times


def _bop_results_path(out, reader):
    from eval import bop_results

    if os.path.isdir(out) or out.endswith(os.sep):
        os.makedirs(out, exist_ok=True)
        dataset = os.path.basename(os.path.normpath(reader.root))
        return os.path.join(out, bop_results.results_filename("efficientpose", dataset, reader.split))
    return out


def evaluate_bop(args, prediction_model, reader, input_size, objects):
    """ADD(-S) and the BOP19 average recalls of a model on a BOP split; writes ``--bop-results``.

    Returns:
        tuple: (results of :func:`eval.evaluator.evaluate_predictions`, BOP19 scores, images predicted).
    """
    from eval import bop_results

    try:
        split = bop_results.BopSplit(reader.root, reader.split)
        known = {int(i) for i in reader.object_ids}
        targets = {key: {obj: n for obj, n in wanted.items() if obj in known}
                   for key, wanted in split.targets(getattr(args, "targets", None)).items()}  # fmt: skip
        keys = [bop_results.image_key(reader.image_path(index)) for index in range(reader.size())]
    except bop_results.BopResultsError as error:
        raise SystemExit(str(error)) from error
    indices = list(range(reader.size()))
    if args.bop_results:  # BOP19: only the target images are predicted
        indices = [index for index in indices if targets.get(keys[index])]
    # The evaluator's own image saver (cuboids of ground truth and prediction), when asked for.
    on_image = evaluator._image_saver(reader, args.validation_image_save_path) if args.validation_image_save_path else None
    if on_image is not None:
        os.makedirs(args.validation_image_save_path, exist_ok=True)
    predictions, ground_truths, times = predict_timed(
        prediction_model, reader, input_size, indices, progress=not args.no_progress, on_image=on_image
    )
    results = evaluator.evaluate_predictions(predictions, ground_truths, objects)
    estimates = bop_results.estimates_from_predictions(
        [keys[index] for index in indices], [dict(p, rotations=p["rotation_matrices"]) for p in predictions],
        times, reader.label_to_object_id, targets,
    )  # fmt: skip
    if args.bop_results:
        path = _bop_results_path(args.bop_results, reader)
        bop_results.write_results(path, estimates)
        print(f"BOP19 results of {len(indices)} images written to {path}")
    scores = bop_results.score_results(split, estimates, {key: targets[key] for key in targets if targets[key]})
    return results, scores, len(indices)


# --------------------------------------------------------------------------- main


# Per output option: (what a previous run of this command wrote there, so a rerun may replace it; option name).
_OUTPUT_RULES = {
    "output": (outputs.is_json_with_keys(("settings", "per_object")), "--output"),
    "scores": (outputs.is_json_with_keys(("AR_MSSD", "AR_MSPD", "AR")), "--output"),
    "plot": (outputs.is_matplotlib_png, "--plot"),
}


def check_outputs(args):
    """Every output path is writable and holds nothing this command did not write, before any work."""
    if args.output:
        outputs.check_output(args.output, **_output_rule("scores" if args.score_bop_results else "output", args))
    if args.plot:
        outputs.check_output(args.plot, **_output_rule("plot", args))


def _output_rule(kind, args):
    is_replaceable, option = _OUTPUT_RULES[kind]
    return {"is_replaceable": is_replaceable, "overwrite": args.overwrite, "option": option}


def main(argv=None):
    """Evaluates and prints; returns the results dict of :func:`eval.evaluator.evaluate_predictions`.

    Args:
        argv (list[str] | None): command line (default: ``sys.argv[1:]``).
    """
    import generators

    parser = build_parser()
    args = parser.parse_args(argv)
    check_outputs(args)
    if args.score_bop_results:
        return score_bop_results(args)
    if args.weights is None:
        parser.error("--weights is required (unless --score-bop-results is given)")
    if args.bop_results and args.dataset_type != "bop":
        parser.error(f"--bop-results needs the bop dataset subcommand, got {args.dataset_type}")
    phi, input_size, score_threshold = resolve_settings(args)
    reader = generators.create_generator(
        args, train=args.split == "train", phi=phi, input_size=input_size,
        six_dof_augmentation=False, color_augmentation=False, shuffle=False,
    )  # fmt: skip
    prediction_model = load_prediction_model(args.weights, phi, reader.num_classes(), input_size, score_threshold)
    score_threshold = prediction_model.effective_score_threshold
    objects = evaluator.object_infos_from_reader(reader)
    bop_scores = None
    if args.dataset_type == "bop":
        results, bop_scores, num_images = evaluate_bop(args, prediction_model, reader, input_size, objects)
    else:
        results = evaluator.evaluate(
            prediction_model, reader, input_size, objects=objects, translation_scale=reader.translation_scale,
            progress=not args.no_progress, save_path=args.validation_image_save_path,
        )  # fmt: skip
        num_images = reader.size()
    print(f"\n{args.dataset_type} {args.split} split, {num_images} images, φ={phi}, input {input_size}, "
          f"weights {args.weights}\n")
    print(paper_table(results, objects))
    print()
    print(metrics_table(results, objects))
    if bop_scores is not None:
        from eval import bop_results

        print("\nBOP19 average recalls (pooled over all targets)\n")
        print(bop_results.format_scores(bop_scores))
    settings = {
        "weights": os.path.abspath(args.weights), "phi": phi, "input_size": input_size,
        "score_threshold": score_threshold, "dataset_type": args.dataset_type, "split": args.split,
        "num_images": num_images,
    }  # fmt: skip
    if args.output:
        payload = results_to_json(results, objects, settings)
        if bop_scores is not None:
            payload["bop19"] = bop_scores
        outputs.write_text(args.output, json.dumps(payload, indent=2), **_output_rule("output", args))
        print(f"\nmetrics written to {args.output}")
    if args.plot:
        with outputs.atomic_output(args.plot, **_output_rule("plot", args)) as staged:
            save_plot(results, objects, staged)
        print(f"accuracy curve written to {args.plot}")
    return results


if __name__ == "__main__":
    cli.run(main)
