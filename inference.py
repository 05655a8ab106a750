"""Runs EfficientPose on an image folder, a video file or a camera, and writes what it sees.

(Over 600 lines on purpose: input sources, camera files, the object catalog, drawing and the
JSON-lines and video sinks are this command's own; the shared stages it calls live in
``generators/``, ``runtime.py`` and ``visualization.py``.)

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
A missing camera stops the run before it starts.

Class names, object ids, symmetry and the model boxes (for the cuboids) come from the
``training_info.json`` the training run wrote, or from ``--models-info`` (Linemod
``models_info.yml`` or BOP ``models_info.json``; class k is the k-th object id in ascending order).

Outputs in ``--output``:

- ``annotated/``: each image with every detection's projected 3D cuboid, its model axes, and
  class name and score, one colour per class (a video input gives ``<name>_annotated.mp4``);
- ``detections.jsonl``: one JSON record per image (see :func:`detection_record`);
- a tqdm progress bar while it runs and an FPS summary at the end. An unreadable image is
  reported, skipped, and counted in the summary.
"""
import argparse
import json
import os
import re
import sys
import time

import cv2

import cli
import outputs
import run_config

cli.quiet_logs()

import numpy as np
from tqdm import tqdm

import geometry
import runtime
import visualization
from geometry import DEFAULT_TRANSLATION_SCALE

# Deferred: generators.common imports Keras (its PyDataset), which --help must not wait for.
common = cli.lazy_import("generators.common")
from generators.object_models import load_models_info

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".mpg", ".mpeg", ".m4v")
JSONL_NAME = "detections.jsonl"
ANNOTATED_DIR = "annotated"
VIDEO_CODEC = "mp4v"
DEFAULT_VIDEO_FPS = 30.0
# Model axes are drawn this fraction of the object's diameter long.
AXES_FRACTION_OF_DIAMETER = 0.5
# Projections beyond this many pixels (an untrained network's nonsense poses) overflow OpenCV's
# integer drawing; such a pose is reported in the JSON but not drawn.
MAX_DRAWN_COORDINATE = 1e5


class InferenceSetupError(ValueError):
    """The run cannot start: a missing camera, an unusable input or metadata file."""


# --------------------------------------------------------------------------------------------
# Camera intrinsics
# --------------------------------------------------------------------------------------------


def parse_camera_argument(text):
    """The camera matrix from ``--camera fx,fy,cx,cy``.

    Args:
        text (str): four comma-separated numbers.

    Returns:
        np.ndarray: (3, 3) float64.
    """
    try:
        fx, fy, cx, cy = (float(value) for value in text.split(","))
    except ValueError:
        raise InferenceSetupError(f"--camera: expected fx,fy,cx,cy (four numbers), got {text!r}") from None
    if fx <= 0 or fy <= 0:
        raise InferenceSetupError(f"--camera: focal lengths must be positive, got fx={fx}, fy={fy}")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def image_id_from_name(path):
    """The image id in a file name: the last run of digits of its stem (``000770.png`` -> 770)."""
    digits = re.findall(r"\d+", os.path.splitext(os.path.basename(path))[0])
    return int(digits[-1]) if digits else None


class CameraSource:
    """Intrinsics per image: one camera for all, or one per image id.

    Args:
        single (np.ndarray | None): (3, 3) camera for every image.
        per_image (dict[int, np.ndarray] | None): camera per image id.
        source (str): where they come from, for messages.
    """

    def __init__(self, single=None, per_image=None, source="--camera"):
        self.single = single
        self.per_image = per_image or {}
        self.source = source

    def camera_for(self, image_id, name):
        """The camera matrix of one image.

        Args:
            image_id (int | None): id from the file name (or the frame index).
            name (str): the image, for the message.

        Returns:
            np.ndarray: (3, 3).

        Raises:
            InferenceSetupError: the source has no camera for this image.
        """
        if self.single is not None:
            return self.single
        if image_id is None:
            raise InferenceSetupError(f"{name}: no image id in the file name to look up in {self.source}")
        if image_id not in self.per_image:
            raise InferenceSetupError(f"{self.source}: no 'cam_K' for image id {image_id} ({name})")
        return self.per_image[image_id]


