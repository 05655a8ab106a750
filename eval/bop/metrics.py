"""BOP19 pose errors (VSD, MSSD, MSPD), the matching of estimates to ground truth, and recalls.

Pure NumPy functions after bop_toolkit (``bop_toolkit_lib/pose_error.py``, ``pose_matching.py``,
``score.py`` and ``scripts/eval_bop19_pose.py``), for the BOP Challenge 2019 settings of
Hodaň et al., "BOP Challenge 2020 on 6D Object Localization", ECCVW 2020, Sec. 2.2:

- MSSD: the maximum distance between the model's vertices in the estimated pose and in the
  closest symmetric equivalent of the ground truth, over the diameter, correct below
  0.05, 0.10, ..., 0.50;
- MSPD: the same on the projected vertices in pixels, scaled by 640 / image width, correct
  below 5, 10, ..., 50 px;
- VSD: the share of the visible surface whose rendered distance differs by at least τ, with the
  visibility masks of δ = 15 mm and τ = 0.05 ... 0.50 of the diameter, correct below 0.05 ... 0.50.

The average recall of one error is the mean of its recalls over all thresholds (and, for VSD,
over all τ); AR is the mean of the three.

Example:
    >>> symmetries = symmetry_transformations({"diameter": 100.0})
    >>> errors = mssd(np.eye(3)[None], np.zeros((1, 3)), np.eye(3)[None], np.ones((1, 3)),
    ...               np.zeros((1, 3)), symmetries)
    >>> round(float(errors[0, 0]), 4)
    1.7321
"""
import numpy as np
from scipy.spatial.transform import Rotation

# Correctness thresholds of MSSD and VSD, as fractions of the object diameter (BOP19).
MSSD_THRESHOLDS = np.arange(1, 11) * 0.05
VSD_THRESHOLDS = np.arange(1, 11) * 0.05
# VSD misalignment tolerances τ, fractions of the diameter (BOP19, ``vsd_normalized_by_diameter``).
VSD_TAUS = np.arange(1, 11) * 0.05
# VSD visibility tolerance δ in mm; 15 mm for every BOP19 dataset but ITODD (5 mm).
VSD_DELTA_MM = 15.0
# MSPD thresholds in pixels for a 640 px wide image (BOP19); errors are scaled by 640 / width.
MSPD_THRESHOLDS_PX = np.arange(1, 11) * 5.0
MSPD_REFERENCE_WIDTH_PX = 640.0
# Continuous symmetries are discretised so that the vertex farthest from the axis moves at
# most this fraction of the diameter per step (``max_sym_disc_step`` of eval_bop19_pose.py).
MAX_SYMMETRY_DISCRETISATION_STEP = 0.01


def symmetry_transformations(model_info, max_step=MAX_SYMMETRY_DISCRETISATION_STEP):
    """Every symmetry of a model, discrete ones combined with discretised continuous ones.

    As bop_toolkit's ``misc.get_symmetry_transformations``: a continuous symmetry about an axis
    becomes ``ceil(π / max_step)`` rotations in equal steps (315 at 0.01), each combined with
    every discrete symmetry (the identity included).

    Args:
        model_info (dict): one entry of ``models_info.json``; reads ``symmetries_discrete``
            (4x4 row-major matrices, flattened) and ``symmetries_continuous`` (``axis``,
            ``offset``), both optional.
        max_step (float): see ``MAX_SYMMETRY_DISCRETISATION_STEP``.

    Returns:
        tuple: rotations (S, 3, 3) and translations (S, 3), the identity first.
    """
    rotations, translations = [np.eye(3)], [np.zeros(3)]
    for matrix in model_info.get("symmetries_discrete") or ():
        matrix = np.asarray(matrix, dtype=np.float64).reshape(4, 4)
        rotations.append(matrix[:3, :3])
        translations.append(matrix[:3, 3])
    rotations, translations = np.array(rotations), np.array(translations)
    for symmetry in model_info.get("symmetries_continuous") or ():
        axis = np.asarray(symmetry["axis"], dtype=np.float64)
        offset = np.asarray(symmetry.get("offset", (0.0, 0.0, 0.0)), dtype=np.float64)
        steps = int(np.ceil(np.pi / max_step))
        angles = 2.0 * np.pi * np.arange(steps) / steps
        turns = Rotation.from_rotvec(angles[:, None] * axis / np.linalg.norm(axis)).as_matrix()
        # A turn about an axis through ``offset``: x -> R (x - offset) + offset.
        turn_translations = offset - turns @ offset
        # Combined: turn after the discrete symmetry, x -> T (D x + d) + u.
        rotations, translations = (
            np.einsum("aij,bjk->abik", turns, rotations).reshape(-1, 3, 3),
            (np.einsum("aij,bj->abi", turns, translations) + turn_translations[:, None]).reshape(-1, 3),
        )
    return rotations, translations


