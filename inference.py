"""Runs EfficientPose on an image folder, a video file or a camera, and writes what it sees.

Usage::

    python inference.py --weights W --input DIR|VIDEO|CAMERA_INDEX \\
        [--camera fx,fy,cx,cy | --camera-file info.yml|scene_camera.json|camera.json] --output DIR

``--weights`` takes any model ``runtime.load_predictor`` reads: a ``.keras`` model, a
``.weights.h5`` (φ and the class count from the ``training_info.json`` beside it, or ``--phi``
and ``--num-classes``), a SavedModel directory, an ``.onnx`` file (ONNX Runtime) or an OpenVINO
``.xml``. Exported models run without Keras; ONNX and OpenVINO without TensorFlow in the loop.

Intrinsics come from ``--camera`` (one camera for everything) or ``--camera-file``: a Linemod
``info.yml`` or a BOP ``scene_camera.json`` (one ``cam_K`` per image id, matched by the number in
the image's file name; for a video, by the frame index), or a BOP ``camera.json`` (one camera).
A missing camera stops the run before it starts (``runtime/cameras.py``).

Class names, object ids, symmetry and the model boxes (for the cuboids) come from the
``training_info.json`` the training run wrote, or from ``--models-info`` (Linemod
``models_info.yml`` or BOP ``models_info.json``; class k is the k-th object id in ascending order;
``runtime/catalog.py``).

Outputs in ``--output``:

- ``annotated/``: each image with every detection's projected 3D cuboid, its model axes, and
  class name and score, one colour per class (a video input gives ``<name>_annotated.mp4``;
  ``core/drawing.py``, ``runtime/video.py``);
- ``detections.jsonl``: one JSON record per image (``runtime/records.py``);
- a tqdm progress bar while it runs and an FPS summary at the end. An unreadable image is
  reported, skipped, and counted in the summary.

The prediction itself is ``runtime.prediction``'s loop, the one benchmark.py and evaluate.py time.
"""
import argparse
import importlib
import json
import os
import sys

from core import cli, outputs

cli.quiet_logs()

from tqdm import tqdm

from core.geometry import DEFAULT_TRANSLATION_SCALE

JSONL_NAME = "detections.jsonl"
ANNOTATED_DIR = "annotated"
# Moved to runtime/ (issue 21), where benchmark.py and the tests are to import them from; served
# here until every caller has moved. Deferred: runtime imports TensorFlow, which --help must not wait for.
_MOVED = {"prepare_inputs": "runtime.prediction", "timed_prediction": "runtime.prediction"}


def __getattr__(name):
    if name in _MOVED:
        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def run(predictor, stream, cameras, catalog, output_dir, translation_scale, score_threshold=None, progress=True):
    """Predicts, records and draws every frame of an input.

    Args:
        predictor (runtime.Predictor): the model.
        stream (runtime.video.InputStream): the frames and the sink of the annotated images.
        cameras (runtime.cameras.CameraSource): intrinsics.
        catalog (runtime.catalog.ObjectCatalog): class metadata.
        output_dir (str): where ``detections.jsonl`` goes.
        translation_scale (float): dataset units per network depth unit.
        score_threshold (float | None): extra threshold on the kept detections.
        progress (bool): show the tqdm bar.

    Returns:
        dict: the summary (images, skipped, detections, timings, FPS, output paths).
    """
    from core.drawing import annotate
    from runtime import prediction, records

    jsonl_path = os.path.join(output_dir, JSONL_NAME)
    timings, skipped, num_detections = prediction.StageTimes(), [], 0

    def readable(frames):
        for name, image_id, image_rgb, frame_index in frames:
            if image_rgb is None:
                tqdm.write(f"skipped unreadable image: {name}", file=sys.stderr)
                skipped.append(name)
                continue
            yield prediction.Frame(image_rgb, cameras.camera_for(image_id, name), (name, frame_index))

    frames = readable(tqdm(stream.frames, total=stream.expected, unit="img", disable=not progress))
    with open(jsonl_path, "w", encoding="utf-8") as jsonl:
        for frame, detections, seconds in prediction.predict_frames(predictor, frames, translation_scale,
                                                                    score_threshold):  # fmt: skip
            timings.add(*seconds)
            name, frame_index = frame.tag
            record = records.detection_record(name, detections, catalog, frame.camera_matrix, frame_index,
                                              frame.image.shape[:2])  # fmt: skip
            num_detections += record["num_detections"]
            jsonl.write(json.dumps(record) + "\n")
            stream.sink.write(annotate(frame.image.copy(), record, catalog), name)
    summary = timings.summary()
    summary.update({
        "skipped": len(skipped), "skipped_images": skipped, "detections": num_detections,
        "jsonl": jsonl_path, "annotated": stream.sink.path,
    })  # fmt: skip
    return summary


def print_summary(summary, backend):
    """The FPS summary at the end of a run."""
    print(f"processed {summary['images']} image(s) with {backend}: {summary['detections']} detection(s)")
    if summary["images"]:
        medians = summary["median_ms"]
        print(
            f"median per image: preprocess {medians['preprocess']:.1f} ms, network {medians['network']:.1f} ms, "
            f"total {medians['total']:.1f} ms; {summary['fps']:.1f} FPS overall, "
            f"{summary['network_fps']:.1f} FPS network only"
        )
    if summary["skipped"]:
        print(f"skipped {summary['skipped']} unreadable image(s): {', '.join(summary['skipped_images'])}")
    print(f"detections: {summary['jsonl']}\nannotated: {summary['annotated']}")


