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
eval/bop/scoring.py.

``--phi``, ``--input-size`` and ``--score-threshold`` default to the ``training_info.json`` that
train.py writes beside its checkpoints, when there is one, and otherwise to φ=0 at its table size
(``core.cli.resolve_settings``; ``--verbose`` prints where each came from). Every option is checked
before TensorFlow loads. The test split is evaluated without augmentation.

Output: the per-object ADD(-S) row in the layout of the paper's Table 2 (Linemod) and Table 3
(Occlusion), objects as columns and symmetric objects marked ``*``, then one row per object with
every metric (ADD, ADD-S, 2D projection, 5 cm 5°, box AP, translation and rotation errors, mean point
distances, detections). ``--output`` writes all of it, plus the per-instance distances, as JSON;
``--plot`` saves the ADD(-S) accuracy against the threshold (fraction of the diameter) as a PNG
(eval/report.py).
"""
import argparse
import json
import os
import sys
import warnings

import generators
from core import cli, outputs, run_config

cli.quiet_logs()

from eval.bop import results_io, scoring, split
from weights.formats import check_model_file

# Deferred: they import TensorFlow (the evaluator runs the model), which --help must not wait for.
evaluator = cli.lazy_import("eval.evaluator")
report = cli.lazy_import("eval.report")
runtime = cli.lazy_import("runtime")


def build_parser():
    """The argument parser (dataset subcommands from ``generators``)."""
    parser = cli.ArgumentParser(description="Evaluate an EfficientPose model and print the metrics table.")

    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing --output / --plot that this command did not write (otherwise "
                             "such a file is refused before the evaluation starts)")
    cli.add_model_options(parser, f"{cli.WEIGHTS_HELP}; required unless --score-bop-results is given",
                          include=("weights", "phi", "input_size", "score_threshold", "threads"), required_weights=False)
    parser.add_argument("--bop-results", metavar="OUT", default=None,
                        help="bop dataset: write the BOP19 results CSV here (a folder gets "
                             "efficientpose_DATASET-SPLIT.csv); only target images are predicted when "
                             "test_targets_bop19.json or --targets is there, time is per image from the loaded "
                             "image to the final poses")
    parser.add_argument("--score-bop-results", metavar="CSV", default=None,
                        help="score this BOP19 results file (scene_id,im_id,obj_id,score,R,t,time) against the "
                             "bop dataset's --test-split instead of evaluating a model; --output writes the JSON "
                             "(keys AR_MSSD, AR_MSPD, AR_VSD (null without depth/), AR, per_object)")
    parser.add_argument("--split", choices=("test", "train"), default="test", help="split to evaluate (default: test)")
    parser.add_argument("--output", default=None, help="write every number to this JSON file")
    parser.add_argument("--plot", default=None,
                        help="save the ADD(-S) accuracy-vs-threshold curve to this PNG (.png is added when the name "
                             "lacks it)")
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


# The settings of a model, when neither the command line nor its training_info.json gives them.
# A score threshold of None is the model's own: 0.5 for Keras weights, an export's NMS threshold.
SETTING_DEFAULTS = {"phi": 0, "input_size": lambda decided: run_config.resolve_input_size(decided["phi"]),
                    "score_threshold": None, "threads": None}  # fmt: skip
# What a model run takes, and --score-bop-results (which runs no model) does not.
MODEL_RUN_OPTIONS = ("weights", "phi", "input_size", "score_threshold", "threads", "bop_results", "plot",
                     "validation_image_save_path")  # fmt: skip


def load_prediction_model(weights, config, num_classes, settings):
    """The model as a ``runtime.Predictor``: Keras weights (loaded strictly; the original's ``.h5``
    converted in memory) or any export (SavedModel, ONNX, OpenVINO, TFLite) with the
    ``training_info.json`` beside it. A model that does not fit the dataset stops with what differs."""
    input_size = settings["input_size"]
    try:
        predictor = runtime.load_predictor(weights, phi=settings["phi"], num_classes=num_classes, input_size=input_size,
                                           score_threshold=settings["score_threshold"], threads=settings["threads"])
    except (runtime.ModelLoadError, FileNotFoundError, ValueError) as error:
        raise SystemExit(f"--weights: {error}") from error
    if predictor.input_size != input_size:
        raise SystemExit(f"--weights {weights}: the model's input is {predictor.input_size}, the data is prepared "
                         f"for {input_size} (--input-size or its training_info.json)")  # fmt: skip
    recorded = config.num_classes if config else None
    if predictor.backend != "keras" and recorded is not None and recorded != num_classes:
        raise SystemExit(f"--weights {weights}: its training_info.json says {recorded} classes, the dataset has "
                         f"{num_classes} objects")  # fmt: skip
    return predictor


# --------------------------------------------------------------------------- BOP19


def score_bop_results(args):
    """``--score-bop-results``: prints the BOP19 table; writes ``--output`` JSON; returns the scores."""
    if args.dataset_type != "bop":
        raise SystemExit(f"--score-bop-results needs the bop dataset subcommand, got {args.dataset_type}")
    try:
        bop_split = split.BopSplit(args.bop_path, args.test_split)
        targets = bop_split.targets(args.targets)
        with warnings.catch_warnings(record=True) as caught:  # printed as one line each, below
            warnings.simplefilter("always")
            estimates = results_io.read_results(args.score_bop_results, bop_split)
        for warning in caught:
            print(f"warning: {warning.message}", file=sys.stderr)
        scores = scoring.score_results(bop_split, estimates, targets)
    except split.BopResultsError as error:
        raise SystemExit(str(error)) from error
    vsd_note = "" if scores["AR_VSD"] is not None else " (no depth/: no VSD)"
    print(f"\nBOP19 scores of {args.score_bop_results} on {bop_split.split_dir}: {scores['num_estimates']} estimates, "
          f"{scores['num_targets']} targets{vsd_note}\n")
    print(scoring.format_scores(scores))
    if args.output:
        outputs.write_text(args.output, json.dumps(scores, indent=2), **_output_rule("scores", args))
        print(f"\nscores written to {args.output}")
    return scores


def _bop_results_path(out, reader):
    if os.path.isdir(out) or out.endswith(os.sep):
        os.makedirs(out, exist_ok=True)
        dataset = os.path.basename(os.path.normpath(reader.root))
        return os.path.join(out, results_io.results_filename("efficientpose", dataset, reader.split))
    return out


def evaluate_bop(args, prediction_model, reader, input_size, objects):
    """ADD(-S) and the BOP19 average recalls of a model on a BOP split; writes ``--bop-results``.

    Returns:
        tuple: (results of :func:`eval.evaluator.evaluate_predictions`, BOP19 scores, images predicted).
    """
    try:
        bop_split = split.BopSplit(reader.root, reader.split)
        known = {int(i) for i in reader.object_ids}
        targets = {key: {obj: n for obj, n in wanted.items() if obj in known}
                   for key, wanted in bop_split.targets(getattr(args, "targets", None)).items()}  # fmt: skip
        keys = [results_io.image_key(reader.image_path(index)) for index in range(reader.size())]
    except split.BopResultsError as error:
        raise SystemExit(str(error)) from error
    indices = list(range(reader.size()))
    if args.bop_results:  # BOP19: only the target images are predicted
        indices = [index for index in indices if targets.get(keys[index])]
    # The evaluator's own image saver (cuboids of ground truth and prediction), when asked for.
    on_image = evaluator._image_saver(reader, args.validation_image_save_path) if args.validation_image_save_path else None
    if on_image is not None:
        os.makedirs(args.validation_image_save_path, exist_ok=True)
    # Timed per image from the loaded image to the final poses, the graph tracing left out (BOP19).
    predictions, ground_truths, times = evaluator.predict_reader(
        prediction_model, reader, input_size, reader.translation_scale, progress=not args.no_progress,
        on_image=on_image, indices=indices, warm_up=True,
    )  # fmt: skip
    results = evaluator.evaluate_predictions(predictions, ground_truths, objects)
    estimates = results_io.estimates_from_predictions(
        [keys[index] for index in indices], [dict(p, rotations=p["rotation_matrices"]) for p in predictions],
        times, reader.label_to_object_id, targets,
    )  # fmt: skip
    if args.bop_results:
        path = _bop_results_path(args.bop_results, reader)
        results_io.write_results(path, estimates)
        print(f"BOP19 results of {len(indices)} images written to {path}")
    scores = scoring.score_results(bop_split, estimates, {key: targets[key] for key in targets if targets[key]})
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
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.plot:  # the path checked, written and reported: matplotlib adds .png to a name without it
        args.plot = outputs.final_path(args.plot, ".png")
    if args.score_bop_results:
        unused = [f"--{name.replace('_', '-')}" for name in MODEL_RUN_OPTIONS if getattr(args, name) is not None]
        if unused:
            parser.error(f"--score-bop-results scores a results file and runs no model: {', '.join(unused)} "
                         f"would be ignored; leave {'it' if len(unused) == 1 else 'them'} out, or leave out "
                         "--score-bop-results to evaluate the model")  # fmt: skip
        check_outputs(args)
        return score_bop_results(args)
    if args.weights is None:
        parser.error("--weights is required (unless --score-bop-results is given)")
    if args.bop_results and args.dataset_type != "bop":
        parser.error(f"--bop-results needs the bop dataset subcommand, got {args.dataset_type}")
    # The cheap checks, before TensorFlow loads: the outputs, the data, the model file and its training_info.json.
    check_outputs(args)
    cli.check_dataset_root(args)
    cli.check_exists(args.weights)
    check_model_file(args.weights)
    config = cli.model_config(args.weights)
    # φ, input size, score threshold and threads: the command line, else training_info.json, else the defaults.
    settings, _ = cli.resolve_settings(args, config, SETTING_DEFAULTS, verbose=args.verbose)
    phi, input_size = settings["phi"], settings["input_size"]
    reader = generators.create_generator(
        args, train=args.split == "train", phi=phi, input_size=input_size,
        six_dof_augmentation=False, color_augmentation=False, shuffle=False,
    )  # fmt: skip
    prediction_model = load_prediction_model(args.weights, config, reader.num_classes(), settings)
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
    print(report.paper_table(results, objects))
    print()
    print(report.metrics_table(results, objects))
    if bop_scores is not None:
        print("\nBOP19 average recalls (pooled over all targets)\n")
        print(scoring.format_scores(bop_scores))
    settings = {
        "weights": os.path.abspath(args.weights), "phi": phi, "input_size": input_size,
        "score_threshold": score_threshold, "dataset_type": args.dataset_type, "split": args.split,
        "num_images": num_images,
    }  # fmt: skip
    if args.output:
        payload = report.results_to_json(results, objects, settings)
        if bop_scores is not None:
            payload["bop19"] = bop_scores
        outputs.write_text(args.output, json.dumps(payload, indent=2), **_output_rule("output", args))
        print(f"\nmetrics written to {args.output}")
    if args.plot:
        with outputs.atomic_output(args.plot, **_output_rule("plot", args)) as staged:
            report.save_plot(results, objects, staged)
        print(f"accuracy curve written to {args.plot}")
    return results


if __name__ == "__main__":
    cli.run(main)
