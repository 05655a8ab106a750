"""Exports a trained EfficientPose prediction model for deployment, and checks the export.

Formats (``--format``; ``runtime.export``, one module each):

- ``saved_model``: a TensorFlow SavedModel with a ``serving_default`` signature; inputs ``image``
  (B, S, S, 3) float32 in [0, 255] and ``camera_parameters`` (B, 6), outputs ``boxes``,
  ``scores``, ``labels``, ``rotations`` and ``translations``. The batch size is free.
- ``tflite``: TFLite flatbuffer with the same signature (batch 1). NMS stays in the graph; the
  converter is allowed TensorFlow ops (``SELECT_TF_OPS``) for what TFLite lacks.
- ``onnx``: ONNX (opset 17, batch 1) through tf2onnx, with NMS in the graph (the frozen graph is
  converted: ``runtime.export.onnx`` says why).
- ``openvino``: OpenVINO IR (``.xml`` + ``.bin``, batch 1), converted from the SavedModel.

``--precision f32|bf16|int8`` (``runtime.export.common.FORMAT_PRECISIONS``): bf16 and int8 are
OpenVINO's. int8 is quantised by NNCF on ``--calibration-size`` images of the dataset subcommand's
training split (``runtime.export.quantize``).

After exporting, the file is loaded back through ``runtime.loading.load_predictor`` and compared
with the Keras model on the same inputs (``--no-verify`` skips it): the same kept detections
(labels and count), and boxes, scores, rotations and translations within ``PARITY_RTOL`` relative
error. At bf16 and int8 the detections must agree and the drift is reported
(``runtime.detections``).

Example:
    python export.py --weights snapshots/phi_0_occlusion_best.keras --format onnx --output model.onnx
"""
import os
import sys
import time

from core import cli, outputs

cli.quiet_logs()

import generators
from runtime.export.common import (
    DEFAULT_CALIBRATION_SIZE,
    DEFAULT_VALIDATION_SIZE,
    EXPORT_SCORE_THRESHOLD,
    FORMATS,
    PRECISIONS,
    arguments_problem,
    default_output,
    graph_score_threshold,
    is_previous_export,
    resolve_output,
)
from runtime.predictors import ModelLoadError
from weights.formats import check_model_file

WEIGHTS_HELP = ("the Keras model to export: a .keras model, a .weights.h5 (φ and classes from the training_info.json "
                "beside it, or --phi and --num-classes) or the original EfficientPose's .h5")  # fmt: skip
SCORE_THRESHOLD_HELP = ("the lowest score threshold the export can serve: the threshold of its NMS, in [0, 1] (default: "
                        f"{EXPORT_SCORE_THRESHOLD}, or the model's when lower). Evaluate and inference apply their own "
                        "--score-threshold, the training run's unless given, on top of it, as on Keras")  # fmt: skip
# The model's settings where neither the command line nor training_info.json gives them: the file's own.
MODEL_SETTINGS = {"phi": None, "num_classes": None, "input_size": None, "threads": None}


def _parse_args(argv):
    parser = cli.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    cli.add_model_options(parser, WEIGHTS_HELP, score_threshold_help=SCORE_THRESHOLD_HELP,
                          threads_help="CPU threads for the parity check (default: all cores)")  # fmt: skip
    parser.add_argument("--format", required=True, choices=FORMATS, dest="export_format",
                        help="saved_model: a TensorFlow SavedModel folder (free batch); tflite, onnx, openvino: one "
                             "batch-1 file (OpenVINO: .xml with its .bin), NMS in the graph")
    parser.add_argument("--output",
                        help="file or folder to write; an existing folder receives the file inside it for the "
                             "file formats (default: beside the weights)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing --output that is not a previous export of this format "
                             "(without it such an output is refused and left untouched)")
    parser.add_argument("--no-verify", action="store_true", help="skip the parity check against Keras")
    parser.add_argument("--verify-image", help="image for the parity check, e.g. one of your test images (default: reproducible smooth noise)")
    parser.add_argument("--precision", choices=PRECISIONS, default="f32",
                        help="f32 (default, every format); openvino only: bf16 (f32 weights, bf16 recorded as the "
                             "inference precision) or int8 (NNCF post-training quantisation on a dataset "
                             "subcommand's training images; the README's int8 section says what stays in float)")
    parser.add_argument("--calibration-size", type=cli.positive_int, default=DEFAULT_CALIBRATION_SIZE,
                        help="int8: calibration images, spread evenly over the training split (default: "
                             f"{DEFAULT_CALIBRATION_SIZE}, or all when fewer)")
    parser.add_argument("--max-accuracy-drop", type=cli.non_negative_float, metavar="POINTS",
                        help="int8: NNCF's accuracy-aware quantisation; quantisers go back to float, those that "
                             "change the outputs most first, until the ADD(-S) of --validation-size training images "
                             "is at most POINTS below f32's (e.g. 2). Default: plain quantisation with the README's "
                             "float scopes")
    parser.add_argument("--validation-size", type=cli.positive_int, default=DEFAULT_VALIDATION_SIZE,
                        help="--max-accuracy-drop: training images, spread evenly, that score each candidate "
                             "(default: %(default)s)")
    # Only int8 reads a dataset (its calibration images), so the subcommand is optional here.
    generators.add_dataset_subparsers(parser).required = False
    return parser.parse_args(argv)


