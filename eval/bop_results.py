"""BOP19 results files and their scoring against a BOP split: AR_VSD, AR_MSSD, AR_MSPD and AR.

(Over 600 lines on purpose: the split reader, the CSV reader/writer and the scorer share the
``Estimate``/``BopImage`` records and the checks that tie a line to the split; the three sections
below keep them apart, and the pure per-pose errors live in ``eval/bop_metrics.py``.)

The results file is the BOP Challenge 2019 CSV (``docs/bop_challenge_2019.md`` of bop_toolkit)::

    scene_id,im_id,obj_id,score,R,t,time
    2,3,1,0.93,r11 r12 r13 r21 r22 r23 r31 r32 r33,tx ty tz,0.051

``R`` row-major model to camera, ``t`` in mm, ``time`` the seconds spent on the whole image
(the same on every row of one image). :func:`read_results` checks every line and raises
:class:`BopResultsError` naming the file and the line; :func:`score_results` evaluates the
estimates with the BOP19 protocol of bop_toolkit's ``scripts/eval_bop19_pose.py``:

- the targets come from ``test_targets_bop19.json`` (or another file); without one, every
  ground-truth instance with ``visib_fract > 0`` is a target;
- per image and object only the ``inst_count`` best-scored estimates count, estimates of objects
  that are not targets there are dropped, and the ``inst_count`` most visible instances are the
  ones to be found (``visib_gt_min = -1``);
- recalls are pooled over all targets (not averaged over objects).

VSD needs ``depth/`` images for every target image; without them ``AR_VSD`` is None and AR is the
mean of MSSD and MSPD.

Example:
    >>> split = BopSplit("data/lmo", "test")  # doctest: +SKIP
    >>> estimates = read_results("efficientpose_lmo-test.csv", split)  # doctest: +SKIP
    >>> scores = score_results(split, estimates, split.targets())  # doctest: +SKIP
    >>> print(format_scores(scores))  # doctest: +SKIP
"""
import collections
import dataclasses
import functools
import json
import math
import os
import warnings

import cv2
import numpy as np

from eval import bop_metrics
from generators.object_models import ModelFileError, load_models_info, load_ply

RESULTS_HEADER = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")
TARGETS_FILENAME = "test_targets_bop19.json"
EVALUATION_MODELS_FOLDER = "models_eval"
# bop_toolkit refuses an image whose rows' times differ by more than this (seconds).
TIME_TOLERANCE_S = 0.001
# A CSV whose every ||t|| is below this was almost surely written in metres, not mm.
METRES_WARNING_NORM = 10.0
# R must be orthonormal with determinant 1 up to this. Loose on purpose: LM-O's own ground truth
# has rotations with det = 1.0137 (max |RᵀR - I| = 0.0094); a reflection, a scaled or a garbled
# matrix is still far outside.
ROTATION_TOLERANCE = 0.05
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif")
METRIC_NAMES = ("VSD", "MSSD", "MSPD")


class BopResultsError(ValueError):
    """A results, targets or dataset file that cannot be scored; the message names file and line."""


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


@dataclasses.dataclass
class BopImage:
    """Ground truth and camera of one test image.

    Attributes:
        scene_id (int): scene id.
        im_id (int): image id.
        camera_matrix (np.ndarray): (3, 3).
        width (int): image width in pixels.
        height (int): image height in pixels.
        obj_ids (np.ndarray): (G,) object id per ground-truth instance.
        rotations (np.ndarray): (G, 3, 3).
        translations (np.ndarray): (G, 3) mm.
        visible_fractions (np.ndarray): (G,) ``visib_fract`` (1 without ``scene_gt_info.json``).
        depth_path (str | None): the depth image, None when the split has none.
        depth_scale (float): mm per depth unit.
    """

    scene_id: int
    im_id: int
    camera_matrix: np.ndarray
    width: int
    height: int
    obj_ids: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    visible_fractions: np.ndarray
    depth_path: str = None
    depth_scale: float = 1.0


# --------------------------------------------------------------------------------------------
# Dataset
# --------------------------------------------------------------------------------------------


def _read_json(path, what):
    if not os.path.isfile(path):
        raise BopResultsError(f"{path}: {what} not found")
    with open(path, encoding="utf-8") as file:
        try:
            return json.load(file)
        except json.JSONDecodeError as error:
            raise BopResultsError(f"{path}: malformed JSON ({error})") from error


def _int_key(path, key):
    try:
        return int(key)
    except (TypeError, ValueError):
        raise BopResultsError(f"{path}: image id {key!r} is not an integer") from None


