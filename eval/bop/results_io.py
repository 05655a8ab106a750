"""BOP19 results files: the CSV a method writes, read back with every line checked.

The results file is the BOP Challenge 2019 CSV (``docs/bop_challenge_2019.md`` of bop_toolkit)::

    scene_id,im_id,obj_id,score,R,t,time
    2,3,1,0.93,r11 r12 r13 r21 r22 r23 r31 r32 r33,tx ty tz,0.051

``R`` row-major model to camera, ``t`` in mm, ``time`` the seconds spent on the whole image
(the same on every row of one image). :func:`read_results` checks every line and raises
:class:`eval.bop.split.BopResultsError` naming the file and the line;
:func:`estimates_from_predictions` turns a model's detections into rows.

Example:
    >>> write_results("efficientpose_lmo-test.csv", estimates)  # doctest: +SKIP
    >>> estimates = read_results("efficientpose_lmo-test.csv", BopSplit("data/lmo", "test"))  # doctest: +SKIP
"""
import collections
import dataclasses
import os
import warnings

import numpy as np

from eval.bop.split import BopResultsError

RESULTS_HEADER = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")
# bop_toolkit refuses an image whose rows' times differ by more than this (seconds).
TIME_TOLERANCE_S = 0.001
# A CSV whose every ||t|| is below this was almost surely written in metres, not mm.
METRES_WARNING_NORM = 10.0
# R must be orthonormal with determinant 1 up to this. Loose on purpose: LM-O's own ground truth
# has rotations with det = 1.0137 (max |RᵀR - I| = 0.0094); a reflection, a scaled or a garbled
# matrix is still far outside.
ROTATION_TOLERANCE = 0.05


@dataclasses.dataclass
class Estimate:
    """One row of a results file.

    Attributes:
        scene_id (int): BOP scene id.
        im_id (int): image id within the scene.
        obj_id (int): BOP object id.
        score (float): confidence; higher is better.
        rotation (np.ndarray): (3, 3) model to camera.
        translation (np.ndarray): (3,) mm.
        time (float): seconds for the whole image, -1 when unknown.
        line (int): line in the file (1 is the header), 0 when not read from a file.
    """

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    rotation: np.ndarray
    translation: np.ndarray
    time: float = -1.0
    line: int = 0



def results_filename(method, dataset, split):
    """BOP's ``METHOD_DATASET-SPLIT.csv`` (method and dataset without ``_`` or ``-``)."""
    clean = lambda name: name.replace("_", "").replace("-", "")
    return f"{clean(method)}_{clean(dataset)}-{split}.csv"


def _format(values):
    return " ".join(f"{float(value):.9g}" for value in np.asarray(values).reshape(-1))


def write_results(path, estimates):
    """Writes estimates as a BOP19 CSV (``t`` in mm, ``R`` row-major).

    Args:
        path (str): output file.
        estimates (Iterable[Estimate]): the rows.
    """
    lines = [",".join(RESULTS_HEADER)]
    for estimate in estimates:
        lines.append(
            f"{estimate.scene_id},{estimate.im_id},{estimate.obj_id},{float(estimate.score):.9g},"
            f"{_format(estimate.rotation)},{_format(estimate.translation)},{float(estimate.time):.6f}"
        )
    with open(path, "w", encoding="utf-8", newline="\n") as file:
        file.write("\n".join(lines) + "\n")


def _parse_line(path, number, text):
    fields = text.split(",")
    where = f"{path}: line {number}"
    if len(fields) != len(RESULTS_HEADER):
        raise BopResultsError(f"{where}: {len(fields)} comma-separated fields, expected {len(RESULTS_HEADER)}")
    try:
        scene_id, im_id, obj_id = (int(field) for field in fields[:3])
    except ValueError:
        raise BopResultsError(f"{where}: scene_id, im_id and obj_id must be integers ({','.join(fields[:3])})") from None
    values = {}
    for name, field, count in (("score", fields[3], 1), ("R", fields[4], 9), ("t", fields[5], 3), ("time", fields[6], 1)):
        try:
            numbers = np.array([float(item) for item in field.split()], dtype=np.float64)
        except ValueError:
            raise BopResultsError(f"{where}: field {name} is not numeric ({field.strip()!r})") from None
        if numbers.size != count or not np.all(np.isfinite(numbers)):
            raise BopResultsError(f"{where}: field {name} must be {count} finite number{'s' if count > 1 else ''}, "
                                  f"got {numbers.size} ({field.strip()!r})")  # fmt: skip
        values[name] = numbers
    rotation = values["R"].reshape(3, 3)
    orthogonality = np.abs(rotation.T @ rotation - np.eye(3)).max()
    determinant = np.linalg.det(rotation)
    if orthogonality > ROTATION_TOLERANCE or abs(determinant - 1.0) > ROTATION_TOLERANCE:
        raise BopResultsError(
            f"{where}: field R is not a rotation (max |RᵀR - I| = {orthogonality:.3g}, det = {determinant:.3g})"
        )
    return Estimate(scene_id, im_id, obj_id, float(values["score"][0]), rotation, values["t"],
                    float(values["time"][0]), number)  # fmt: skip


