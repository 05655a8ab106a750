"""Runs a prediction model over a dataset reader and scores its poses and boxes.

Two layers, so that the scoring can be tested without a network:

- :func:`evaluate_predictions` matches detections to ground truth and computes every metric from
  plain NumPy records;
- :func:`predict_reader` runs a prediction model over a reader and produces those records (through
  ``runtime.prediction``, the loop inference and benchmark time too), and :func:`evaluate` chains
  the two.

Matching (documented here because it decides what counts as a miss): per image and per object
label, detections of that label are taken in descending score order and each is paired with the
still-unmatched ground-truth instance of the same label whose box overlaps it most (box IoU), ties
and non-overlapping boxes going to the nearest box centre; a detection whose box is not finite
matches nothing. This is ``runtime.detections.match_detections``, the one matcher, which the export
checks use too. With one instance per label (Linemod, Occlusion) this is exactly "the
highest-scored detection of that label", as in the original EfficientPose evaluation. A
ground-truth instance left without a detection is a miss and fails every accuracy metric; error
statistics (translation, rotation, point distances) are taken over the matched instances only, so
they are NaN for an object that was never detected.

Example:
    >>> results = evaluate_predictions(predictions, ground_truths, objects)  # doctest: +SKIP
    >>> results["average"]["ADD(-S)"]  # doctest: +SKIP
    0.42
"""
import dataclasses
import os

import cv2
import numpy as np
from tqdm import tqdm

from core import drawing
from core.geometry import axis_angle_to_matrix, cuboid_corners
from eval import metrics
from runtime.detections import kept_detections, match_detections
from runtime.prediction import (
    Frame,
    predict_frames,
    predict_image,  # noqa: F401  (part of this module's API: quantisation scores with it)
)

# Log keys follow the original EfficientPose callback, so that curves and monitors carry over.
ADD_KEY = "ADD"
ADDS_KEY = "ADD-S"
MIXED_ADD_KEY = "ADD(-S)"
PROJ2D_KEY = "2D-Projection"
CM_DEGREE_KEY = "5cm_5degree"
AP_KEY = "AP"
MEAN_AP_KEY = "mAP"
TRANSLATION_MEAN_KEY = "TranslationErrorMean_in_mm"
TRANSLATION_STD_KEY = "TranslationErrorStd_in_mm"
ROTATION_MEAN_KEY = "RotationErrorMean_in_degree"
ROTATION_STD_KEY = "RotationErrorStd_in_degree"
ADD_DISTANCE_MEAN_KEY = "AveragePointDistanceMean_in_mm"
ADD_DISTANCE_STD_KEY = "AveragePointDistanceStd_in_mm"
ADDS_DISTANCE_MEAN_KEY = "AverageSymmetricPointDistanceMean_in_mm"
ADDS_DISTANCE_STD_KEY = "AverageSymmetricPointDistanceStd_in_mm"
MIXED_DISTANCE_MEAN_KEY = "MixedAveragePointDistanceMean_in_mm"
MIXED_DISTANCE_STD_KEY = "MixedAveragePointDistanceStd_in_mm"
NUM_INSTANCES_KEY = "num_instances"
NUM_DETECTED_KEY = "num_detected"

ACCURACY_KEYS = (ADD_KEY, ADDS_KEY, MIXED_ADD_KEY, PROJ2D_KEY, CM_DEGREE_KEY)
ERROR_KEYS = (
    TRANSLATION_MEAN_KEY, TRANSLATION_STD_KEY, ROTATION_MEAN_KEY, ROTATION_STD_KEY,
    ADD_DISTANCE_MEAN_KEY, ADD_DISTANCE_STD_KEY, ADDS_DISTANCE_MEAN_KEY, ADDS_DISTANCE_STD_KEY,
    MIXED_DISTANCE_MEAN_KEY, MIXED_DISTANCE_STD_KEY,
)  # fmt: skip
# Every scalar the evaluation callback writes into the Keras logs.
LOG_KEYS = (MEAN_AP_KEY,) + ACCURACY_KEYS + ERROR_KEYS


@dataclasses.dataclass
class ObjectInfo:
    """What the metrics need to know about one object class.

    Attributes:
        name (str): class name, for tables.
        points (np.ndarray): (M, 3) model points in the dataset unit.
        diameter (float): model diameter in the dataset unit.
        symmetric (bool): whether ADD(-S) uses ADD-S for this object.
        object_id (int | None): the dataset's object id, for tables.
    """

    name: str
    points: np.ndarray
    diameter: float
    symmetric: bool
    object_id: int = None