def _check_weights(args):
    """``--weights`` is a complete Keras model file, and its training_info.json is valid: checked before TensorFlow.

    Returns:
        dict: φ, class count, input size and threads (``core.cli.resolve_settings``).
    """
    cli.check_keras_weights(args.weights, "export.py", "; export from the Keras weights it was made from, or use "
                            "this file as it is (evaluate.py and inference.py read it)")  # fmt: skip
    check_model_file(args.weights)  # complete, and what its name says
    # The export's --score-threshold is its own NMS threshold, not the run's: not read from training_info.json.
    settings, _ = cli.resolve_settings(args, cli.model_config(args.weights), MODEL_SETTINGS, verbose=args.verbose)
    return settings


def _checked_output(args):
    """The export's path, refused before any work when it would replace something that is not ours."""
    output = resolve_output(args.output or default_output(args.weights, args.export_format), args.export_format,
                            args.weights)  # fmt: skip
    try:
        outputs.check_output(output, lambda path: is_previous_export(path, args.export_format), args.overwrite)
    except outputs.OutputError as error:
        raise SystemExit(str(error)) from error
    if args.verify_image is not None and not os.path.isfile(args.verify_image):
        raise SystemExit(f"--verify-image {args.verify_image}: no such file")
    return output


def _verify_image(path, input_size):
    """The preprocessed ``--verify-image``, or None for the default noise image."""
    if path is None:
        return None
    import cv2

    from core.preprocessing import preprocess_image

    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise SystemExit(f"--verify-image {path}: unreadable image")
    return preprocess_image(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), input_size)[0]


def _quantisation_inputs(args, input_size):
    """int8's calibration inputs and accuracy control (None where not asked for)."""
    if args.precision != "int8":
        return None, None
    from runtime.export import quantize

    calibration = quantize.calibration_from_arguments(args, input_size)
    accuracy_control = (quantize.accuracy_control_from_arguments(args, input_size)
                        if args.max_accuracy_drop is not None else None)  # fmt: skip
    return calibration, accuracy_control


def _report_check(report, precision):
    """Prints the parity check's outcome; returns the exit code."""
    if report["detections"] == 0:
        print("export check could not compare: Keras and the export both find 0 detections on the check image "
              "at this score threshold; pass --verify-image with an object in view", file=sys.stderr)  # fmt: skip
        return 0
    errors = ", ".join(f"{name} {value:.2g}" for name, value in report["max_relative_error"].items())
    bound = "" if precision == "f32" else f" (the {precision} drift, not bounded)"
    print(f"export check passed: {report['detections']} kept detections match Keras; max relative error{bound} "
          f"{errors}")
    return 0


def main(argv=None):
    """Command-line entry point; returns 0 on success (parity included unless ``--no-verify``)."""
    args = _parse_args(argv)
    problem = arguments_problem(args.export_format, args.precision, args.dataset_type, args.calibration_size,
                                args.max_accuracy_drop, args.validation_size)  # fmt: skip
    if problem:
        raise SystemExit(problem)
    # Output, inputs and model file are checked before the model is built: a refusal costs no time.
    output = _checked_output(args)
    cli.check_dataset_root(args)
    settings = _check_weights(args)
    from runtime.export.common import ExportError
    from runtime.export.dispatch import export
    from runtime.export.verify import verify
    from runtime.keras_predictors import get_score_threshold, set_score_threshold
    from runtime.loading import export_training_info, load_keras_model

    try:
        prediction_model = load_keras_model(args.weights, settings["phi"], settings["num_classes"],
                                            settings["input_size"], args.score_threshold)  # fmt: skip
    except (ModelLoadError, FileNotFoundError) as error:
        raise SystemExit(f"--weights: {error}") from error
    run_threshold = get_score_threshold(prediction_model)
    graph_threshold = graph_score_threshold(run_threshold, args.score_threshold)
    set_score_threshold(prediction_model, graph_threshold)
    size = int(prediction_model.inputs[0].shape[1])
    verify_image, verify_camera = _verify_image(args.verify_image, size), None
    calibration, accuracy_control = _quantisation_inputs(args, size)
    if calibration and verify_image is None:  # a real image with objects in view beats noise
        verify_image, verify_camera = calibration[0]["image"][0], calibration[0]["camera_parameters"][0]
    start = time.perf_counter()
    export(prediction_model, args.export_format, output, overwrite=args.overwrite, precision=args.precision,
           calibration=calibration, accuracy_control=accuracy_control)
    print(f"exported {args.export_format} ({args.precision}) to {output} in {time.perf_counter() - start:.1f} s")
    # The copy keeps the run's threshold as the default the predictors apply (never below the graph's).
    copied = export_training_info(args.weights, output, size, precision=args.precision,
                                  score_threshold=max(run_threshold, graph_threshold))  # fmt: skip
    if copied:
        print(f"wrote the model's metadata to {copied}")
    if args.no_verify:
        return 0
    try:
        report = verify(prediction_model, output, args.export_format, settings["threads"], image=verify_image,
                        precision=args.precision, camera=verify_camera)
    except ExportError as error:
        print(f"export check FAILED: {error}", file=sys.stderr)
        return 1
    return _report_check(report, args.precision)


if __name__ == "__main__":
    cli.run(main)
