"""BOP19 average recalls of a method's estimates against a BOP split: AR_VSD, AR_MSSD, AR_MSPD and AR.

:func:`score_results` evaluates the estimates with the BOP19 protocol of bop_toolkit's
``scripts/eval_bop19_pose.py``:

- the targets come from ``test_targets_bop19.json`` (or another file); without one, every
  ground-truth instance with ``visib_fract > 0`` is a target (:meth:`BopSplit.targets`);
- per image and object only the ``inst_count`` best-scored estimates count, estimates of objects
  that are not targets there are dropped, and the ``inst_count`` most visible instances are the
  ones to be found (``visib_gt_min = -1``);
- recalls are pooled over all targets (not averaged over objects).

VSD needs ``depth/`` images for every target image; without them ``AR_VSD`` is None and AR is the
mean of MSSD and MSPD. The per-pose errors are the pure functions of :mod:`eval.bop.metrics`.

Example:
    >>> split = BopSplit("data/lmo", "test")  # doctest: +SKIP
    >>> estimates = read_results("efficientpose_lmo-test.csv", split)  # doctest: +SKIP
    >>> scores = score_results(split, estimates, split.targets())  # doctest: +SKIP
    >>> print(format_scores(scores))  # doctest: +SKIP
"""
import collections
import functools
import math

import numpy as np

from eval.bop import metrics
from eval.bop.split import BopResultsError
from synthesis.rasteriser import render_depth

METRIC_NAMES = ("VSD", "MSSD", "MSPD")


class _Tally:
    """Targets and true positives per object; true positives per metric and threshold."""

    def __init__(self):
        self.targets = collections.Counter()
        self.true_positives = {name: collections.defaultdict(functools.partial(np.zeros, _shape(name)))
                               for name in METRIC_NAMES}  # fmt: skip

    def add(self, obj_id, num_targets, counts):
        self.targets[obj_id] += num_targets
        for name, count in counts.items():
            self.true_positives[name][obj_id] += count

    def recalls(self, name, obj_id=None):
        """Recall per threshold of one object, or pooled over all targets when ``obj_id`` is None."""
        if obj_id is None:
            true_positives = sum(self.true_positives[name].values(), np.zeros(_shape(name)))
            targets = sum(self.targets.values())
        else:
            true_positives, targets = self.true_positives[name][obj_id], self.targets[obj_id]
        # bop_toolkit's calc_recall: 0 without targets.
        return true_positives / targets if targets else np.zeros(_shape(name))


def _vsd_errors(split, image, obj_id, estimates, gt_indices, depth, cache):
    """(E, G, len(VSD_TAUS)) VSD errors of the estimates against the ground truths."""
    model = split.model(obj_id)
    if model["faces"] is None:
        raise BopResultsError(f"{split.model_path(obj_id)}: VSD needs a mesh with faces")
    diameter = split.models_info[obj_id]["diameter"]
    # The rasteriser that draws the synthetic depth, so that a ground-truth pose scores zero error.
    render = lambda rotation, translation: render_depth(
        model["points"], model["faces"], rotation, translation, image.camera_matrix, image.width, image.height
    )
    for index in gt_indices:
        if index not in cache:
            cache[index] = render(image.rotations[index], image.translations[index])
    errors = np.empty((len(estimates), len(gt_indices), len(metrics.VSD_TAUS)))
    for row, estimate in enumerate(estimates):
        rendered = render(estimate.rotation, estimate.translation)
        for column, index in enumerate(gt_indices):
            errors[row, column] = _vsd_cropped(depth, cache[index], rendered, image.camera_matrix, diameter)
    return errors


def _vsd_cropped(depth, depth_gt, depth_est, camera_matrix, diameter):
    """VSD on the bounding box of both renders: every visibility mask lies inside it."""
    covered = (depth_gt > 0) | (depth_est > 0)
    if not covered.any():
        return np.ones(len(metrics.VSD_TAUS))
    rows, columns = np.flatnonzero(covered.any(axis=1)), np.flatnonzero(covered.any(axis=0))
    window = (slice(rows[0], rows[-1] + 1), slice(columns[0], columns[-1] + 1))
    offset = (columns[0], rows[0])
    distance = lambda image: metrics.distance_image(image[window], camera_matrix, offset)
    return metrics.vsd(distance(depth), distance(depth_gt), distance(depth_est), diameter)


def _score_target(split, image, obj_id, inst_count, estimates, depth, cache):
    """Counts of one image and object: (number of targets, true positives per metric)."""
    gt_indices = np.flatnonzero(image.obj_ids == obj_id)
    # The inst_count most visible instances are the targets (bop_toolkit, visib_gt_min = -1).
    by_visibility = gt_indices[np.argsort(-image.visible_fractions[gt_indices], kind="stable")]
    valid = np.isin(gt_indices, by_visibility[:inst_count])
    ranked = sorted(estimates, key=lambda estimate: -estimate.score)[:inst_count]
    counts = {"MSSD": np.zeros(len(metrics.MSSD_THRESHOLDS), int),
              "MSPD": np.zeros(len(metrics.MSPD_THRESHOLDS_PX), int)}  # fmt: skip
    if depth is not None:
        counts["VSD"] = np.zeros((len(metrics.VSD_TAUS), len(metrics.VSD_THRESHOLDS)), int)
    if not ranked or not len(gt_indices):
        return int(valid.sum()), counts
    rotations = np.array([estimate.rotation for estimate in ranked])
    translations = np.array([estimate.translation for estimate in ranked])
    points, symmetries = split.model(obj_id)["points"], split.symmetries(obj_id)
    shared = {"symmetric_points": split.symmetric_points(obj_id)}
    diameter = split.models_info[obj_id]["diameter"]
    gt_rotations, gt_translations = image.rotations[gt_indices], image.translations[gt_indices]
    mssd = metrics.mssd(rotations, translations, gt_rotations, gt_translations, points, symmetries,
                            **shared) / diameter  # fmt: skip
    mspd = metrics.mspd(rotations, translations, gt_rotations, gt_translations, image.camera_matrix, points,
                            symmetries, **shared) * (metrics.MSPD_REFERENCE_WIDTH_PX / image.width)  # fmt: skip
    counts["MSSD"] = metrics.match_counts(mssd, metrics.MSSD_THRESHOLDS, valid)
    counts["MSPD"] = metrics.match_counts(mspd, metrics.MSPD_THRESHOLDS_PX, valid)
    if depth is not None:
        vsd = _vsd_errors(split, image, obj_id, ranked, gt_indices, depth, cache)
        counts["VSD"] = metrics.match_counts(vsd, metrics.VSD_THRESHOLDS, valid)
    return int(valid.sum()), counts