def object_infos_from_reader(reader):
    """Collects :class:`ObjectInfo` per label from a dataset reader.

    Args:
        reader: a ``generators`` reader with ``num_classes()``, ``model_points_array()``,
            ``diameters``, ``symmetric_labels`` and ``class_names``.

    Returns:
        dict[int, ObjectInfo]: keyed by label.
    """
    points = np.asarray(reader.model_points_array(), dtype=np.float64)
    symmetric = {int(label) for label in reader.symmetric_labels}
    object_ids = getattr(reader, "object_ids", None)
    infos = {}
    for label in range(reader.num_classes()):
        infos[label] = ObjectInfo(
            name=str(reader.class_names[label]),
            points=points[label],
            diameter=float(reader.diameters[label]),
            symmetric=label in symmetric,
            object_id=None if object_ids is None else int(object_ids[label]),
        )
    return infos


# --------------------------------------------------------------------------- per-instance errors


def _instance_errors(rotation_est, translation_est, rotation_gt, translation_gt, camera_matrix, info):
    """All pose errors of one matched instance; inf everywhere for a non-finite prediction."""
    if not (np.all(np.isfinite(rotation_est)) and np.all(np.isfinite(translation_est))):
        return dict.fromkeys(("add", "adds", "proj2d", "te", "re"), np.inf)
    R_est = axis_angle_to_matrix(np.asarray(rotation_est, dtype=np.float64))
    R_gt = axis_angle_to_matrix(np.asarray(rotation_gt, dtype=np.float64))
    t_est = np.asarray(translation_est, dtype=np.float64)
    t_gt = np.asarray(translation_gt, dtype=np.float64)
    if t_est[2] <= 0:
        # Behind the camera the projection is meaningless; the 3D errors are still well defined.
        proj2d_error = np.inf
    else:
        proj2d_error = metrics.proj2d(R_est, t_est, R_gt, t_gt, info.points, camera_matrix)
    return {
        "add": metrics.add(R_est, t_est, R_gt, t_gt, info.points),
        "adds": metrics.adds(R_est, t_est, R_gt, t_gt, info.points),
        "proj2d": proj2d_error,
        "te": metrics.translation_error(t_est, t_gt),
        "re": metrics.rotation_error(R_est, R_gt),
    }


_MISS = {"add": np.inf, "adds": np.inf, "proj2d": np.inf, "te": np.inf, "re": np.inf}


def _valid_detections(prediction):
    """One image's prediction record in float64 with its padded (label -1) entries dropped."""
    record = {
        "boxes": np.asarray(prediction["boxes"], dtype=np.float64).reshape(-1, 4),
        "scores": np.asarray(prediction["scores"], dtype=np.float64).reshape(-1),
        "labels": np.asarray(prediction["labels"]).reshape(-1).astype(np.int64),
        "rotations": np.asarray(prediction["rotations"], dtype=np.float64).reshape(-1, 3),
        "translations": np.asarray(prediction["translations"], dtype=np.float64).reshape(-1, 3),
    }
    return kept_detections({name: value[None] for name, value in record.items()})


def _assign_detections(detections, gt_labels, gt_boxes):
    """(G,) int: per ground-truth instance, the row of its detection in ``detections``, -1 for a miss.

    :func:`runtime.detections.match_detections` with the detections in descending score order
    (ties keep their order), so a higher-scored detection chooses its instance first.
    """
    order = np.argsort(-detections["scores"], kind="stable")
    ranked = {"labels": detections["labels"][order], "boxes": detections["boxes"][order]}
    pairs, _ = match_detections(ranked, {"labels": gt_labels, "boxes": gt_boxes})
    assignment = np.full(len(gt_labels), -1, dtype=np.int64)
    for rank, instance in pairs:
        assignment[instance] = order[rank]
    return assignment


