"""The ground truth of one BOP split for the BOP19 scorer: images, cameras, depth, models, targets.

The scene files are read by the project's one BOP scene reader (``generators.io.bop_scene``);
this module adds what scoring needs on top: the image size and depth images, the evaluation
models and their symmetries (read once per object), and the BOP19 targets.

Example:
    >>> split = BopSplit("data/lmo", "test")  # doctest: +SKIP
    >>> targets = split.targets()  # doctest: +SKIP
"""
import collections
import dataclasses
import json
import os

import cv2
import numpy as np

from eval.bop import metrics
from generators.files import DatasetError
from generators.io import bop_scene
from generators.object_models import ModelFileError, load_models_info, load_ply

TARGETS_FILENAME = "test_targets_bop19.json"
EVALUATION_MODELS_FOLDER = "models_eval"
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif")


class BopResultsError(ValueError):
    """A results, targets or dataset file that cannot be scored; the message names file and line."""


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
            if os.path.isfile(os.path.join(scene_dir, bop_scene.SCENE_GT_FILE)):
                self._read_scene(scene_dir, _int_key(scene_dir, scene))
        if not self.images:
            raise BopResultsError(f"{self.split_dir}: no scene folder with scene_gt.json")
        self._models = {}
        self._symmetries = {}
        self._symmetric_points = {}

    def _read_scene(self, scene_dir, scene_id):
        try:
            scene = bop_scene.read_scene(scene_dir)
        except (FileNotFoundError, DatasetError) as error:
            raise BopResultsError(str(error)) from error
        width, height = self._image_size(scene_dir)
        default_depth_scale = float(self.camera.get("depth_scale", 1.0))
        for im_id, image in scene.items():
            count = len(image.instances)
            depth_path = os.path.join(scene_dir, "depth", f"{im_id:06d}.png")
            self.images[(scene_id, im_id)] = BopImage(
                scene_id=scene_id, im_id=im_id, camera_matrix=image.camera.camera_matrix, width=width, height=height,
                obj_ids=np.array([instance.obj_id for instance in image.instances], dtype=np.int64),
                rotations=np.array([instance.rotation for instance in image.instances]).reshape(-1, 3, 3),
                translations=np.array([instance.translation for instance in image.instances]).reshape(-1, 3),
                visible_fractions=np.ones(count) if image.visible_fractions is None else image.visible_fractions,
                depth_path=depth_path if os.path.isfile(depth_path) else None,
                depth_scale=default_depth_scale if image.camera.depth_scale is None else image.camera.depth_scale,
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
        """:func:`eval.metrics.symmetry_transformations` of the object, computed once."""
        if obj_id not in self._symmetries:
            self._symmetries[obj_id] = metrics.symmetry_transformations(self.models_info[obj_id])
        return self._symmetries[obj_id]

    def symmetric_points(self, obj_id):
        """:func:`eval.metrics.symmetric_model_points` of the object, computed once."""
        if obj_id not in self._symmetric_points:
            self._symmetric_points[obj_id] = metrics.symmetric_model_points(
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