def load_camera_file(path):
    """Reads a Linemod ``info.yml``, a BOP ``scene_camera.json`` or a BOP ``camera.json``.

    Args:
        path (str): the file.

    Returns:
        CameraSource: per image id (info.yml, scene_camera.json) or a single camera (camera.json).
    """
    from generators.files import parse_camera_matrix, read_json, read_yaml

    if not os.path.isfile(path):
        raise InferenceSetupError(f"--camera-file not found: {path}")
    content = read_json(path) if path.lower().endswith(".json") else read_yaml(path)
    if not isinstance(content, dict) or not content:
        raise InferenceSetupError(f"{path}: expected a mapping (image id -> cam_K, or fx/fy/cx/cy)")
    if {"fx", "fy", "cx", "cy"} <= set(content):
        values = [content["fx"], 0.0, content["cx"], 0.0, content["fy"], content["cy"], 0.0, 0.0, 1.0]
        return CameraSource(single=parse_camera_matrix(values, path, "camera"), source=path)
    per_image = {}
    for key, entry in content.items():
        try:
            image_id = int(key)
        except (TypeError, ValueError):
            raise InferenceSetupError(f"{path}: image id {key!r} is not an integer") from None
        if not isinstance(entry, dict) or "cam_K" not in entry:
            raise InferenceSetupError(f"{path}: image {key}: missing field 'cam_K'")
        per_image[image_id] = parse_camera_matrix(entry["cam_K"], path, f"image {key}")
    return CameraSource(per_image=per_image, source=path)


def camera_source_from_args(args):
    """The camera from ``--camera`` or ``--camera-file``; neither is an error."""
    if args.camera:
        return CameraSource(single=parse_camera_argument(args.camera))
    if args.camera_file:
        return load_camera_file(args.camera_file)
    raise InferenceSetupError("no camera intrinsics: pass --camera fx,fy,cx,cy or --camera-file FILE")


# --------------------------------------------------------------------------------------------
# Objects: class names, ids, symmetry, model boxes
# --------------------------------------------------------------------------------------------


class ObjectCatalog:
    """What each class label stands for.

    Attributes:
        names (list[str]): class name per label.
        object_ids (list[int | None]): dataset object id per label.
        symmetric (list[bool]): symmetry flag per label.
        corners (list[np.ndarray | None]): (8, 3) model cuboid per label (dataset unit).
        diameters (list[float | None]): model diameter per label.
    """

    def __init__(self, names, object_ids, symmetric, corners, diameters):
        self.names = list(names)
        self.object_ids = list(object_ids)
        self.symmetric = list(symmetric)
        self.corners = list(corners)
        self.diameters = list(diameters)

    def __len__(self):
        return len(self.names)

    def name(self, label):
        return self.names[label] if 0 <= label < len(self.names) else f"class_{label}"

    @classmethod
    def from_models_info(cls, path, object_ids=None, names=None, symmetric=None):
        """From a models_info file; labels follow ``object_ids`` (default: ascending ids).

        Args:
            path (str): ``models_info.yml`` or ``models_info.json``.
            object_ids (list[int] | None): object id per label.
            names (list[str] | None): names per label (default: Linemod names, else ``obj_NN``).
            symmetric (list[bool] | None): flags per label (default: BOP symmetry fields).

        Returns:
            ObjectCatalog.
        """
        info = load_models_info(path)
        object_ids = sorted(info) if object_ids is None else [int(i) for i in object_ids]
        missing = [i for i in object_ids if i not in info]
        if missing:
            raise InferenceSetupError(f"{path}: no entry for object id(s) {missing}")
        entries = [info[i] for i in object_ids]
        if symmetric is None:
            symmetric = [bool(e.get("symmetries_discrete") or e.get("symmetries_continuous")) for e in entries]
        return cls(
            names if names is not None else [common.linemod_name(i) for i in object_ids],
            object_ids,
            symmetric,
            [geometry.cuboid_corners(e) for e in entries],
            [float(e["diameter"]) for e in entries],
        )

    @classmethod
    def from_run_config(cls, config, models_info_path=None):
        """From a model's :class:`run_config.RunConfig`; ``models_info_path`` overrides its path."""
        path = models_info_path or config.models_info_path
        names, object_ids, symmetric = config.class_names, config.object_ids, config.symmetric
        if path and os.path.isfile(path):
            return cls.from_models_info(path, object_ids, names, symmetric)
        if path:
            raise InferenceSetupError(
                f"{config.path or run_config.FILENAME}: models_info_path {path} does not exist; pass --models-info"
            )
        count = len(names or [])
        return cls(names or [], object_ids or [None] * count, symmetric or [False] * count,
                   [None] * count, config.diameters or [None] * count)