def collect_instance_errors(predictions, ground_truths, objects):
    """Matches every image and returns the raw per-instance errors and per-label box detections.

    Args:
        predictions (list[dict]): per image, ``boxes`` (D, 4), ``scores`` (D,), ``labels`` (D,;
            -1 = padding), ``rotations`` (D, 3; axis-angle, radians), ``translations`` (D, 3).
        ground_truths (list[dict]): per image, ``labels`` (N,), ``bboxes`` (N, 4), ``rotations``
            (N, 3), ``translations`` (N, 3) and ``camera_matrix`` (3, 3).
        objects (dict[int, ObjectInfo]): per label.

    Returns:
        tuple: ``(errors, box_detections, box_ground_truths)`` where ``errors[label]`` is a dict
        of arrays ``add, adds, proj2d, te, re, detected`` (one entry per instance) and the box
        lists are per label and per image, as :func:`eval.metrics.box_average_precision` takes.
    """
    if len(predictions) != len(ground_truths):
        raise ValueError(f"{len(predictions)} prediction records for {len(ground_truths)} images")
    errors = {label: {key: [] for key in (*_MISS, "detected")} for label in objects}
    box_detections = {label: [] for label in objects}
    box_ground_truths = {label: [] for label in objects}
    for image_index, (prediction, truth) in enumerate(zip(predictions, ground_truths)):
        detections = _valid_detections(prediction)
        gt_labels = np.asarray(truth["labels"]).reshape(-1).astype(np.int64)
        unknown = set(gt_labels.tolist()) - set(objects)
        if unknown:
            raise ValueError(f"ground truth of image {image_index}: labels {sorted(unknown)} have no object info")
        gt_all_boxes = np.asarray(truth["bboxes"], dtype=np.float64).reshape(-1, 4)
        assignment = _assign_detections(detections, gt_labels, gt_all_boxes)
        for label, info in objects.items():
            of_label = detections["labels"] == label
            in_gt = np.flatnonzero(gt_labels == label)
            box_detections[label].append((detections["boxes"][of_label], detections["scores"][of_label]))
            box_ground_truths[label].append(gt_all_boxes[in_gt])
            for instance in in_gt:
                detection = assignment[instance]
                if detection < 0:
                    instance_errors = _MISS
                else:
                    instance_errors = _instance_errors(
                        detections["rotations"][detection],
                        detections["translations"][detection],
                        np.asarray(truth["rotations"], dtype=np.float64).reshape(-1, 3)[instance],
                        np.asarray(truth["translations"], dtype=np.float64).reshape(-1, 3)[instance],
                        np.asarray(truth["camera_matrix"], dtype=np.float64),
                        info,
                    )
                for key, value in instance_errors.items():
                    errors[label][key].append(value)
                errors[label]["detected"].append(detection >= 0)
    errors = {label: {key: np.asarray(values) for key, values in table.items()} for label, table in errors.items()}
    return errors, box_detections, box_ground_truths


# --------------------------------------------------------------------------- summaries


def _mean_std(values):
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return float("nan"), float("nan")
    return float(values.mean()), float(values.std())


def _fraction(successes):
    successes = np.asarray(successes, dtype=bool)
    return float(successes.mean()) if len(successes) else float("nan")


def summarize_object(errors, info, add_threshold, proj2d_threshold, cm_translation, cm_degrees):
    """Accuracies and error statistics of one object from its per-instance errors.

    Args:
        errors (dict[str, np.ndarray]): one label's entry of :func:`collect_instance_errors`.
        info (ObjectInfo): the object.
        add_threshold (float): ADD(-S) threshold as a fraction of the diameter.
        proj2d_threshold (float): 2D projection threshold in pixels.
        cm_translation (float): the "5 cm" bound in the dataset unit.
        cm_degrees (float): the "5°" bound.

    Returns:
        dict[str, float]: every per-object metric (keys as in ``LOG_KEYS`` plus ``num_instances``
        and ``num_detected``; box AP is added by :func:`evaluate_predictions`).
    """
    detected = errors["detected"].astype(bool)
    add_ok = metrics.add_success(errors["add"], info.diameter, add_threshold)
    adds_ok = metrics.add_success(errors["adds"], info.diameter, add_threshold)
    mixed = errors["adds"] if info.symmetric else errors["add"]
    summary = {
        NUM_INSTANCES_KEY: len(detected),
        NUM_DETECTED_KEY: int(detected.sum()),
        ADD_KEY: _fraction(add_ok),
        ADDS_KEY: _fraction(adds_ok),
        MIXED_ADD_KEY: _fraction(adds_ok if info.symmetric else add_ok),
        PROJ2D_KEY: _fraction(metrics.proj2d_success(errors["proj2d"], proj2d_threshold)),
        CM_DEGREE_KEY: _fraction(metrics.cm_degree_success(errors["re"], errors["te"], cm_degrees, cm_translation)),
    }
    for (mean_key, std_key), values in (
        ((TRANSLATION_MEAN_KEY, TRANSLATION_STD_KEY), errors["te"]),
        ((ROTATION_MEAN_KEY, ROTATION_STD_KEY), errors["re"]),
        ((ADD_DISTANCE_MEAN_KEY, ADD_DISTANCE_STD_KEY), errors["add"]),
        ((ADDS_DISTANCE_MEAN_KEY, ADDS_DISTANCE_STD_KEY), errors["adds"]),
        ((MIXED_DISTANCE_MEAN_KEY, MIXED_DISTANCE_STD_KEY), mixed),
    ):
        summary[mean_key], summary[std_key] = _mean_std(values)
    return summary