def build_parser():
    parser = cli.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="See the module docstring (python -c 'import inference; help(inference)').")
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    cli.add_model_options(parser)
    parser.add_argument("--input", required=True, help="image folder, image, video file or camera index")
    camera = parser.add_mutually_exclusive_group()
    camera.add_argument("--camera", help="intrinsics fx,fy,cx,cy of the (original) images (a value that starts "
                                         "with '-' is written --camera=-286,...)")
    camera.add_argument("--camera-file", help="Linemod info.yml, BOP scene_camera.json or BOP camera.json")
    parser.add_argument("--models-info", help="models_info.yml/json: object ids, model boxes (default: training_info.json)")
    parser.add_argument("--output", default="inference_output",
                        help="output folder (default: %(default)s); an existing one that a previous run did not write "
                             "is refused")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing --output folder whatever it holds")
    parser.add_argument("--translation-scale", type=cli.positive_float,
                        help=f"dataset units per network depth unit, > 0 (default: training_info.json, else "
                             f"{DEFAULT_TRANSLATION_SCALE:g})")  # fmt: skip
    parser.add_argument("--openvino-precision", choices=("f32", "bf16"), default=None,
                        help="inference precision of an OpenVINO .xml model (default: the one export.py recorded in "
                             "it, f32 unless exported with --precision bf16): f32 matches Keras within 1e-3; bf16 is "
                             "faster on CPUs with AVX512-BF16/AMX, outside that parity")
    parser.add_argument("--max-frames", type=cli.positive_int, help="stop a video or camera after this many frames")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    return parser


# Settings the loader decides where neither the command line nor training_info.json does (None).
SETTING_DEFAULTS = {"phi": None, "num_classes": None, "input_size": None, "score_threshold": None, "threads": None,
                    "translation_scale": DEFAULT_TRANSLATION_SCALE}  # fmt: skip


def is_previous_output(path):
    """A folder this command wrote: its detections file, and nothing but annotated images and videos."""
    from runtime.video import IMAGE_EXTENSIONS

    if not os.path.isdir(path) or not os.path.isfile(os.path.join(path, JSONL_NAME)):
        return False
    allowed = (JSONL_NAME, *IMAGE_EXTENSIONS, ".mp4")
    return all(name == ANNOTATED_DIR or name.lower().endswith(allowed) for name in os.listdir(path))


def _setup(args):
    """The input, its cameras, the model file, its run configuration and catalog, checked before
    TensorFlow loads (a video or camera is opened and gives a frame)."""
    from runtime import cameras, catalog, video
    from weights.formats import check_model_file

    outputs.check_output(args.output, is_previous_output, args.overwrite)
    kind, source = video.resolve_source(args.input)
    if args.max_frames is not None and kind == "images":
        raise cameras.InferenceSetupError(f"--max-frames is for a video or camera; --input {args.input} is images")
    camera_source = cameras.camera_source(args.camera, args.camera_file)
    cameras.check_cameras(kind, source if kind == "images" else None, camera_source)
    video.check_source(kind, source)
    cli.check_exists(args.weights)
    model_kind = check_model_file(args.weights)
    if args.openvino_precision and model_kind != "openvino":
        raise cameras.InferenceSetupError(f"--openvino-precision is for an OpenVINO .xml model; --weights "
                                          f"{args.weights} is not one")  # fmt: skip
    config = cli.model_config(args.weights)
    return kind, source, camera_source, config, catalog.catalog_for(config, args.models_info)


def main(argv=None):
    """Command-line entry point.

    Returns:
        int: 0 when the run completed (skipped unreadable images included).

    Raises:
        SystemExit: setup errors (missing camera, unusable model, input or metadata), with a message.
    """
    args = build_parser().parse_args(argv)
    from runtime.cameras import InferenceSetupError
    from runtime.video import InputStream

    try:
        kind, source, cameras, config, catalog = _setup(args)
    except (InferenceSetupError, FileNotFoundError, ValueError) as error:
        raise SystemExit(f"inference.py: {error}") from error
    settings, _ = cli.resolve_settings(args, config, SETTING_DEFAULTS, verbose=args.verbose)
    threshold = settings["score_threshold"]
    from runtime.loading import load_predictor  # TensorFlow, after every cheap check
    from runtime.predictors import ModelLoadError

    try:
        predictor = load_predictor(args.weights, threads=settings["threads"], phi=settings["phi"],
                                   num_classes=settings["num_classes"], input_size=settings["input_size"],
                                   score_threshold=threshold, openvino_precision=args.openvino_precision)
    except (ModelLoadError, FileNotFoundError) as error:
        raise SystemExit(f"inference.py: --weights: {error}") from error
    # Written beside the target and moved into place when complete: a failed run keeps the old output.
    with outputs.atomic_output(args.output, is_previous_output, args.overwrite) as output_dir:
        os.makedirs(output_dir)
        try:
            with InputStream(kind, source, output_dir, ANNOTATED_DIR, args.max_frames) as stream:
                summary = run(predictor, stream, cameras, catalog, output_dir, float(settings["translation_scale"]),
                              threshold, progress=not args.no_progress)  # fmt: skip
        except InferenceSetupError as error:
            raise SystemExit(f"inference.py: {error}") from error
    # The summary names the files where they are now, not where they were written.
    summary = {**summary, **{key: os.path.join(args.output, os.path.relpath(summary[key], output_dir))
                             for key in ("jsonl", "annotated")}}  # fmt: skip
    print_summary(summary, predictor.backend)
    return 0


if __name__ == "__main__":
    cli.run(main)
