"""Reader of the single-object Linemod layout (``Linemod_preprocessed``), one object per generator.

Layout (as the real sample ``lmo_sample/linemod_preprocessed`` and ``synthesize.py --layout
linemod``)::

    models/obj_NN.ply, models/models_info.yml, [models/objects.json]
    data/NN/rgb/IIII.png, data/NN/mask/IIII.png (non-zero on the full silhouette),
    data/NN/gt.yml ({image id: [{cam_R_m2c, cam_t_m2c, obj_bb, obj_id}, ...]}),
    data/NN/info.yml ({image id: {cam_K}}), data/NN/train.txt, data/NN/test.txt

``gt.yml`` may hold several objects per image (``data/02`` lists all Occlusion objects); only
the entries with ``obj_id == object_id`` are read. The box comes from the mask, as in the
original implementation.

Example:
    >>> generator = LinemodGenerator("Linemod_preprocessed", object_id=1, input_size=256)  # doctest: +SKIP
    >>> generator.load_annotations(0)["bboxes"]  # doctest: +SKIP
"""
import os

import numpy as np

from generators.common import Generator
from generators.files import (
    LINEMOD_SYMMETRIC_OBJECTS,
    DatasetError,
    catalog_names,
    catalog_symmetric,
    integer_field,
    linemod_name,
    parse_pose,
    read_mask,
    read_object_catalog,
    read_rgb,
    read_yaml,
    require_file,
)
from generators.io.cameras import read_camera_entries
from generators.object_models import load_models_info

SPLIT_FILES = {True: "train.txt", False: "test.txt"}
# Pixel value of the object in a binary Linemod mask after normalisation.
MASK_FOREGROUND = 255


def read_split(path):
    """Image ids listed one per line (e.g. ``0003``) in train.txt / test.txt."""
    require_file(path, "split file")
    ids = []
    with open(path, encoding="utf-8") as file:
        for line_number, line in enumerate(file, start=1):
            text = line.strip()
            if not text:
                continue
            try:
                ids.append(int(text))
            except ValueError:
                raise DatasetError(f"{path}: line {line_number}: {text!r} is not an image id") from None
    if not ids:
        raise DatasetError(f"{path}: lists no image ids")
    return ids


def image_file(folder, subfolder, image_id):
    """``folder/subfolder/IIII.png``, the Linemod file naming."""
    return os.path.join(folder, subfolder, f"{image_id:04d}.png")


def check_listed_files(folder, split_path, image_ids, subfolders):
    """Every listed id must have its files on disk (cheap existence checks, at construction)."""
    for image_id in image_ids:
        for subfolder in subfolders:
            path = image_file(folder, subfolder, image_id)
            if not os.path.isfile(path):
                raise FileNotFoundError(f"{path} not found: image id {image_id} is listed in {split_path}")


def parse_ground_truth(gt_path, gt, image_id, object_ids):
    """Poses of the wanted objects in one image of a Linemod ``gt.yml``.

    Args:
        gt_path (str): the file (for messages).
        gt (dict): the parsed file.
        image_id (int): image.
        object_ids (Collection[int]): objects to keep; others in the list are skipped.

    Returns:
        list[tuple[int, np.ndarray, np.ndarray]]: (object id, axis-angle, translation).
    """
    if not isinstance(gt, dict) or image_id not in gt:
        raise DatasetError(f"{gt_path}: no entry for image id {image_id}")
    entries = gt[image_id]
    if not isinstance(entries, list):
        raise DatasetError(f"{gt_path}: image {image_id}: expected a list of objects")
    poses = []
    for index, entry in enumerate(entries):
        if not isinstance(entry, dict) or "obj_id" not in entry:
            raise DatasetError(f"{gt_path}: image {image_id}: an object lacks field 'obj_id'")
        object_id = integer_field(entry, "obj_id", gt_path, f"image {image_id}, entry {index}")
        if object_id in object_ids:
            rotation, translation = parse_pose(entry, gt_path, f"image {image_id}, object {object_id}")
            poses.append((object_id, rotation, translation))
    return poses