def _numbers(entry, key, count, path, context):
    try:
        values = np.asarray(entry[key], dtype=np.float64).reshape(-1)
    except (KeyError, TypeError, ValueError):
        raise BopResultsError(f"{path}: {context}: field '{key}' missing or not numeric") from None
    if values.size != count or not np.all(np.isfinite(values)):
        raise BopResultsError(f"{path}: {context}: field '{key}' must be {count} finite numbers")
    return values


class BopSplit:
    """The ground truth of one BOP split, its cameras, depth images and object models.

    Args:
        root (str): the BOP dataset folder (``models/``, ``camera.json``, the split folders); the
            models and ``models_info.json`` come from ``models_eval/`` when it exists, as in
            bop_toolkit, else from ``models/``.
        split (str): the split folder, e.g. ``"test"``.

    Raises:
        BopResultsError: a missing or malformed file (the message names it).
    """

    def __init__(self, root, split="test"):
        self.root, self.split = os.fspath(root), split
        self.split_dir = os.path.join(self.root, split)
        if not os.path.isdir(self.split_dir):
            raise BopResultsError(f"{self.split_dir}: split folder not found")
        # bop_toolkit scores with the evaluation models (uniformly resampled) when a dataset has them.
        evaluation_models = os.path.join(self.root, EVALUATION_MODELS_FOLDER)
        self.models_dir = evaluation_models if os.path.isdir(evaluation_models) else os.path.join(self.root, "models")
        self.models_info_path = os.path.join(self.models_dir, "models_info.json")
        try:
            self.models_info = load_models_info(self.models_info_path)
        except (FileNotFoundError, ModelFileError) as error:
            raise BopResultsError(str(error)) from error
        camera_path = os.path.join(self.root, "camera.json")
        self.camera = _read_json(camera_path, "camera file") if os.path.isfile(camera_path) else {}
        self.images = {}
        for scene in sorted(os.listdir(self.split_dir)):
            scene_dir = os.path.join(self.split_dir, scene)
            if os.path.isfile(os.path.join(scene_dir, "scene_gt.json")):
                self._read_scene(scene_dir, _int_key(scene_dir, scene))
        if not self.images:
            raise BopResultsError(f"{self.split_dir}: no scene folder with scene_gt.json")
        self._models = {}
        self._symmetries = {}
        self._symmetric_points = {}

    def _read_scene(self, scene_dir, scene_id):
        gt_path = os.path.join(scene_dir, "scene_gt.json")
        camera_path = os.path.join(scene_dir, "scene_camera.json")
        info_path = os.path.join(scene_dir, "scene_gt_info.json")
        scene_gt, scene_camera = _read_json(gt_path, "ground truth"), _read_json(camera_path, "camera file")
        scene_info = _read_json(info_path, "ground-truth info") if os.path.isfile(info_path) else {}
        width, height = self._image_size(scene_dir)
        for key, entries in scene_gt.items():
            im_id = _int_key(gt_path, key)
            context = f"image {im_id}"
            if key not in scene_camera:
                raise BopResultsError(f"{camera_path}: {context}: missing entry")
            camera = scene_camera[key]
            rotations = [_numbers(e, "cam_R_m2c", 9, gt_path, context).reshape(3, 3) for e in entries]
            translations = [_numbers(e, "cam_t_m2c", 3, gt_path, context) for e in entries]
            infos = scene_info.get(key, [{"visib_fract": 1.0}] * len(entries))
            if len(infos) != len(entries):
                raise BopResultsError(f"{info_path}: {context}: {len(infos)} entries for {len(entries)} instances")
            depth_path = os.path.join(scene_dir, "depth", f"{im_id:06d}.png")
            self.images[(scene_id, im_id)] = BopImage(
                scene_id=scene_id, im_id=im_id,
                camera_matrix=_numbers(camera, "cam_K", 9, camera_path, context).reshape(3, 3),
                width=width, height=height,
                obj_ids=np.array([int(e["obj_id"]) for e in entries], dtype=np.int64),
                rotations=np.array(rotations).reshape(-1, 3, 3), translations=np.array(translations).reshape(-1, 3),
                visible_fractions=np.array([float(info.get("visib_fract", 1.0)) for info in infos]),
                depth_path=depth_path if os.path.isfile(depth_path) else None,
                depth_scale=float(camera.get("depth_scale", self.camera.get("depth_scale", 1.0))),
            )  # fmt: skip

    def _image_size(self, scene_dir):
        """(width, height) from camera.json, else from the scene's first image."""
        if "width" in self.camera and "height" in self.camera:
            return int(self.camera["width"]), int(self.camera["height"])
        for folder in ("rgb", "gray", "depth"):
            names = sorted(os.listdir(os.path.join(scene_dir, folder))) if os.path.isdir(
                os.path.join(scene_dir, folder)) else []  # fmt: skip
            for name in names:
                if name.lower().endswith(IMAGE_EXTENSIONS):
                    image = cv2.imread(os.path.join(scene_dir, folder, name), cv2.IMREAD_UNCHANGED)
                    if image is not None:
                        return image.shape[1], image.shape[0]
        raise BopResultsError(f"{scene_dir}: image size unknown (no width/height in camera.json and no image)")

    @property
    def has_depth(self):
        """Every image has a depth image (VSD is computed)."""
        return all(image.depth_path for image in self.images.values())

    def load_depth(self, key):
        """Depth of image ``key`` = (scene_id, im_id) in mm, 0 where missing."""
        image = self.images[key]
        depth = cv2.imread(image.depth_path, cv2.IMREAD_UNCHANGED)
        if depth is None or depth.ndim != 2:
            raise BopResultsError(f"{image.depth_path}: not a single-channel depth image")
        return depth.astype(np.float64) * image.depth_scale

    def model(self, obj_id):
        """``load_ply`` of the object's model (points in mm, faces), read once."""
        if obj_id not in self._models:
            path = self.model_path(obj_id)
            try:
                self._models[obj_id] = load_ply(path)
            except (FileNotFoundError, ModelFileError) as error:
                raise BopResultsError(str(error)) from error
        return self._models[obj_id]

    def model_path(self, obj_id):
        """The object's PLY file in :attr:`models_dir`."""
        return os.path.join(self.models_dir, f"obj_{obj_id:06d}.ply")

    def symmetries(self, obj_id):
        """:func:`eval.bop_metrics.symmetry_transformations` of the object, computed once."""
        if obj_id not in self._symmetries:
            self._symmetries[obj_id] = bop_metrics.symmetry_transformations(self.models_info[obj_id])
        return self._symmetries[obj_id]

    def symmetric_points(self, obj_id):
        """:func:`eval.bop_metrics.symmetric_model_points` of the object, computed once."""
        if obj_id not in self._symmetric_points:
            self._symmetric_points[obj_id] = bop_metrics.symmetric_model_points(
                self.model(obj_id)["points"], self.symmetries(obj_id)
            )
        return self._symmetric_points[obj_id]

    def targets(self, path=None):
        """The BOP19 targets: ``path``, else the root's ``test_targets_bop19.json``, else all visible.

        Args:
            path (str | None): a targets file (JSON list of ``scene_id``, ``im_id``, ``obj_id``,
                ``inst_count``).

        Returns:
            dict: (scene_id, im_id) -> {obj_id: inst_count}, only images of this split.

        Raises:
            BopResultsError: a malformed entry, an object absent from models_info.json, or an
                image that is not in the split (the message names the file and the entry).
        """
        if path is None and os.path.isfile(os.path.join(self.root, TARGETS_FILENAME)):
            path = os.path.join(self.root, TARGETS_FILENAME)
        if path is None:
            return self._visible_targets()
        entries = _read_json(path, "targets file")
        if not isinstance(entries, list):
            raise BopResultsError(f"{path}: expected a list of targets")
        targets = collections.defaultdict(dict)
        for index, entry in enumerate(entries):
            try:
                key = (int(entry["scene_id"]), int(entry["im_id"]))
                obj_id, count = int(entry["obj_id"]), int(entry["inst_count"])
            except (KeyError, TypeError, ValueError):
                raise BopResultsError(
                    f"{path}: entry {index}: needs integer scene_id, im_id, obj_id and inst_count ({entry!r})"
                ) from None
            if key not in self.images:
                raise BopResultsError(f"{path}: entry {index}: scene {key[0]} image {key[1]} is not in {self.split_dir}")
            if obj_id not in self.models_info:
                raise BopResultsError(f"{path}: entry {index}: obj_id {obj_id} is not in {self.models_info_path}")
            targets[key][obj_id] = count
        return dict(targets)

    def _visible_targets(self):
        targets = {}
        for key, image in self.images.items():
            visible = image.obj_ids[image.visible_fractions > 0]
            ids, counts = np.unique(visible, return_counts=True)
            if len(ids):
                targets[key] = {int(i): int(c) for i, c in zip(ids, counts)}
        return targets