def catalog_from_args(args, config):
    """The catalog from ``--models-info`` and/or the model's run configuration (none: names only)."""
    if config is not None:
        return ObjectCatalog.from_run_config(config, args.models_info)
    if args.models_info:
        return ObjectCatalog.from_models_info(args.models_info)
    raise InferenceSetupError(
        "no object metadata: pass --models-info (models_info.yml/json) or keep the training run's "
        f"{run_config.FILENAME} beside the weights"
    )


# --------------------------------------------------------------------------------------------
# Per-image work
# --------------------------------------------------------------------------------------------


# The kept detections of one image of a prediction output (runtime's one detection filter).
valid_detections = runtime.kept_detections


def detection_record(image_name, detections, catalog, camera_matrix, frame_index=None, image_size=None):
    """One JSON-lines record: an image and everything detected in it.

    Keys: ``image`` (path or video frame name), ``frame`` (index, video only),
    ``camera_matrix`` (3x3), ``num_detections``, then one list entry per detection:
    ``boxes`` ([x1, y1, x2, y2] original-image pixels), ``scores``, ``labels`` (class index),
    ``class_names``, ``object_ids``, ``rotation_matrices`` (3x3, model -> camera),
    ``rotations`` (axis-angle, radians) and ``translations`` (dataset unit, e.g. mm).

    Args:
        image_name (str): the image path or frame name.
        detections (dict[str, np.ndarray]): from :func:`valid_detections`.
        catalog (ObjectCatalog): names and ids per label.
        camera_matrix (np.ndarray): (3, 3).
        frame_index (int | None): frame number of a video or camera.
        image_size (tuple[int, int] | None): (height, width) of the original image; boxes are
            clipped to it (the network clips them to its padded square input only).

    Returns:
        dict: JSON-serialisable.
    """
    labels = [int(label) for label in detections["labels"]]
    boxes = np.asarray(detections["boxes"], np.float64).reshape(-1, 4)
    if image_size is not None:
        height, width = image_size
        boxes = np.clip(boxes, 0.0, [width, height, width, height])
    rotations = np.asarray(detections.get("rotations", np.zeros((len(labels), 3))), np.float64)
    record = {"image": image_name}
    if frame_index is not None:
        record["frame"] = int(frame_index)
    record.update({
        "camera_matrix": np.asarray(camera_matrix, np.float64).tolist(),
        "num_detections": len(labels),
        "boxes": boxes.tolist(),
        "scores": [float(score) for score in detections["scores"]],
        "labels": labels,
        "class_names": [catalog.name(label) for label in labels],
        "object_ids": [catalog.object_ids[label] if 0 <= label < len(catalog) else None for label in labels],
        "rotation_matrices": np.asarray(detections["rotation_matrices"] if "rotation_matrices" in detections
                                        else geometry.axis_angle_to_matrix(rotations)).tolist() if labels else [],
        "rotations": rotations.tolist(),
        "translations": np.asarray(detections.get("translations", np.zeros((len(labels), 3))), np.float64).tolist(),
    })  # fmt: skip
    return record


