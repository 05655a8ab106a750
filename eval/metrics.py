"""Pose and detection metrics: small pure functions on NumPy arrays, in the bop_toolkit style.

Poses are (R, t) with R a (3, 3) model -> camera rotation and t a (3,) translation in the
dataset unit (mm for Linemod/Occlusion/BOP); model points are (M, 3) in the same unit.

Example:
    >>> import numpy as np
    >>> points = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    >>> add(np.eye(3), np.array([0.0, 0.0, 5.0]), np.eye(3), np.zeros(3), points)
    5.0
"""
import numpy as np
from scipy.spatial import cKDTree

from core.anchors import compute_iou
from core.geometry import check_rotation_matrix, project_points

# ADD(-S) counts a pose as correct below 10 % of the model diameter (Hinterstoisser et al. 2012).
ADD_THRESHOLD = 0.1
# The 2D projection metric accepts a mean reprojection error below 5 px (Brachmann et al. 2016).
PROJ2D_THRESHOLD_PX = 5.0
# 5 cm 5° (Shotton et al. 2013); translations are in mm, the dataset unit of Linemod and BOP.
CM_DEGREE_MAX_DEGREES = 5.0
CM_DEGREE_MAX_TRANSLATION_MM = 50.0
# PASCAL VOC box matching threshold (Everingham et al. 2010).
BOX_IOU_THRESHOLD = 0.5


def _pose(R, t, rotation_name, translation_name):
    rotation = check_rotation_matrix(R, name=rotation_name)
    if rotation.shape != (3, 3):
        raise ValueError(f"{rotation_name}: expected shape (3, 3), got {rotation.shape}")
    translation = np.asarray(t, dtype=np.float64).reshape(-1)
    if translation.shape != (3,):
        raise ValueError(f"{translation_name}: expected 3 values, got shape {np.shape(t)}")
    return rotation, translation


def _model_points(points):
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"points: expected shape (M>0, 3), got {points.shape}")
    return points


def _transform(points, R, t):
    return points @ R.T + t


def add(R_est, t_est, R_gt, t_gt, points):
    """Average Distance of model points, ADD (Hinterstoisser et al. 2012, ACCV).

    e = mean_x ‖(R_est x + t_est) − (R_gt x + t_gt)‖.

    Args:
        R_est (np.ndarray): (3, 3) estimated rotation.
        t_est (np.ndarray): (3,) estimated translation.
        R_gt (np.ndarray): (3, 3) ground-truth rotation.
        t_gt (np.ndarray): (3,) ground-truth translation.
        points (np.ndarray): (M, 3) model points.

    Returns:
        float: the error in the unit of the points.
    """
    R_est, t_est = _pose(R_est, t_est, "R_est", "t_est")
    R_gt, t_gt = _pose(R_gt, t_gt, "R_gt", "t_gt")
    points = _model_points(points)
    difference = _transform(points, R_est, t_est) - _transform(points, R_gt, t_gt)
    return float(np.linalg.norm(difference, axis=1).mean())


def adds(R_est, t_est, R_gt, t_gt, points):
    """ADD-S, the symmetric variant of ADD (Hinterstoisser et al. 2012, ACCV).

    e = mean over ground-truth-posed points of the distance to the nearest estimated-posed point,
    found exactly with a k-d tree.

    Args:
        R_est (np.ndarray): (3, 3) estimated rotation.
        t_est (np.ndarray): (3,) estimated translation.
        R_gt (np.ndarray): (3, 3) ground-truth rotation.
        t_gt (np.ndarray): (3,) ground-truth translation.
        points (np.ndarray): (M, 3) model points.

    Returns:
        float: the error in the unit of the points.
    """
    R_est, t_est = _pose(R_est, t_est, "R_est", "t_est")
    R_gt, t_gt = _pose(R_gt, t_gt, "R_gt", "t_gt")
    points = _model_points(points)
    nearest, _ = cKDTree(_transform(points, R_est, t_est)).query(_transform(points, R_gt, t_gt), k=1)
    return float(nearest.mean())