# --------------------------------------------------------------------------------------------
# Results files
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Scoring
# --------------------------------------------------------------------------------------------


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
    import synthesize  # the project's z-buffer rasteriser; deferred: only VSD needs it

    model = split.model(obj_id)
    if model["faces"] is None:
        raise BopResultsError(f"{split.model_path(obj_id)}: VSD needs a mesh with faces")
    diameter = split.models_info[obj_id]["diameter"]
    render = lambda rotation, translation: synthesize.render_depth(
        model["points"], model["faces"], rotation, translation, image.camera_matrix, image.width, image.height
    )
    for index in gt_indices:
        if index not in cache:
            cache[index] = render(image.rotations[index], image.translations[index])
    errors = np.empty((len(estimates), len(gt_indices), len(bop_metrics.VSD_TAUS)))
    for row, estimate in enumerate(estimates):
        rendered = render(estimate.rotation, estimate.translation)
        for column, index in enumerate(gt_indices):
            errors[row, column] = _vsd_cropped(depth, cache[index], rendered, image.camera_matrix, diameter)
    return errors


def _vsd_cropped(depth, depth_gt, depth_est, camera_matrix, diameter):
    """VSD on the bounding box of both renders: every visibility mask lies inside it."""
    covered = (depth_gt > 0) | (depth_est > 0)
    if not covered.any():
        return np.ones(len(bop_metrics.VSD_TAUS))
    rows, columns = np.flatnonzero(covered.any(axis=1)), np.flatnonzero(covered.any(axis=0))
    window = (slice(rows[0], rows[-1] + 1), slice(columns[0], columns[-1] + 1))
    offset = (columns[0], rows[0])
    distance = lambda image: bop_metrics.distance_image(image[window], camera_matrix, offset)
    return bop_metrics.vsd(distance(depth), distance(depth_gt), distance(depth_est), diameter)