def symmetric_model_points(points, symmetries):
    """(S, N, 3) the model's vertices moved by every symmetry, in the model frame.

    Computed once per object, they serve every MSSD and MSPD of that object (pass them as
    ``symmetric_points``): with a continuous symmetry S is in the hundreds.
    """
    symmetry_rotations, symmetry_translations = symmetries
    return np.matmul(points, np.swapaxes(symmetry_rotations, 1, 2)) + symmetry_translations[:, None]


def mssd(rotations_est, translations_est, rotations_gt, translations_gt, points, symmetries, symmetric_points=None):
    """Maximum Symmetry-Aware Surface Distance (BOP19), for every estimate and ground truth.

    ``e = min over symmetries S of max over vertices x of || P_est x - P_gt S x ||``, computed in
    the ground truth's model frame (a rotation keeps distances) so that ``S x`` is reused.

    Args:
        rotations_est (np.ndarray): (E, 3, 3) estimated model-to-camera rotations.
        translations_est (np.ndarray): (E, 3), the unit of ``points`` (mm).
        rotations_gt (np.ndarray): (G, 3, 3) ground truth.
        translations_gt (np.ndarray): (G, 3).
        points (np.ndarray): (N, 3) model vertices.
        symmetries (tuple): from :func:`symmetry_transformations`.
        symmetric_points (np.ndarray | None): :func:`symmetric_model_points`, when precomputed.

    Returns:
        np.ndarray: (E, G) errors in the unit of ``points``.
    """
    if symmetric_points is None:
        symmetric_points = symmetric_model_points(points, symmetries)
    estimated = _transform(points, rotations_est, translations_est)  # (E, N, 3)
    errors = np.empty((len(estimated), len(rotations_gt)))
    for column, (rotation, translation) in enumerate(zip(rotations_gt, translations_gt)):
        # R_gtᵀ (x - t_gt) for row vectors x: the estimate in this ground truth's model frame.
        errors[:, column] = _min_max_distance((estimated - translation) @ rotation, symmetric_points)
    return errors


def mspd(rotations_est, translations_est, rotations_gt, translations_gt, camera_matrix, points, symmetries,
         symmetric_points=None):  # fmt: skip
    """Maximum Symmetry-Aware Projection Distance (BOP19) in pixels, unscaled.

    ``e = min over symmetries S of max over vertices x of || proj(P_est x) - proj(P_gt S x) ||``;
    ``eval.bop.scoring.score_results`` multiplies it by 640 / image width before thresholding.

    Args:
        rotations_est (np.ndarray): (E, 3, 3).
        translations_est (np.ndarray): (E, 3).
        rotations_gt (np.ndarray): (G, 3, 3).
        translations_gt (np.ndarray): (G, 3).
        camera_matrix (np.ndarray): (3, 3) intrinsics of the image.
        points (np.ndarray): (N, 3) model vertices.
        symmetries (tuple): from :func:`symmetry_transformations`.
        symmetric_points (np.ndarray | None): :func:`symmetric_model_points`, when precomputed.

    Returns:
        np.ndarray: (E, G) errors in pixels.
    """
    if symmetric_points is None:
        symmetric_points = symmetric_model_points(points, symmetries)
    estimated = _project(_transform(points, rotations_est, translations_est), camera_matrix)  # (E, N, 2)
    flat = symmetric_points.reshape(-1, 3)
    errors = np.empty((len(estimated), len(rotations_gt)))
    for column, (rotation, translation) in enumerate(zip(rotations_gt, translations_gt)):
        # One (S·N, 3) x (3, 3) product per ground truth: BLAS, not a batched einsum.
        projected = _project(flat @ rotation.T + translation, camera_matrix).reshape(symmetric_points.shape[:2] + (2,))
        errors[:, column] = _min_max_distance(estimated, projected)
    return errors


def _transform(points, rotations, translations):
    return np.matmul(points, np.swapaxes(rotations, -1, -2)) + translations[..., None, :]


def _project(camera_points, camera_matrix):
    homogeneous = camera_points @ np.asarray(camera_matrix, dtype=np.float64).T
    return homogeneous[..., :2] / homogeneous[..., 2:3]


def _min_max_distance(estimated, symmetric):
    """min over symmetries of max over points of the distance: (E, N, D), (S, N, D) -> (E,)."""
    errors = np.empty(len(estimated))
    for index, points in enumerate(estimated):  # one estimate at a time bounds the memory to (S, N, D)
        difference = symmetric - points
        squared = np.einsum("snk,snk->sn", difference, difference)
        errors[index] = squared.max(axis=-1).min()
    return np.sqrt(errors)  # the square root is monotonic: taken once, after the max and min


def distance_image(depth, camera_matrix, offset=(0, 0)):
    """Distance from the camera centre per pixel, from a depth (z) image; 0 stays 0.

    Args:
        depth (np.ndarray): (H, W) depth.
        camera_matrix (np.ndarray): (3, 3).
        offset (tuple[int, int]): (x, y) of ``depth``'s top-left pixel in the full image, when
            ``depth`` is a crop.

    Returns:
        np.ndarray: (H, W) float64.
    """
    height, width = depth.shape
    xs = (np.arange(width) + offset[0] - camera_matrix[0, 2]) / camera_matrix[0, 0]
    ys = (np.arange(height) + offset[1] - camera_matrix[1, 2]) / camera_matrix[1, 1]
    return depth * np.sqrt(xs[None, :] ** 2 + ys[:, None] ** 2 + 1.0)