def proj2d(R_est, t_est, R_gt, t_gt, points, K):
    """2D projection error: mean pixel distance of projected model points (Brachmann et al. 2016).

    Args:
        R_est (np.ndarray): (3, 3) estimated rotation.
        t_est (np.ndarray): (3,) estimated translation.
        R_gt (np.ndarray): (3, 3) ground-truth rotation.
        t_gt (np.ndarray): (3,) ground-truth translation.
        points (np.ndarray): (M, 3) model points.
        K (np.ndarray): (3, 3) camera matrix.

    Returns:
        float: the error in pixels.
    """
    R_est, t_est = _pose(R_est, t_est, "R_est", "t_est")
    R_gt, t_gt = _pose(R_gt, t_gt, "R_gt", "t_gt")
    points = _model_points(points)
    difference = project_points(points, R_est, t_est, K) - project_points(points, R_gt, t_gt, K)
    return float(np.linalg.norm(difference, axis=1).mean())


def rotation_error(R_est, R_gt):
    """Angle of R_est·R_gtᵀ in degrees: arccos((tr − 1) / 2) (bop_toolkit ``re``).

    The cosine is clipped to [−1, 1] because rounding can push it just outside.

    Args:
        R_est (np.ndarray): (3, 3) estimated rotation.
        R_gt (np.ndarray): (3, 3) ground-truth rotation.

    Returns:
        float: degrees in [0, 180].
    """
    R_est = check_rotation_matrix(R_est, name="R_est")
    R_gt = check_rotation_matrix(R_gt, name="R_gt")
    cosine = np.clip(0.5 * (np.trace(R_est @ R_gt.T) - 1.0), -1.0, 1.0)
    return float(np.rad2deg(np.arccos(cosine)))


def translation_error(t_est, t_gt):
    """Euclidean distance ‖t_est − t_gt‖ (bop_toolkit ``te``).

    Args:
        t_est (np.ndarray): (3,) estimated translation.
        t_gt (np.ndarray): (3,) ground-truth translation.

    Returns:
        float: the error in the unit of the translations.
    """
    t_est = np.asarray(t_est, dtype=np.float64).reshape(-1)
    t_gt = np.asarray(t_gt, dtype=np.float64).reshape(-1)
    if t_est.shape != (3,) or t_gt.shape != (3,):
        raise ValueError(f"t_est, t_gt: expected 3 values each, got {t_est.shape} and {t_gt.shape}")
    return float(np.linalg.norm(t_est - t_gt))


def add_success(distance, diameter, threshold=ADD_THRESHOLD):
    """ADD(-S) success test: distance < threshold·diameter (Hinterstoisser et al. 2012).

    Args:
        distance (float | np.ndarray): ADD or ADD-S errors.
        diameter (float): model diameter, same unit.
        threshold (float): fraction of the diameter.

    Returns:
        bool | np.ndarray: True where the pose counts as correct.
    """
    return np.asarray(distance) < threshold * diameter


def proj2d_success(error_px, threshold=PROJ2D_THRESHOLD_PX):
    """2D projection success test: mean reprojection error below ``threshold`` pixels.

    Args:
        error_px (float | np.ndarray): :func:`proj2d` errors.
        threshold (float): pixels.

    Returns:
        bool | np.ndarray: True where the pose counts as correct.
    """
    return np.asarray(error_px) < threshold


def cm_degree_success(
    rotation_error_deg,
    translation_error,
    max_degrees=CM_DEGREE_MAX_DEGREES,
    max_translation=CM_DEGREE_MAX_TRANSLATION_MM,
):
    """5 cm 5° success test (Shotton et al. 2013).

    Args:
        rotation_error_deg (float | np.ndarray): :func:`rotation_error`, degrees.
        translation_error (float | np.ndarray): :func:`translation_error`, in the unit of
            ``max_translation``.
        max_degrees (float): rotation bound, degrees.
        max_translation (float): translation bound; the default 50 is 5 cm in millimetres,
            pass 0.05 for metres.

    Returns:
        bool | np.ndarray: True where both errors are below their bounds.
    """
    return (np.asarray(rotation_error_deg) < max_degrees) & (np.asarray(translation_error) < max_translation)