def _score_target(split, image, obj_id, inst_count, estimates, depth, cache):
    """Counts of one image and object: (number of targets, true positives per metric)."""
    gt_indices = np.flatnonzero(image.obj_ids == obj_id)
    # The inst_count most visible instances are the targets (bop_toolkit, visib_gt_min = -1).
    by_visibility = gt_indices[np.argsort(-image.visible_fractions[gt_indices], kind="stable")]
    valid = np.isin(gt_indices, by_visibility[:inst_count])
    ranked = sorted(estimates, key=lambda estimate: -estimate.score)[:inst_count]
    counts = {"MSSD": np.zeros(len(bop_metrics.MSSD_THRESHOLDS), int),
              "MSPD": np.zeros(len(bop_metrics.MSPD_THRESHOLDS_PX), int)}  # fmt: skip
    if depth is not None:
        counts["VSD"] = np.zeros((len(bop_metrics.VSD_TAUS), len(bop_metrics.VSD_THRESHOLDS)), int)
    if not ranked or not len(gt_indices):
        return int(valid.sum()), counts
    rotations = np.array([estimate.rotation for estimate in ranked])
    translations = np.array([estimate.translation for estimate in ranked])
    points, symmetries = split.model(obj_id)["points"], split.symmetries(obj_id)
    shared = {"symmetric_points": split.symmetric_points(obj_id)}
    diameter = split.models_info[obj_id]["diameter"]
    gt_rotations, gt_translations = image.rotations[gt_indices], image.translations[gt_indices]
    mssd = bop_metrics.mssd(rotations, translations, gt_rotations, gt_translations, points, symmetries,
                            **shared) / diameter  # fmt: skip
    mspd = bop_metrics.mspd(rotations, translations, gt_rotations, gt_translations, image.camera_matrix, points,
                            symmetries, **shared) * (bop_metrics.MSPD_REFERENCE_WIDTH_PX / image.width)  # fmt: skip
    counts["MSSD"] = bop_metrics.match_counts(mssd, bop_metrics.MSSD_THRESHOLDS, valid)
    counts["MSPD"] = bop_metrics.match_counts(mspd, bop_metrics.MSPD_THRESHOLDS_PX, valid)
    if depth is not None:
        vsd = _vsd_errors(split, image, obj_id, ranked, gt_indices, depth, cache)
        counts["VSD"] = bop_metrics.match_counts(vsd, bop_metrics.VSD_THRESHOLDS, valid)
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
        thresholds={"VSD": bop_metrics.VSD_THRESHOLDS.tolist(), "VSD_taus": bop_metrics.VSD_TAUS.tolist(),
                    "MSSD": bop_metrics.MSSD_THRESHOLDS.tolist(), "MSPD": bop_metrics.MSPD_THRESHOLDS_PX.tolist()},
        num_targets=int(sum(tally.targets.values())), num_estimates=int(scored),
        average_time_per_image=float(np.mean(list(times.values()))) if times and min(times.values()) >= 0 else None,
        per_object=per_object,
    )  # fmt: skip


def _shape(name):
    if name == "VSD":
        return (len(bop_metrics.VSD_TAUS), len(bop_metrics.VSD_THRESHOLDS))
    return (len(bop_metrics.MSSD_THRESHOLDS) if name == "MSSD" else len(bop_metrics.MSPD_THRESHOLDS_PX),)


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