def _average(per_object):
    """Unweighted mean over objects that have instances, as the original callback averages."""
    present = [summary for summary in per_object.values() if summary[NUM_INSTANCES_KEY] > 0]
    average = {
        NUM_INSTANCES_KEY: int(sum(summary[NUM_INSTANCES_KEY] for summary in present)),
        NUM_DETECTED_KEY: int(sum(summary[NUM_DETECTED_KEY] for summary in present)),
    }
    for key in ACCURACY_KEYS + ERROR_KEYS + (AP_KEY,):
        values = np.asarray([summary[key] for summary in present], dtype=np.float64)
        values = values[np.isfinite(values)]
        average[key] = float(values.mean()) if len(values) else float("nan")
    average[MEAN_AP_KEY] = average.pop(AP_KEY)
    return average


def evaluate_predictions(
    predictions,
    ground_truths,
    objects,
    add_threshold=metrics.ADD_THRESHOLD,
    proj2d_threshold=metrics.PROJ2D_THRESHOLD_PX,
    cm_translation=metrics.CM_DEGREE_MAX_TRANSLATION_MM,
    cm_degrees=metrics.CM_DEGREE_MAX_DEGREES,
    iou_threshold=metrics.BOX_IOU_THRESHOLD,
):
    """Matches detections to ground truth and computes every metric, per object and averaged.

    Args:
        predictions (list[dict]): per image, see :func:`collect_instance_errors`.
        ground_truths (list[dict]): per image, see :func:`collect_instance_errors`.
        objects (dict[int, ObjectInfo]): per label; labels without instances are reported with
            ``num_instances`` 0 and NaN metrics, and left out of the average.
        add_threshold (float): ADD(-S) threshold, fraction of the diameter (0.1).
        proj2d_threshold (float): pixels (5).
        cm_translation (float): the 5 cm bound in the dataset unit (50 for mm).
        cm_degrees (float): the 5° bound.
        iou_threshold (float): box IoU of a true positive for box AP (0.5).

    Returns:
        dict: ``per_object`` {label: {metric: value}}, ``average`` {metric: value} (with ``mAP``),
        and ``distances`` {label: {"add", "adds", "mixed": per-instance arrays, inf for misses;
        "diameter"}} for accuracy-versus-threshold curves.
    """
    errors, box_detections, box_ground_truths = collect_instance_errors(predictions, ground_truths, objects)
    per_object, distances = {}, {}
    for label, info in objects.items():
        summary = summarize_object(errors[label], info, add_threshold, proj2d_threshold, cm_translation, cm_degrees)
        if summary[NUM_INSTANCES_KEY]:
            summary[AP_KEY] = metrics.box_average_precision(
                box_detections[label], box_ground_truths[label], iou_threshold
            )
        else:
            summary[AP_KEY] = float("nan")
        per_object[label] = summary
        distances[label] = {
            "add": errors[label]["add"],
            "adds": errors[label]["adds"],
            "mixed": errors[label]["adds"] if info.symmetric else errors[label]["add"],
            "diameter": info.diameter,
        }
    return {"per_object": per_object, "average": _average(per_object), "distances": distances}


def accuracy_curve(distances, diameter, thresholds):
    """Fraction of instances whose distance is below each threshold·diameter.

    Args:
        distances (np.ndarray): (N,) per-instance ADD or ADD-S, inf for misses.
        diameter (float): object diameter.
        thresholds (np.ndarray): (T,) fractions of the diameter.

    Returns:
        np.ndarray: (T,) accuracies.
    """
    distances = np.asarray(distances, dtype=np.float64)
    if len(distances) == 0:
        return np.full(len(thresholds), np.nan)
    return np.asarray([metrics.add_success(distances, diameter, t).mean() for t in thresholds])


# --------------------------------------------------------------------------- running a model


def ground_truth_record(reader, index):
    """One image's annotations with its camera matrix, as :func:`evaluate_predictions` takes."""
    annotations = reader.load_annotations(index)
    record = {key: np.asarray(annotations[key]) for key in ("labels", "bboxes", "rotations", "translations")}
    record["camera_matrix"] = np.asarray(reader.load_camera_matrix(index), dtype=np.float64)
    return record


