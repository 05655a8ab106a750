"""The dataset base class: preprocessing, augmentation and anchor targets shared by all readers.

A reader (``linemod.py``, ``occlusion.py``, ``bop.py``) parses its on-disk layout and implements
``load_image``, ``load_mask``, ``load_camera_matrix``, ``_read_annotations`` and ``size``; this
module turns a sample into network inputs and targets (docs/CONVENTIONS.md). The image and camera
preprocessing is ``core.preprocessing``'s, the one copy inference and evaluation use too.

Example:
    >>> from generators.linemod import LinemodGenerator  # doctest: +SKIP
    >>> generator = LinemodGenerator("Linemod_preprocessed", object_id=1, phi=0)  # doctest: +SKIP
    >>> inputs, targets = generator[0]  # doctest: +SKIP
    >>> inputs["image"].shape, targets["transformation"].shape  # doctest: +SKIP
    ((1, 512, 512, 3), (1, 49104, 11))
"""
import math
import os
import warnings

import keras
import numpy as np

from augmentor.color import ColorAugmenter
from augmentor.six_dof import augment_6dof
from core import anchors as anchor_lib
from core import geometry
from core.geometry import DEFAULT_TRANSLATION_SCALE
from core.preprocessing import (  # noqa: F401  (the one preprocessing, also reached from here)
    PAD_PIXEL,
    camera_parameters_vector,
    pad_image,
    preprocess_image,
    resize_image,
)
from core.run_config import resolve_input_size
from generators.files import (  # noqa: F401  (DatasetError and the Linemod names: part of this module's API)
    LINEMOD_OBJECT_NAMES,
    LINEMOD_SYMMETRIC_OBJECTS,
    DatasetError,
    _model_points,
    boxes_from_mask,
    linemod_name,
)
from generators.object_models import (
    DEFAULT_NUM_MODEL_POINTS,
)

# 6D augmentation ranges (Bukschat & Vetter 2020, Sec. 3.5): rotation in degrees, image scale.
ROTATION_RANGE_DEGREES = (0.0, 360.0)
SCALE_RANGE = (0.7, 1.3)
TARGET_KEYS = ("classification", "regression", "transformation")
# The annotation boxes are exclusive (x2, y2 one past the last pixel, ``boxes_from_mask``); the
# original's are the mask's [min col, min row, max col, max row], inclusive, and its anchor targets
# (IoU with the +1 pixel convention, box deltas) are computed from those. compute_targets subtracts
# this before scaling to the network input.
EXCLUSIVE_TO_INCLUSIVE_BOX = np.array([0.0, 0.0, 1.0, 1.0])


def input_boxes(bboxes, image_scale):
    """The boxes the anchor targets are computed from: exclusive original-image boxes (N, 4) to
    inclusive network-input pixels, float64 (compute_targets; training.coverage's report)."""
    return (np.asarray(bboxes, dtype=np.float64).reshape(-1, 4) - EXCLUSIVE_TO_INCLUSIVE_BOX) * image_scale

# --------------------------------------------------------------------------------------------
# Preprocessing shared with inference
# --------------------------------------------------------------------------------------------


def project_centers(translations, camera_matrix):
    """2D object centres c = K t / t_z, in pixels of the image K belongs to.

    Args:
        translations (np.ndarray): (N, 3).
        camera_matrix (np.ndarray): (3, 3).

    Returns:
        np.ndarray: (N, 2) float64.
    """
    homogeneous = np.asarray(translations, dtype=np.float64).reshape(-1, 3) @ np.asarray(camera_matrix).T
    return homogeneous[:, :2] / homogeneous[:, 2:3]


# --------------------------------------------------------------------------------------------
# The base dataset
# --------------------------------------------------------------------------------------------


def collate(samples):
    """(inputs, targets) of a batch from :meth:`Generator.load_sample` results."""
    inputs = {name: np.stack([sample[name] for sample in samples]) for name in ("image", "camera_parameters")}
    targets = {key: np.stack([sample["targets"][key] for sample in samples]) for key in TARGET_KEYS}
    return inputs, targets