def _drawable(corners_3d, rotation_matrix, translation, camera_matrix):
    if translation[2] <= 0 or not (np.all(np.isfinite(rotation_matrix)) and np.all(np.isfinite(translation))):
        return False
    projected = geometry.project_points(corners_3d, rotation_matrix, translation, camera_matrix)
    return bool(np.all(np.isfinite(projected)) and np.abs(projected).max() < MAX_DRAWN_COORDINATE)


def annotate(image_rgb, record, catalog):
    """Draws every detection of a record: cuboid and model axes, else the box; name and score.

    Args:
        image_rgb (np.ndarray): (H, W, 3) RGB uint8, drawn on in place.
        record (dict): from :func:`detection_record`.
        catalog (ObjectCatalog): cuboids and names per label.

    Returns:
        np.ndarray: ``image_rgb``.
    """
    camera_matrix = np.asarray(record["camera_matrix"])
    for index, label in enumerate(record["labels"]):
        color = visualization.label_color(label)
        text = f"{record['class_names'][index]} {record['scores'][index]:.2f}"
        corners = catalog.corners[label] if 0 <= label < len(catalog) else None
        rotation = np.asarray(record["rotation_matrices"][index])
        translation = np.asarray(record["translations"][index])
        if corners is not None and _drawable(corners, rotation, translation, camera_matrix):
            diameter = catalog.diameters[label] or float(np.ptp(corners, axis=0).max())
            visualization.draw_pose(image_rgb, rotation, translation, camera_matrix, corners, color, text,
                                    axes_length=AXES_FRACTION_OF_DIAMETER * diameter)
        else:
            visualization.draw_box(image_rgb, record["boxes"][index], color, text)
    return image_rgb


def prepare_inputs(image_rgb, camera_matrix, input_size, translation_scale):
    """Training's preprocessing: the network image and camera vector, batched.

    Returns:
        tuple[np.ndarray, np.ndarray]: (1, S, S, 3) float32 and (1, 6) float32.
    """
    image, image_scale = common.preprocess_image(image_rgb, input_size)
    camera = common.camera_parameters_vector(camera_matrix, image_scale, translation_scale)
    return image[None], camera[None]


def timed_prediction(predictor, images_rgb, camera_matrices, translation_scale, score_threshold=None):
    """Images in, poses out, with the time of each stage: the one timed path of inference and benchmark.

    Preprocessing is :func:`prepare_inputs` per image (batched when there are several), the network
    is one ``predictor.predict`` call, and the end-to-end time also covers decoding the kept
    detections (:func:`valid_detections` and the rotation matrices).

    Args:
        predictor (runtime.Predictor): the model.
        images_rgb (list[np.ndarray]): (H, W, 3) RGB uint8 images, already decoded.
        camera_matrices (list[np.ndarray]): (3, 3) per image.
        translation_scale (float): dataset units per network depth unit.
        score_threshold (float | None): extra threshold on the kept detections.

    Returns:
        tuple[list[dict[str, np.ndarray]], tuple[float, float, float]]: per image the detections of
        :func:`valid_detections` plus ``rotation_matrices`` (N, 3, 3) where the model has rotations;
        and (preprocessing, network, end to end) in seconds.
    """
    start = time.perf_counter()
    prepared = [prepare_inputs(image, camera_matrix, predictor.input_size, translation_scale)
                for image, camera_matrix in zip(images_rgb, camera_matrices)]
    if len(prepared) == 1:
        image, camera = prepared[0]
    else:
        image, camera = (np.concatenate(parts) for parts in zip(*prepared))
    preprocessed = time.perf_counter()
    outputs = predictor.predict(image, camera)
    predicted = time.perf_counter()
    detections = [valid_detections(outputs, index, score_threshold) for index in range(len(prepared))]
    for found in detections:
        if "rotations" in found:
            found["rotation_matrices"] = geometry.axis_angle_to_matrix(found["rotations"])
    finished = time.perf_counter()
    return detections, (preprocessed - start, predicted - preprocessed, finished - start)