def voc_average_precision(recall, precision):
    """Area under the interpolated precision-recall curve, PASCAL VOC 2010+ (all points).

    Precision is first made monotonically non-increasing from the right, then summed over every
    change in recall (Everingham et al. 2010).

    Args:
        recall (np.ndarray): (D,) recall after each detection, ascending.
        precision (np.ndarray): (D,) precision after each detection.

    Returns:
        float: average precision in [0, 1].
    """
    recall = np.concatenate([[0.0], np.asarray(recall, dtype=np.float64), [1.0]])
    precision = np.concatenate([[0.0], np.asarray(precision, dtype=np.float64), [0.0]])
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    steps = np.flatnonzero(recall[1:] != recall[:-1]) + 1
    return float(np.sum((recall[steps] - recall[steps - 1]) * envelope[steps]))


def box_average_precision(detections, ground_truths, iou_threshold=BOX_IOU_THRESHOLD):
    """VOC-style box average precision of one class over a set of images.

    Detections of all images are ranked by score; each is a true positive when its best-IoU
    ground-truth box of the same image reaches ``iou_threshold`` and was not matched by a
    higher-scored detection (duplicates are false positives), as in keras-retinanet's evaluation.

    Args:
        detections (list[tuple[np.ndarray, np.ndarray]]): per image, ``(boxes (D, 4),
            scores (D,))`` of this class, boxes x1, y1, x2, y2 in pixels.
        ground_truths (list[np.ndarray]): per image, ground-truth boxes (G, 4) of this class.
        iou_threshold (float): minimum IoU of a true positive.

    Returns:
        float: AP in [0, 1]; 0.0 when there is no ground-truth box (keras-retinanet's choice).
    """
    if len(detections) != len(ground_truths):
        raise ValueError(
            f"box_average_precision: {len(detections)} detection lists for {len(ground_truths)} images"
        )
    num_ground_truths = sum(len(np.asarray(boxes).reshape(-1, 4)) for boxes in ground_truths)
    if num_ground_truths == 0:
        return 0.0
    scores, true_positive = _voc_true_positives(detections, ground_truths, iou_threshold)
    order = np.argsort(-scores, kind="stable")
    true_positives = np.cumsum(true_positive[order])
    false_positives = np.cumsum(~true_positive[order])
    recall = true_positives / num_ground_truths
    precision = true_positives / np.maximum(true_positives + false_positives, 1)
    return voc_average_precision(recall, precision)


def _voc_true_positives(detections, ground_truths, iou_threshold):
    """VOC's true-positive rule per image, in descending score order -> (scores, is_true_positive).

    Not a pairing (that is ``runtime.detections.match_detections``): each detection looks at every
    ground-truth box, matched or not, and is a true positive only when the best-overlapping one is
    still free, as VOC and keras-retinanet count; a duplicate is a false positive even where it
    overlaps another free box.
    """
    all_scores, all_true_positive = [], []
    for image_index, ((boxes, scores), gt_boxes) in enumerate(zip(detections, ground_truths)):
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        if len(boxes) != len(scores):
            raise ValueError(f"detections[{image_index}]: {len(boxes)} boxes but {len(scores)} scores")
        gt_boxes = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
        matched = np.zeros(len(gt_boxes), dtype=bool)
        overlaps = compute_iou(boxes, gt_boxes, dtype=np.float64)  # (D, G)
        for detection in np.argsort(-scores, kind="stable"):
            is_match = False
            if len(gt_boxes):
                best = int(np.argmax(overlaps[detection]))
                is_match = overlaps[detection, best] >= iou_threshold and not matched[best]
                matched[best] |= is_match
            all_scores.append(scores[detection])
            all_true_positive.append(is_match)
    return np.asarray(all_scores, dtype=np.float64), np.asarray(all_true_positive, dtype=bool)