class LinemodFolderGenerator(Generator):
    """Shared reading of a Linemod-format ``data/NN`` folder (rgb, masks, gt.yml, info.yml)."""

    mask_folder = "mask"

    def _read_folder(self, folder, object_ids, gt=None):
        """Parses the split, ground truth (``gt``: already parsed gt.yml) and cameras of ``folder``."""
        self.folder = folder
        split_path = os.path.join(folder, SPLIT_FILES[self.train])
        self.image_ids = read_split(split_path)
        check_listed_files(folder, split_path, self.image_ids, ("rgb", self.mask_folder))
        gt_path, info_path = os.path.join(folder, "gt.yml"), os.path.join(folder, "info.yml")
        gt = read_yaml(gt_path) if gt is None else gt
        cameras = read_camera_entries(info_path)
        self._poses, self._cameras = [], []
        for image_id in self.image_ids:
            poses = parse_ground_truth(gt_path, gt, image_id, object_ids)
            if not poses:
                raise DatasetError(f"{gt_path}: image {image_id} has no object with obj_id in {sorted(object_ids)}")
            if image_id not in cameras:
                raise DatasetError(f"{info_path}: no entry for image id {image_id}")
            self._poses.append(poses)
            self._cameras.append(cameras[image_id].camera_matrix)

    def size(self):
        return len(self.image_ids)

    def image_path(self, image_index):
        return image_file(self.folder, "rgb", self.image_ids[image_index])

    def mask_path(self, image_index):
        return image_file(self.folder, self.mask_folder, self.image_ids[image_index])

    def load_image(self, image_index):
        return read_rgb(self.image_path(image_index))

    def load_camera_matrix(self, image_index):
        return self._cameras[image_index].copy()

    def _read_annotations(self, image_index):
        poses = self._poses[image_index]
        object_ids = [object_id for object_id, _, _ in poses]
        return {
            "labels": np.array([self.object_id_to_label(i) for i in object_ids], dtype=np.int64),
            "rotations": np.array([rotation for _, rotation, _ in poses], dtype=np.float64).reshape(-1, 3),
            "translations": np.array([translation for _, _, translation in poses], dtype=np.float64).reshape(-1, 3),
            "mask_values": np.array([self._mask_value(i) for i in object_ids], dtype=np.int64),
        }

    def _mask_value(self, object_id):
        raise NotImplementedError


class LinemodGenerator(LinemodFolderGenerator):
    """Linemod, one object: ``root/data/{object_id:02d}``.

    Args:
        root (str): the ``Linemod_preprocessed`` folder.
        object_id (int): Linemod object id (the ``data/NN`` folder).
        train (bool): ``train.txt`` when True, ``test.txt`` otherwise.
        **kwargs: see :class:`generators.common.Generator` (batch_size, phi or input_size,
            augmentation switches, seed, num_model_points, symmetric_objects (default: eggbox
            and glue, or the ``objects.json`` flags), translation_scale, PyDataset options).
    """

    def __init__(self, root, object_id, train=True, **kwargs):
        super().__init__(train=train, **kwargs)
        self.root = os.fspath(root)
        self.object_id = int(object_id)
        folder = os.path.join(self.root, "data", f"{self.object_id:02d}")
        if not os.path.isdir(folder):
            raise DatasetError(
                f"unknown object id {object_id}: {folder} does not exist; "
                f"available object ids: {available_object_ids(self.root)}"
            )
        models_dir = os.path.join(self.root, "models")
        models_info = load_models_info(os.path.join(models_dir, "models_info.yml"))
        catalog = read_object_catalog(models_dir)
        symmetric = catalog_symmetric(catalog)
        self._register_objects(
            [self.object_id],
            catalog_names(catalog, [self.object_id], linemod_name),
            models_info,
            {self.object_id: os.path.join(models_dir, f"obj_{self.object_id:02d}.ply")},
            LINEMOD_SYMMETRIC_OBJECTS if symmetric is None else symmetric,
        )
        self._read_folder(folder, {self.object_id})

    def load_mask(self, image_index):
        mask = read_mask(self.mask_path(image_index))
        # Masks come as 0/255, 0/1 or 3-channel images: anything non-zero is the object.
        return np.where(mask > 0, MASK_FOREGROUND, 0).astype(np.uint8)

    def _mask_value(self, object_id):
        return MASK_FOREGROUND


def available_object_ids(root):
    """Object ids that have a ``data/NN`` folder under a Linemod root."""
    data = os.path.join(root, "data")
    if not os.path.isdir(data):
        return []
    # data/02 of a Linemod_preprocessed root is Occlusion-Linemod (all objects of its scene), not object 2.
    occlusion = os.path.isdir(os.path.join(data, "02", "merged_masks"))
    return sorted(
        int(name) for name in os.listdir(data)
        if name.isdigit() and os.path.isdir(os.path.join(data, name)) and not (occlusion and int(name) == 2)
    )  # fmt: skip