def score_results(split, estimates, targets, vsd=None):
    """Scores estimates with the BOP19 protocol.

    Args:
        split (BopSplit): the ground truth.
        estimates (list[Estimate]): e.g. from :func:`read_results`.
        targets (dict): from :meth:`BopSplit.targets`.
        vsd (bool | None): compute VSD; None computes it when every target image has a depth image.

    Returns:
        dict: ``AR_VSD`` (None without VSD), ``AR_MSSD``, ``AR_MSPD``, ``AR`` (mean of those
        present), ``recalls`` (per metric, per threshold; VSD per τ then threshold),
        ``thresholds``, ``num_targets``, ``num_estimates`` (rows scored), ``average_time_per_image``
        (None when a row has no time) and ``per_object`` (obj_id -> the same AR keys and
        ``num_targets``).
    """
    use_vsd = all(split.images[key].depth_path for key in targets) if vsd is None else vsd
    grouped = collections.defaultdict(list)
    for estimate in estimates:
        grouped[(estimate.scene_id, estimate.im_id, estimate.obj_id)].append(estimate)
    tally, scored = _Tally(), 0
    for key in sorted(targets):
        image = split.images[key]
        depth = split.load_depth(key) if use_vsd else None
        cache = {}
        for obj_id, inst_count in sorted(targets[key].items()):
            candidates = grouped.get(key + (obj_id,), [])
            scored += min(len(candidates), inst_count)
            num_targets, counts = _score_target(split, image, obj_id, inst_count, candidates, depth, cache)
            tally.add(obj_id, num_targets, counts)
    return _summarise(tally, use_vsd, scored, estimates)


def _summarise(tally, use_vsd, scored, estimates):
    names = [name for name in METRIC_NAMES if use_vsd or name != "VSD"]
    recalls = {name: tally.recalls(name) for name in names}
    scores = _ar_keys({name: float(recalls[name].mean()) for name in names})
    per_object = {}
    for obj_id, count in sorted(tally.targets.items()):
        object_ar = {name: float(tally.recalls(name, obj_id).mean()) if count else None for name in names}
        per_object[str(obj_id)] = dict(_ar_keys(object_ar), num_targets=int(count))
    times = {(e.scene_id, e.im_id): e.time for e in estimates}
    return dict(
        scores,
        recalls={name: recalls[name].tolist() for name in names},
        thresholds={"VSD": metrics.VSD_THRESHOLDS.tolist(), "VSD_taus": metrics.VSD_TAUS.tolist(),
                    "MSSD": metrics.MSSD_THRESHOLDS.tolist(), "MSPD": metrics.MSPD_THRESHOLDS_PX.tolist()},
        num_targets=int(sum(tally.targets.values())), num_estimates=int(scored),
        average_time_per_image=float(np.mean(list(times.values()))) if times and min(times.values()) >= 0 else None,
        per_object=per_object,
    )  # fmt: skip


def _shape(name):
    if name == "VSD":
        return (len(metrics.VSD_TAUS), len(metrics.VSD_THRESHOLDS))
    return (len(metrics.MSSD_THRESHOLDS) if name == "MSSD" else len(metrics.MSPD_THRESHOLDS_PX),)


def _ar_keys(average_recalls):
    """``AR_VSD`` (None when absent), ``AR_MSSD``, ``AR_MSPD`` and ``AR``, the mean of those present."""
    present = [value for value in average_recalls.values() if value is not None]
    result = {f"AR_{name}": average_recalls.get(name) for name in METRIC_NAMES}
    result["AR"] = float(np.mean(present)) if present else None
    return result


def format_scores(scores):
    """The scores as a table: one row per object, then all targets pooled."""
    columns = ("AR_VSD", "AR_MSSD", "AR_MSPD", "AR")
    header = f"{'Object':>8} {'targets':>8} " + " ".join(f"{name:>8}" for name in columns)
    cell = lambda value: f"{'-':>8}" if value is None or not math.isfinite(value) else f"{value:8.4f}"
    lines = [header, "-" * len(header)]
    for obj_id, row in scores["per_object"].items():
        lines.append(f"{obj_id:>8} {row['num_targets']:>8} " + " ".join(cell(row[name]) for name in columns))
    lines.append("-" * len(header))
    lines.append(f"{'all':>8} {scores['num_targets']:>8} " + " ".join(cell(scores[name]) for name in columns))
    return "\n".join(lines)