def predict_reader(prediction_model, reader, input_size, translation_scale=None, progress=True, on_image=None,
                   indices=None, warm_up=False):
    """Runs the model over the images of a reader (``runtime.prediction.predict_frames``).

    Args:
        prediction_model (runtime.Predictor | keras.Model): any runtime's predictor (Keras,
            SavedModel, ONNX, OpenVINO, TFLite), or a Keras prediction model.
        reader: a ``generators`` reader.
        input_size (int): network input side.
        translation_scale (float | None): dataset units per network depth unit (None: the default).
        progress (bool): show a tqdm bar.
        on_image (callable | None): ``on_image(index, image, prediction, ground_truth)``, e.g. to
            save visualisations.
        indices (Iterable[int] | None): the images to predict (default: all).
        warm_up (bool): predict the first image once untimed first (``predict_frames``), so that
            its time leaves out the graph tracing.

    Returns:
        tuple[list[dict], list[dict], list[float]]: prediction records (``boxes, scores, labels,
        rotations, translations, rotation_matrices``, padding kept) and ground-truth records per
        image, and the seconds from the loaded image to its poses.
    """
    indices = range(reader.size()) if indices is None else indices

    def frames():
        for index in tqdm(indices, desc="Evaluating", disable=not progress, leave=False):
            image = reader.load_image(index)
            truth = ground_truth_record(reader, index)
            yield Frame(image, truth["camera_matrix"], (index, truth))

    predictions, ground_truths, times = [], [], []
    for frame, prediction, seconds in predict_frames(prediction_model, frames(), translation_scale, keep_padding=True,
                                                     input_size=input_size, warm_up=warm_up):  # fmt: skip
        index, truth = frame.tag
        predictions.append(prediction)
        ground_truths.append(truth)
        times.append(seconds[-1])
        if on_image is not None:
            on_image(index, frame.image, prediction, truth)
    return predictions, ground_truths, times


def evaluate(prediction_model, reader, input_size, objects=None, translation_scale=None, progress=True,
             save_path=None, **metric_options):
    """Runs the model over a reader and scores it.

    Args:
        prediction_model (keras.Model): the prediction model.
        reader: a ``generators`` reader (validation split, no augmentation).
        input_size (int): network input side.
        objects (dict[int, ObjectInfo] | None): defaults to :func:`object_infos_from_reader`.
        translation_scale (float | None): see :func:`predict_reader`.
        progress (bool): show a tqdm bar.
        save_path (str | None): a folder for images with ground-truth and predicted cuboids.
        **metric_options: thresholds passed to :func:`evaluate_predictions`.

    Returns:
        dict: see :func:`evaluate_predictions`.
    """
    if objects is None:
        objects = object_infos_from_reader(reader)
    on_image = None
    if save_path is not None:
        os.makedirs(save_path, exist_ok=True)
        on_image = _image_saver(reader, save_path)
    predictions, ground_truths, _ = predict_reader(
        prediction_model, reader, input_size, translation_scale, progress=progress, on_image=on_image
    )
    return evaluate_predictions(predictions, ground_truths, objects, **metric_options)


GROUND_TRUTH_COLOR = (0, 255, 0)


def _image_saver(reader, save_path):
    """A per-image hook drawing ground-truth (green) and predicted (class colour) cuboids."""
    corners = {label: cuboid_corners(reader.models_info[label]) for label in range(reader.num_classes())}

    def draw(canvas, label, rotation, translation, K, color, text):
        # An untrained network's nonsense poses are left out (OpenCV cannot draw them).
        if drawing.is_drawable(corners[label], rotation, translation, K):
            drawing.draw_pose(canvas, rotation, translation, K, corners[label], color, text)

    def save(index, image, prediction, truth):
        canvas = np.ascontiguousarray(image).copy()
        K = truth["camera_matrix"]
        for label, rotation, translation in zip(truth["labels"], truth["rotations"], truth["translations"]):
            draw(canvas, int(label), rotation, translation, K, GROUND_TRUTH_COLOR, None)
        detections = _valid_detections(prediction)
        for label, score, rotation, translation in zip(
            detections["labels"], detections["scores"], detections["rotations"], detections["translations"]
        ):
            text = f"{reader.class_names[int(label)]} {score:.2f}"
            draw(canvas, int(label), rotation, translation, K, drawing.label_color(label), text)
        cv2.imwrite(os.path.join(save_path, f"{index:06d}.png"), cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))

    return save