def read_results(path, split=None):
    """Reads and checks a BOP19 results CSV.

    Args:
        path (str): the CSV.
        split (BopSplit | None): when given, every obj_id must be in its models_info.json and
            every image in the split.

    Returns:
        list[Estimate]

    Raises:
        BopResultsError: a wrong header, a row without 7 fields, a non-numeric field, an R
            that is not 9 numbers or not a rotation, an unknown obj_id, an image not in the
            split, or rows of one image with different times. The message names the file and
            the line.

    Warns:
        UserWarning: every ``||t||`` is below ``METRES_WARNING_NORM`` (t in metres, not mm).
    """
    if not os.path.isfile(path):
        raise BopResultsError(f"{path}: results file not found")
    with open(path, encoding="utf-8-sig") as file:
        lines = file.read().splitlines()
    header = tuple(field.strip() for field in lines[0].split(",")) if lines else ()
    if header != RESULTS_HEADER:
        raise BopResultsError(f"{path}: line 1: header must be {','.join(RESULTS_HEADER)}, got {','.join(header)!r}")
    estimates, first_time = [], {}
    for number, text in enumerate(lines[1:], start=2):
        if not text.strip():
            continue
        estimate = _parse_line(path, number, text)
        _check_against_split(path, estimate, split)
        key = (estimate.scene_id, estimate.im_id)
        line, time = first_time.setdefault(key, (number, estimate.time))
        if abs(time - estimate.time) > TIME_TOLERANCE_S:
            raise BopResultsError(
                f"{path}: line {number}: time {estimate.time:g} differs from {time:g} on line {line} "
                f"(scene {key[0]}, image {key[1]}); time is per image, the same on each of its rows"
            )
        estimates.append(estimate)
    if estimates and max(np.linalg.norm(e.translation) for e in estimates) < METRES_WARNING_NORM:
        warnings.warn(f"{path}: every t is shorter than {METRES_WARNING_NORM:g}; BOP wants t in mm, "
                      "these look like metres", stacklevel=2)  # fmt: skip
    return estimates


def _check_against_split(path, estimate, split):
    if split is None:
        return
    where = f"{path}: line {estimate.line}"
    if estimate.obj_id not in split.models_info:
        raise BopResultsError(f"{where}: obj_id {estimate.obj_id} is not in {split.models_info_path}")
    if (estimate.scene_id, estimate.im_id) not in split.images:
        raise BopResultsError(
            f"{where}: scene {estimate.scene_id} image {estimate.im_id} is not in the split {split.split_dir}"
        )


def ground_truth_estimates(split, targets=None, time=-1.0):
    """The ground truth as estimates (score 1): what a perfect method would write.

    Args:
        split (BopSplit): the split.
        targets (dict | None): from :meth:`BopSplit.targets`; only target objects are written.
        time (float): the ``time`` of every row.

    Returns:
        list[Estimate]
    """
    estimates = []
    for key, image in split.images.items():
        wanted = None if targets is None else targets.get(key, {})
        for obj_id, rotation, translation in zip(image.obj_ids, image.rotations, image.translations):
            if wanted is None or int(obj_id) in wanted:
                estimates.append(Estimate(key[0], key[1], int(obj_id), 1.0, rotation, translation, time))
    return estimates


def image_key(image_path):
    """(scene_id, im_id) of ``<split>/<scene>/rgb/IIIIII.png``, the BOP layout."""
    path = os.path.normpath(os.fspath(image_path))
    try:
        return int(os.path.basename(os.path.dirname(os.path.dirname(path)))), int(os.path.splitext(os.path.basename(path))[0])
    except ValueError:
        raise BopResultsError(f"{image_path}: not a BOP image path <split>/<scene>/rgb/<im_id>.png") from None


def estimates_from_predictions(keys, predictions, times, label_to_object_id, targets=None):
    """A model's detections as BOP19 estimates.

    Args:
        keys (list[tuple[int, int]]): (scene_id, im_id) per image.
        predictions (list[dict]): per image ``scores`` (D,), ``labels`` (D,; -1 is padding),
            ``rotations`` (D, 3, 3) matrices and ``translations`` (D, 3) in mm.
        times (list[float]): seconds per image, from the loaded image to the final poses.
        label_to_object_id (callable): class index -> BOP object id.
        targets (dict | None): from :meth:`BopSplit.targets`; when given, only target objects are
            kept, at most ``inst_count`` per object (the best-scored; the others would not count).

    Returns:
        list[Estimate]
    """
    estimates = []
    for key, prediction, seconds in zip(keys, predictions, times):
        kept = collections.Counter()
        wanted = None if targets is None else targets.get(key, {})
        for index in np.argsort(-np.asarray(prediction["scores"], dtype=np.float64), kind="stable"):
            label = int(prediction["labels"][index])
            if label < 0:
                continue
            obj_id = int(label_to_object_id(label))
            if wanted is not None and kept[obj_id] >= wanted.get(obj_id, 0):
                continue
            kept[obj_id] += 1
            estimates.append(Estimate(key[0], key[1], obj_id, float(prediction["scores"][index]),
                                      np.asarray(prediction["rotations"][index], dtype=np.float64).reshape(3, 3),
                                      np.asarray(prediction["translations"][index], dtype=np.float64).reshape(3),
                                      float(seconds)))  # fmt: skip
    return estimates