# --------------------------------------------------------------------------------------------
# Sources and sinks
# --------------------------------------------------------------------------------------------


def resolve_source(text):
    """``("images", [paths])``, ``("video", path)`` or ``("camera", index)`` from ``--input``."""
    if os.path.isdir(text):
        paths = sorted(
            os.path.join(text, name) for name in os.listdir(text) if name.lower().endswith(IMAGE_EXTENSIONS)
        )
        if not paths:
            raise InferenceSetupError(f"--input {text}: no images ({', '.join(IMAGE_EXTENSIONS)}) in the folder")
        return "images", paths
    if os.path.isfile(text):
        if text.lower().endswith(VIDEO_EXTENSIONS):
            return "video", text
        if text.lower().endswith(IMAGE_EXTENSIONS):
            return "images", [text]
        raise InferenceSetupError(f"--input {text}: not an image folder, image or video ({', '.join(VIDEO_EXTENSIONS)})")
    if text.isdigit():
        return "camera", int(text)
    raise InferenceSetupError(f"--input {text}: no such folder or file, and not a camera index")


def check_cameras(kind, paths, cameras):
    """Fails before the run when any image of a folder has no camera."""
    if kind != "images":
        if cameras.single is None and not cameras.per_image:
            raise InferenceSetupError(f"{cameras.source}: no cameras")
        return
    missing = []
    for path in paths:
        try:
            cameras.camera_for(image_id_from_name(path), path)
        except InferenceSetupError as error:
            missing.append(str(error))
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise InferenceSetupError(f"missing camera: {missing[0]}{more}")


def image_frames(paths):
    """(name, image id, RGB image or None when unreadable, frame index None) per file."""
    for path in paths:
        bgr = cv2.imread(path, cv2.IMREAD_COLOR)
        rgb = None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        yield path, image_id_from_name(path), rgb, None


def capture_frames(capture, name, max_frames=None):
    """(frame name, frame index as image id, RGB frame, frame index) from an OpenCV capture."""
    index = 0
    while max_frames is None or index < max_frames:
        ok, bgr = capture.read()
        if not ok:
            return
        yield f"{name}#{index}", index, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), index
        index += 1


def open_capture(kind, source):
    """An opened cv2.VideoCapture, or a setup error naming the source."""
    capture = cv2.VideoCapture(source)
    if not capture.isOpened():
        raise InferenceSetupError(f"--input {source}: cannot open {'camera' if kind == 'camera' else 'video'}")
    return capture


class VideoSink:
    """Writes annotated frames to an mp4 (opened on the first frame, when its size is known)."""

    def __init__(self, path, fps):
        self.path = path
        self.fps = fps if fps and fps > 0 else DEFAULT_VIDEO_FPS
        self._writer = None

    def write(self, image_rgb):
        if self._writer is None:
            height, width = image_rgb.shape[:2]
            self._writer = cv2.VideoWriter(self.path, cv2.VideoWriter_fourcc(*VIDEO_CODEC), self.fps, (width, height))
            if not self._writer.isOpened():
                raise OSError(f"cannot write video {self.path} (codec {VIDEO_CODEC})")
        self._writer.write(cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR))

    def close(self):
        if self._writer is not None:
            self._writer.release()


# --------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------


class Timings:
    """Per-image stage times in seconds, for the FPS summary."""

    def __init__(self):
        self.stages = {"preprocess": [], "network": [], "total": []}

    def add(self, preprocess, network, total):
        self.stages["preprocess"].append(preprocess)
        self.stages["network"].append(network)
        self.stages["total"].append(total)

    def summary(self):
        total = self.stages["total"]
        if not total:
            return {"images": 0}
        medians = {name: 1000.0 * float(np.median(values)) for name, values in self.stages.items()}
        return {
            "images": len(total),
            "median_ms": medians,
            "fps": len(total) / float(np.sum(total)),
            "network_fps": 1000.0 / medians["network"],
        }


