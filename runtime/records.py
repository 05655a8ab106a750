"""The JSON record inference.py writes per image: one line of ``detections.jsonl``.

Keys: ``image`` (path or video frame name), ``frame`` (index, video only), ``camera_matrix``
(3x3), ``num_detections``, then one list entry per detection: ``boxes`` ([x1, y1, x2, y2]
original-image pixels), ``scores``, ``labels`` (class index), ``class_names``, ``object_ids``,
``rotation_matrices`` (3x3, model -> camera), ``rotations`` (axis-angle, radians) and
``translations`` (dataset unit, e.g. mm).

Example:
    >>> record = detection_record("rgb/0003.png", detections, catalog, K)  # doctest: +SKIP
    >>> record["num_detections"], record["class_names"]  # doctest: +SKIP
    (1, ['ape'])
"""
import numpy as np

from core import geometry

# The keys of every record (``frame`` is added for video and camera frames).
RECORD_KEYS = (
    "image", "camera_matrix", "num_detections", "boxes", "scores", "labels", "class_names", "object_ids",
    "rotation_matrices", "rotations", "translations",
)  # fmt: skip


def detection_record(image_name, detections, catalog, camera_matrix, frame_index=None, image_size=None):
    """One JSON-lines record: an image and everything detected in it.

    Args:
        image_name (str): the image path or frame name.
        detections (dict[str, np.ndarray]): one image's kept detections
            (``runtime.prediction.timed_prediction``); ``rotation_matrices`` are computed when absent.
        catalog (runtime.catalog.ObjectCatalog): names and ids per label.
        camera_matrix (np.ndarray): (3, 3).
        frame_index (int | None): frame number of a video or camera.
        image_size (tuple[int, int] | None): (height, width) of the original image; boxes are
            clipped to it (the network clips them to its padded square input only).

    Returns:
        dict: JSON-serialisable, keys ``RECORD_KEYS`` (and ``frame``).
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
        "object_ids": [catalog.object_id(label) for label in labels],
        "rotation_matrices": np.asarray(detections["rotation_matrices"] if "rotation_matrices" in detections
                                        else geometry.axis_angle_to_matrix(rotations)).tolist() if labels else [],
        "rotations": rotations.tolist(),
        "translations": np.asarray(detections.get("translations", np.zeros((len(labels), 3))), np.float64).tolist(),
    })  # fmt: skip
    return record