class Generator(keras.utils.PyDataset):
    """Base EfficientPose dataset: images, camera inputs and per-anchor targets in batches.

    Subclasses parse a layout, call :meth:`_register_objects`, and implement ``size``,
    ``load_image``, ``load_mask``, ``load_camera_matrix`` and ``_read_annotations`` (a dict with
    ``labels``, ``rotations`` (axis-angle), ``translations`` and ``mask_values``, the value or
    channel of each object in ``load_mask``).

    Args:
        train (bool): training split; also the default of both augmentation switches and of
            shuffling, and makes an empty object mask an error.
        batch_size (int): images per batch.
        phi (int | None): EfficientPose φ; chooses the input size from ``model.PHI_PARAMETERS``.
        input_size (int | None): explicit square input size; overrides ``phi``.
        six_dof_augmentation (bool | None): rotate/scale image and pose (default: ``train``).
        color_augmentation (bool | None): RandAugment colour ops (default: ``train``).
        shuffle (bool | None): reshuffle the images every epoch (default: ``train``).
        seed (int): makes shuffling and augmentation reproducible; each sample's random
            stream derives from (seed, epoch, image index), so workers agree.
        num_model_points (int): model points per object for the loss and metrics (paper: 500).
        symmetric_objects (Iterable[int] | None): object ids treated as symmetric; None uses the
            reader's default.
        translation_scale (float): dataset units per network depth unit.
        workers (int): PyDataset workers.
        use_multiprocessing (bool): PyDataset multiprocessing.
        max_queue_size (int): PyDataset queue size.
    """

    def __init__(
        self,
        train=True,
        batch_size=1,
        phi=0,
        input_size=None,
        six_dof_augmentation=None,
        color_augmentation=None,
        shuffle=None,
        seed=0,
        num_model_points=DEFAULT_NUM_MODEL_POINTS,
        symmetric_objects=None,
        translation_scale=DEFAULT_TRANSLATION_SCALE,
        workers=1,
        use_multiprocessing=False,
        max_queue_size=10,
    ):
        super().__init__(workers=workers, use_multiprocessing=use_multiprocessing, max_queue_size=max_queue_size)
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.train = bool(train)
        self.batch_size = int(batch_size)
        self.phi = phi
        self.input_size = resolve_input_size(phi, input_size)
        self.six_dof_augmentation = self.train if six_dof_augmentation is None else bool(six_dof_augmentation)
        self.color_augmentation = self.train if color_augmentation is None else bool(color_augmentation)
        self.shuffle = self.train if shuffle is None else bool(shuffle)
        self.seed = int(seed)
        self.num_model_points = int(num_model_points)
        self.translation_scale = float(translation_scale)
        self._symmetric_objects_argument = symmetric_objects
        self.anchors, self.translation_anchors = anchor_lib.anchors_for_shape((self.input_size, self.input_size))
        self.color_augmenter = ColorAugmenter()
        self.epoch = 0
        self._order = None

    # === Object registry ===

    def _register_objects(self, object_ids, class_names, models_info, model_paths, default_symmetric):
        """Builds the label <-> object id maps, model points, diameters and symmetry flags.

        Args:
            object_ids (list[int]): dataset object ids; label k is ``sorted(object_ids)[k]``.
            class_names (dict[int, str]): name per object id.
            models_info (dict[int, dict]): ``models_info`` entry per object id.
            model_paths (dict[int, str]): PLY file per object id.
            default_symmetric (Iterable[int]): symmetric object ids when the caller gave none.
        """
        self.object_ids = sorted(int(object_id) for object_id in object_ids)
        self._object_id_to_label = {object_id: label for label, object_id in enumerate(self.object_ids)}
        self.class_names = [class_names[object_id] for object_id in self.object_ids]
        symmetric = self._symmetric_objects_argument
        symmetric_ids = set(default_symmetric if symmetric is None else (int(s) for s in symmetric))
        self.symmetric_labels = {self._object_id_to_label[i] for i in symmetric_ids if i in self._object_id_to_label}
        self.models_info, self.diameters, self.model_points = {}, {}, {}
        for label, object_id in enumerate(self.object_ids):
            if object_id not in models_info:
                raise DatasetError(f"models_info has no entry for object {object_id} (has {sorted(models_info)})")
            self.models_info[label] = models_info[object_id]
            self.diameters[label] = float(models_info[object_id]["diameter"])
            self.model_points[label] = _model_points(os.fspath(model_paths[object_id]), self.num_model_points)

    def num_classes(self):
        """Number of object classes C."""
        return len(self.object_ids)

    def label_to_object_id(self, label):
        """Dataset object id of a class index."""
        return self.object_ids[int(label)]

    def object_id_to_label(self, object_id):
        """Class index of a dataset object id."""
        if int(object_id) not in self._object_id_to_label:
            raise KeyError(f"unknown object id {object_id}; known ids: {self.object_ids}")
        return self._object_id_to_label[int(object_id)]

    def label_to_name(self, label):
        """Class name of a class index."""
        return self.class_names[int(label)]

    def is_symmetric(self, label):
        """Whether the transformation loss uses ADD-S for this class."""
        return int(label) in self.symmetric_labels

    def model_points_array(self):
        """(C, M, 3) float32 model points stacked by class index, for the transformation loss."""
        return np.stack([self.model_points[label] for label in range(self.num_classes())])

    def annotated_poses(self):
        """Every instance's pose in the split, from the annotations alone (no image or mask is read).

        Returns:
            tuple[np.ndarray, np.ndarray]: (N, 3) axis-angle rotations (radians) and (N, 3)
            translations (dataset unit) of all N instances, image by image.
        """
        rotations, translations = [np.zeros((0, 3))], [np.zeros((0, 3))]
        for image_index in range(self.size()):
            annotations = self._read_annotations(image_index)
            rotations.append(np.asarray(annotations["rotations"], np.float64).reshape(-1, 3))
            translations.append(np.asarray(annotations["translations"], np.float64).reshape(-1, 3))
        return np.concatenate(rotations), np.concatenate(translations)

    def symmetric_flags(self):
        """(C,) bool, True for symmetric classes."""
        return np.array([self.is_symmetric(label) for label in range(self.num_classes())], dtype=bool)

    # === Reader interface ===

    def size(self):
        """Number of images."""
        raise NotImplementedError

    def load_image(self, image_index):
        """(H, W, 3) RGB uint8."""
        raise NotImplementedError

    def load_mask(self, image_index):
        """(H, W) uint8 label image or (H, W, N) instance masks; see ``mask_values``."""
        raise NotImplementedError

    def load_camera_matrix(self, image_index):
        """(3, 3) K of the original image."""
        raise NotImplementedError

    def _read_annotations(self, image_index):
        """``labels``, ``rotations``, ``translations``, ``mask_values`` (no boxes)."""
        raise NotImplementedError

    def image_path(self, image_index):
        """Path of the rgb file (for messages)."""
        raise NotImplementedError

    def mask_path(self, image_index):
        """Path of the mask file(s) (for messages)."""
        raise NotImplementedError

    def load_annotations(self, image_index):
        """Ground truth of one image, one row per object instance.

        Returns:
            dict[str, np.ndarray]: ``labels`` (N,) int64 class index, ``bboxes`` (N, 4)
            x1, y1, x2, y2 pixels taken from the mask, ``rotations`` (N, 3) axis-angle radians,
            ``translations`` (N, 3) dataset unit, ``mask_values`` (N,) int64.
        """
        annotations = self._read_annotations(image_index)
        mask = self.load_mask(image_index)
        annotations["bboxes"] = self._boxes(image_index, mask, annotations)
        return annotations

    def _boxes(self, image_index, mask, annotations):
        boxes, present = boxes_from_mask(mask, annotations["mask_values"])
        for k in np.nonzero(~present)[0]:
            object_id = self.label_to_object_id(annotations["labels"][k])
            message = f"{self.mask_path(image_index)}: empty mask for object {object_id}"
            if self.train:
                raise DatasetError(f"{message} in the training split")
            # Evaluation must still see this ground truth: box it by its projected model instead.
            warnings.warn(f"{message}; using the projected model's box", stacklevel=3)
            boxes[k] = self._projected_box(image_index, annotations, k, mask.shape[:2])
        return boxes

    def _projected_box(self, image_index, annotations, k, image_shape):
        label = int(annotations["labels"][k])
        rotation = geometry.axis_angle_to_matrix(annotations["rotations"][k])
        points = geometry.project_points(self.model_points[label], rotation, annotations["translations"][k],
                                         self.load_camera_matrix(image_index))
        height, width = image_shape
        x1, y1 = np.clip(points.min(axis=0), 0, [width, height])
        x2, y2 = np.clip(points.max(axis=0), 0, [width, height])
        return np.array([x1, y1, x2, y2])

    # === Samples ===

    def sample_rng(self, image_index, epoch=None):
        """The random stream of one sample: a function of (seed, epoch, image index) only."""
        epoch = self.epoch if epoch is None else epoch
        return np.random.default_rng([self.seed, int(epoch), int(image_index)])

    def load_sample(self, image_index, six_dof_augmentation=None, color_augmentation=None, rng=None):
        """Loads, augments, preprocesses and encodes one image.

        Args:
            image_index (int): image in ``[0, size())``.
            six_dof_augmentation (bool | None): overrides the generator's switch.
            color_augmentation (bool | None): overrides the generator's switch.
            rng (np.random.Generator | None): defaults to :meth:`sample_rng`.

        Returns:
            dict: ``image`` (S, S, 3) float32 network input, ``camera_parameters`` (6,),
            ``targets`` (dict), ``raw_image`` (H, W, 3) uint8 after the 6D augmentation (colour
            augmentation is applied to the resized copy only), ``mask``,
            ``annotations`` (original-image pixels, after augmentation), ``camera_matrix``,
            ``image_scale``, ``augmentation`` (dict with ``angle`` and ``scale`` or None).
        """
        rng = self.sample_rng(image_index) if rng is None else rng
        six_dof = self.six_dof_augmentation if six_dof_augmentation is None else six_dof_augmentation
        color = self.color_augmentation if color_augmentation is None else color_augmentation
        image = self.load_image(image_index)
        mask = self.load_mask(image_index)
        if mask.shape[:2] != image.shape[:2]:
            raise DatasetError(
                f"{self.mask_path(image_index)}: mask size {mask.shape[1]}x{mask.shape[0]} differs from "
                f"image size {image.shape[1]}x{image.shape[0]} ({self.image_path(image_index)})"
            )
        annotations = self._read_annotations(image_index)
        annotations["bboxes"] = self._boxes(image_index, mask, annotations)
        camera_matrix = self.load_camera_matrix(image_index)
        augmentation = None
        if six_dof:
            image, mask, annotations, augmentation = self._random_6dof(image, mask, annotations, camera_matrix, rng)
        resized, image_scale = resize_image(image, self.input_size)
        if color:
            # At network resolution (before padding): cheaper, and the padding stays the mean pixel.
            resized = self.color_augmenter(resized, rng)
        network_image = pad_image(resized, self.input_size)
        targets = self.compute_targets(annotations, camera_matrix, image_scale)
        return {
            "image": network_image,
            "camera_parameters": camera_parameters_vector(camera_matrix, image_scale, self.translation_scale),
            "targets": targets,
            "raw_image": image,
            "mask": mask,
            "annotations": annotations,
            "camera_matrix": camera_matrix,
            "image_scale": image_scale,
            "augmentation": augmentation,
        }

    def _random_6dof(self, image, mask, annotations, camera_matrix, rng):
        """Draws θ and f, warps, and drops objects that left the image (all gone: no change)."""
        angle = float(rng.uniform(*ROTATION_RANGE_DEGREES))
        scale = float(rng.uniform(*SCALE_RANGE))
        rotations = geometry.axis_angle_to_matrix(annotations["rotations"].reshape(-1, 3))
        # augment_6dof takes the angle as the original's augmentation does, so a drawn (angle,
        # scale) gives the original's image and pose.
        warped_image, warped_mask, warped_rotations, warped_translations = augment_6dof(
            image, mask, rotations, annotations["translations"], camera_matrix, angle, scale
        )
        boxes, present = boxes_from_mask(warped_mask, annotations["mask_values"])
        if not np.any(present):
            return image, mask, annotations, None
        augmented = {
            "labels": annotations["labels"][present],
            "mask_values": annotations["mask_values"][present],
            "bboxes": boxes[present],
            "rotations": geometry.matrix_to_axis_angle(warped_rotations[present]).reshape(-1, 3),
            "translations": warped_translations[present],
        }
        return warped_image, warped_mask, augmented, {"angle": angle, "scale": scale}

    def compute_targets(self, annotations, camera_matrix, image_scale):
        """Per-anchor targets of one image from annotations in original-image pixels."""
        scaled = {
            "labels": annotations["labels"],
            "bboxes": input_boxes(annotations["bboxes"], image_scale),
            "rotations": annotations["rotations"],
            "translations": annotations["translations"],
            "centers": project_centers(annotations["translations"], camera_matrix) * image_scale,
        }
        return anchor_lib.compute_targets(
            self.anchors, self.translation_anchors, scaled, self.num_classes(), self.symmetric_labels
        )

    # === PyDataset ===

    def __len__(self):
        return math.ceil(self.size() / self.batch_size)

    def image_order(self):
        """Image indices in the order of the current epoch."""
        if self._order is None or self._order[0] != self.epoch:
            self._order = (self.epoch, self.pass_order(self.epoch))
        return self._order[1]

    def pass_order(self, pass_index):
        """Image indices of pass ``pass_index``: a permutation drawn from (seed, pass) when shuffling."""
        if not self.shuffle:
            return np.arange(self.size())
        return np.random.default_rng([self.seed, int(pass_index)]).permutation(self.size())

    def __getitem__(self, batch_index):
        if not 0 <= batch_index < len(self):
            raise IndexError(f"batch {batch_index} outside [0, {len(self)})")
        indices = self.image_order()[batch_index * self.batch_size:(batch_index + 1) * self.batch_size]
        return collate([self.load_sample(int(i)) for i in indices])

    def on_epoch_end(self):
        self.epoch += 1