def run(predictor, frames, cameras, catalog, output_dir, translation_scale, score_threshold=None,
        sink=None, expected=None, progress=True):
    """Predicts, records and draws every frame.

    Args:
        predictor (runtime.Predictor): the model.
        frames (iterable): (name, image id, RGB image or None, frame index).
        cameras (CameraSource): intrinsics.
        catalog (ObjectCatalog): class metadata.
        output_dir (str): where ``detections.jsonl`` and ``annotated/`` go.
        translation_scale (float): dataset units per network depth unit.
        score_threshold (float | None): extra threshold on the kept detections.
        sink (VideoSink | None): writes a video instead of images.
        expected (int | None): number of frames, for the progress bar.
        progress (bool): show the tqdm bar.

    Returns:
        dict: the summary (images, skipped, detections, timings, FPS, output paths).
    """
    annotated_dir = os.path.join(output_dir, ANNOTATED_DIR)
    if sink is None:
        os.makedirs(annotated_dir, exist_ok=True)
    jsonl_path = os.path.join(output_dir, JSONL_NAME)
    timings, skipped, num_detections = Timings(), [], 0
    with open(jsonl_path, "w", encoding="utf-8") as jsonl:
        for name, image_id, image_rgb, frame_index in tqdm(frames, total=expected, unit="img", disable=not progress):
            if image_rgb is None:
                tqdm.write(f"skipped unreadable image: {name}", file=sys.stderr)
                skipped.append(name)
                continue
            camera_matrix = cameras.camera_for(image_id, name)
            (detections,), seconds = timed_prediction(predictor, [image_rgb], [camera_matrix], translation_scale,
                                                      score_threshold)
            timings.add(*seconds)
            record = detection_record(name, detections, catalog, camera_matrix, frame_index, image_rgb.shape[:2])
            num_detections += record["num_detections"]
            jsonl.write(json.dumps(record) + "\n")
            canvas = annotate(image_rgb.copy(), record, catalog)
            if sink is not None:
                sink.write(canvas)
            else:
                target = os.path.join(annotated_dir, os.path.basename(name))
                cv2.imwrite(target, cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))
    summary = timings.summary()
    summary.update({
        "skipped": len(skipped), "skipped_images": skipped, "detections": num_detections,
        "jsonl": jsonl_path, "annotated": sink.path if sink is not None else annotated_dir,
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
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="See the module docstring (python -c 'import inference; help(inference)').")
    parser.add_argument("--debug", action="store_true", help=cli.DEBUG_HELP)
    parser.add_argument("--weights", required=True,
                        help=".keras, .weights.h5, SavedModel directory, .onnx or OpenVINO .xml")
    parser.add_argument("--input", required=True, help="image folder, image, video file or camera index")
    camera = parser.add_mutually_exclusive_group()
    camera.add_argument("--camera", help="intrinsics fx,fy,cx,cy of the (original) images")
    camera.add_argument("--camera-file", help="Linemod info.yml, BOP scene_camera.json or BOP camera.json")
    parser.add_argument("--models-info", help="models_info.yml/json: object ids, model boxes (default: training_info.json)")
    parser.add_argument("--output", default="inference_output",
                        help="output folder (default: %(default)s); an existing one that a previous run did not write "
                             "is refused")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing --output folder whatever it holds")
    parser.add_argument("--score-threshold", type=float,
                        help=f"minimum detection score, the same on every backend (default: the training run's, else "
                             f"{run_config.DEFAULT_SCORE_THRESHOLD}); an export refuses one below its own NMS threshold "
                             "(export.py --score-threshold)")
    parser.add_argument("--phi", type=int, choices=range(8), metavar="{0..7}",
                        help="φ of a .weights.h5 file (default: training_info.json)")
    parser.add_argument("--num-classes", type=int, help="classes of a .weights.h5 file (default: training_info.json)")
    parser.add_argument("--input-size", type=int, help="input side of a .weights.h5 file (default: training_info.json)")
    parser.add_argument("--translation-scale", type=float,
                        help=f"dataset units per network depth unit (default: training_info.json, else {DEFAULT_TRANSLATION_SCALE:g})")
    parser.add_argument("--threads", type=int, help="CPU threads of the runtime (default: all)")
    parser.add_argument("--openvino-precision", choices=("f32", "bf16"), default=None,
                        help="inference precision of an OpenVINO .xml model (default: the one export.py recorded in "
                             "it, f32 unless exported with --precision bf16): f32 matches Keras within 1e-3; bf16 is "
                             "faster on CPUs with AVX512-BF16/AMX, outside that parity")
    parser.add_argument("--max-frames", type=int, help="stop a video or camera after this many frames")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    return parser


def is_previous_output(path):
    """A folder this command wrote: its detections file, and nothing but annotated images and videos."""
    if not os.path.isdir(path) or not os.path.isfile(os.path.join(path, JSONL_NAME)):
        return False
    allowed = (JSONL_NAME, *IMAGE_EXTENSIONS, ".mp4")
    return all(name == ANNOTATED_DIR or name.lower().endswith(allowed) for name in os.listdir(path))


def main(argv=None):
    """Command-line entry point.

    Returns:
        int: 0 when the run completed (skipped unreadable images included).

    Raises:
        SystemExit: setup errors (missing camera, unusable model, input or metadata), with a message.
    """
    args = build_parser().parse_args(argv)
    try:
        outputs.check_output(args.output, is_previous_output, args.overwrite)
        kind, source = resolve_source(args.input)
        cameras = camera_source_from_args(args)
        check_cameras(kind, source if kind == "images" else None, cameras)
        if not os.path.exists(args.weights):
            raise InferenceSetupError(f"--weights {args.weights}: no such file or folder")
        config = runtime.read_run_config(args.weights)
        catalog = catalog_from_args(args, config)
    except (InferenceSetupError, FileNotFoundError, ValueError) as error:
        raise SystemExit(f"inference.py: {error}") from error
    threshold = args.score_threshold
    if threshold is None and config is not None:
        threshold = config.score_threshold
    translation_scale = args.translation_scale or (config.translation_scale if config else DEFAULT_TRANSLATION_SCALE)
    try:
        predictor = runtime.load_predictor(args.weights, threads=args.threads, phi=args.phi,
                                           num_classes=args.num_classes, input_size=args.input_size,
                                           score_threshold=threshold, openvino_precision=args.openvino_precision)
    except (runtime.ModelLoadError, FileNotFoundError) as error:
        raise SystemExit(f"inference.py: --weights: {error}") from error
    # Written beside the target and moved into place when complete: a failed run keeps the old output.
    with outputs.atomic_output(args.output, is_previous_output, args.overwrite) as output_dir:
        os.makedirs(output_dir)
        sink, capture = None, None
        if kind == "images":
            frames, expected = image_frames(source), len(source)
        else:
            capture = open_capture(kind, source)
            name = os.path.basename(source) if kind == "video" else f"camera{source}"
            expected = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) or None if kind == "video" else args.max_frames
            frames = capture_frames(capture, name, args.max_frames)
            stem = os.path.splitext(name)[0]
            sink = VideoSink(os.path.join(output_dir, f"{stem}_annotated.mp4"), capture.get(cv2.CAP_PROP_FPS))
        try:
            summary = run(predictor, frames, cameras, catalog, output_dir, float(translation_scale), threshold,
                          sink=sink, expected=expected, progress=not args.no_progress)
        except InferenceSetupError as error:
            raise SystemExit(f"inference.py: {error}") from error
        finally:
            if sink is not None:
                sink.close()
            if capture is not None:
                capture.release()
    # The summary names the files where they are now, not where they were written.
    summary = {**summary, **{key: os.path.join(args.output, os.path.relpath(summary[key], output_dir))
                             for key in ("jsonl", "annotated")}}  # fmt: skip
    print_summary(summary, predictor.backend)
    return 0


if __name__ == "__main__":
    cli.run(main)