def visibility_masks(distance_test, distance_gt, distance_est, delta=VSD_DELTA_MM):
    """The BOP19 visibility masks of the ground-truth and the estimated render.

    A rendered pixel is visible when it is at most ``delta`` behind the scene's surface or the
    scene has no depth there (bop_toolkit's ``visib_mode="bop19"``, which keeps shiny objects
    with missing depth scorable). The estimate is also visible wherever the ground truth is
    (Hodaň et al. ECCVW 2016, Eq. 14), so an occluder does not hide the estimate's errors.

    Args:
        distance_test (np.ndarray): (H, W) distance image of the scene, 0 where missing.
        distance_gt (np.ndarray): (H, W) of the model in the ground-truth pose, 0 off the model.
        distance_est (np.ndarray): (H, W) of the model in the estimated pose.
        delta (float): tolerance δ in the unit of the distances.

    Returns:
        tuple: boolean masks (visible_gt, visible_est).
    """
    seen = lambda rendered: ((rendered - distance_test <= delta) | (distance_test == 0)) & (rendered > 0)
    visible_gt = seen(distance_gt)
    visible_est = seen(distance_est) | (visible_gt & (distance_est > 0))
    return visible_gt, visible_est


def vsd(distance_test, distance_gt, distance_est, diameter, taus=VSD_TAUS, delta=VSD_DELTA_MM):
    """Visible Surface Discrepancy with the step cost, for every τ (Hodaň et al. ECCV 2018, Eq. 3).

    ``e = (#{p in V_gt ∩ V_est: |D_gt(p) - D_est(p)| >= τ} + #(V_gt ∪ V_est \\ V_gt ∩ V_est))
    / #(V_gt ∪ V_est)``, with τ a fraction of the diameter; 1 when the union is empty.

    Args:
        distance_test (np.ndarray): (H, W) distance image of the scene (see :func:`distance_image`).
        distance_gt (np.ndarray): (H, W) rendered distances in the ground-truth pose.
        distance_est (np.ndarray): (H, W) rendered distances in the estimated pose.
        diameter (float): object diameter, the unit of the distances.
        taus (np.ndarray): misalignment tolerances, fractions of the diameter.
        delta (float): visibility tolerance δ, the unit of the distances.

    Returns:
        np.ndarray: (len(taus),) errors in [0, 1].
    """
    visible_gt, visible_est = visibility_masks(distance_test, distance_gt, distance_est, delta)
    intersection = visible_gt & visible_est
    union_count = np.count_nonzero(visible_gt | visible_est)
    taus = np.asarray(taus, dtype=np.float64)
    if union_count == 0:
        return np.ones(len(taus))
    complement_count = union_count - np.count_nonzero(intersection)
    differences = np.abs(distance_gt[intersection] - distance_est[intersection]) / diameter
    misaligned = np.count_nonzero(differences[:, None] >= taus[None, :], axis=0)
    return (misaligned + complement_count) / union_count


def match_counts(errors, thresholds, valid):
    """True positives of a greedy matching, for every threshold at once (bop_toolkit's ``match_poses``).

    Estimates, already sorted by decreasing score and cut to the image's ``inst_count``, take in
    turn the unmatched valid ground truth with the smallest error, if that error is strictly
    below the threshold. Every ground truth is matched at most once.

    Args:
        errors (np.ndarray): (E, G) or (E, G, K) errors of the estimates against the ground
            truths of one object in one image (K: an extra axis such as VSD's τ).
        thresholds (np.ndarray): (T,) correctness thresholds.
        valid (np.ndarray): (G,) bool, ground truths that are targets.

    Returns:
        np.ndarray: (T,) or (K, T) number of matched valid ground truths.
    """
    errors = np.asarray(errors, dtype=np.float64)
    extra = errors.shape[2:]
    errors = errors.reshape(errors.shape[0], errors.shape[1], -1)  # (E, G, K)
    thresholds = np.asarray(thresholds, dtype=np.float64)
    num_gt = errors.shape[1]
    matched = np.zeros((errors.shape[2], len(thresholds), num_gt), dtype=bool)
    allowed = np.broadcast_to(np.asarray(valid, dtype=bool), matched.shape)
    for estimate in errors:  # (G, K)
        candidate = np.where(allowed & ~matched, estimate.T[:, None, :], np.inf)  # (K, T, G)
        if num_gt == 0:
            break
        best = np.argmin(candidate, axis=-1)
        best_error = np.take_along_axis(candidate, best[..., None], axis=-1)[..., 0]
        hit = best_error < thresholds[None, :]
        np.put_along_axis(matched, best[..., None], hit[..., None] | np.take_along_axis(matched, best[..., None], -1), -1)
    counts = matched.sum(axis=-1)  # (K, T)
    return counts.reshape(extra + (len(thresholds),)) if extra else counts[0]
