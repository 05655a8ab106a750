"""Reader of the Occlusion-Linemod layout: ``Linemod_preprocessed/data/02``, all objects per image.

Layout (as ``lmo_sample/linemod_preprocessed/data/02`` and ``synthesize.py --layout occlusion``)::

    data/02/rgb/IIII.png, data/02/merged_masks/IIII.png (each object's value where visible),
    data/02/gt.yml (all objects of an image), data/02/info.yml, train.txt, test.txt,
    data/02/valid_poses/<name>/, models/obj_NN.ply, models/models_info.yml, [models/objects.json]

Object ids come from ``gt.yml``; names, symmetry and merged-mask values from
``models/objects.json`` when it exists, else from the Linemod tables (LM-O values: ape 21,
can 106, cat 128, driller 170, duck 191, eggbox 213, glue 234, holepuncher 255). Objects with no
merged-mask value (benchvise, id 2, in the real ``data/02/gt.yml``) are not part of Occlusion and
are not read, as in the original implementation. Boxes come from the merged (visible) mask.
Only the poses that ``data/02/valid_poses/<name>/*.txt`` lists are used (the original's protocol:
LM-O annotates objects that are not visible at all); the reader prints how many it excluded. An
empty mask for a pose listed as valid is still an error.

Example:
    >>> generator = OcclusionGenerator("Linemod_preprocessed", train=False, input_size=256)  # doctest: +SKIP
    >>> generator.class_names  # doctest: +SKIP
    ['ape', 'can', 'cat', 'driller', 'duck', 'eggbox', 'glue', 'holepuncher']
"""
import os
import warnings

from generators.files import (
    LINEMOD_SYMMETRIC_OBJECTS,
    DatasetError,
    catalog_names,
    catalog_symmetric,
    linemod_name,
    read_mask,
    read_object_catalog,
    read_yaml,
)
from generators.linemod import LinemodFolderGenerator
from generators.object_models import load_models_info

OCCLUSION_FOLDER = "02"
VALID_POSES_FOLDER = "valid_poses"
# Values of the LM-O objects in ``merged_masks`` (Brachmann et al. 2014 as preprocessed for
# EfficientPose), by object id.
OCCLUSION_MASK_VALUES = {1: 21, 5: 106, 6: 128, 8: 170, 9: 191, 10: 213, 11: 234, 12: 255}


class OcclusionGenerator(LinemodFolderGenerator):
    """Occlusion-Linemod: every annotated object of every image of ``root/data/02``.

    Args:
        root (str): the ``Linemod_preprocessed`` folder.
        train (bool): ``train.txt`` when True, ``test.txt`` otherwise.
        **kwargs: see :class:`generators.common.Generator`; ``symmetric_objects`` defaults to
            the ``objects.json`` flags, else eggbox and glue.
    """

    mask_folder = "merged_masks"

    def __init__(self, root, train=True, **kwargs):
        super().__init__(train=train, **kwargs)
        self.root = os.fspath(root)
        folder = os.path.join(self.root, "data", OCCLUSION_FOLDER)
        if not os.path.isdir(folder):
            raise FileNotFoundError(f"Occlusion folder not found: {folder}")
        models_dir = os.path.join(self.root, "models")
        catalog = read_object_catalog(models_dir)
        self.mask_values_by_id = _mask_values(catalog, os.path.join(models_dir, "objects.json"))
        gt_path = os.path.join(folder, "gt.yml")
        gt = read_yaml(gt_path)
        object_ids = sorted(set(_object_ids_in(gt_path, gt)) & set(self.mask_values_by_id))
        if not object_ids:
            raise DatasetError(f"{gt_path}: no object with a merged-mask value {sorted(self.mask_values_by_id)}")
        models_info = load_models_info(os.path.join(models_dir, "models_info.yml"))
        symmetric = catalog_symmetric(catalog)
        self._register_objects(
            object_ids,
            catalog_names(catalog, object_ids, linemod_name),
            models_info,
            {i: os.path.join(models_dir, f"obj_{i:02d}.ply") for i in object_ids},
            LINEMOD_SYMMETRIC_OBJECTS if symmetric is None else symmetric,
        )
        self._read_folder(folder, set(object_ids), gt)
        self.excluded_poses = self._keep_valid_poses(os.path.join(folder, VALID_POSES_FOLDER))

    def _keep_valid_poses(self, valid_dir):
        """Drops the poses that ``valid_poses`` does not list, as the original does.

        Real Occlusion-Linemod annotates objects that are not visible at all; the original reads
        ``valid_poses/<name>/*.txt`` (the last line of each file is one image id) and uses only
        the listed (object, image) pairs, in training and in evaluation.

        Returns:
            int: the number of poses excluded from this split.
        """
        if not os.path.isdir(valid_dir):
            warnings.warn(f"{valid_dir} not found: every annotated pose is used, even fully occluded ones "
                          "(the original protocol needs this folder)", stacklevel=3)  # fmt: skip
            return 0
        valid = {object_id: _valid_image_ids(os.path.join(valid_dir, name))
                 for object_id, name in zip(self.object_ids, self.class_names)}  # fmt: skip
        excluded = 0
        for index, image_id in enumerate(self.image_ids):
            kept = [pose for pose in self._poses[index] if int(image_id) in valid[pose[0]]]
            excluded += len(self._poses[index]) - len(kept)
            self._poses[index] = kept
        split = "training" if self.train else "test"
        print(f"{valid_dir}: {excluded} annotated poses of the {split} split are not listed as valid "
              "(not visible) and are not used")  # fmt: skip
        return excluded

    def load_mask(self, image_index):
        return read_mask(self.mask_path(image_index))

    def _mask_value(self, object_id):
        return self.mask_values_by_id[object_id]


def _valid_image_ids(object_dir):
    """Image ids listed in ``valid_poses/<name>/*.txt`` (the last line of each file)."""
    if not os.path.isdir(object_dir):
        raise DatasetError(f"{object_dir}: missing; valid_poses must list every object's valid images")
    image_ids = set()
    for file_name in sorted(os.listdir(object_dir)):
        if not file_name.endswith(".txt"):
            continue
        path = os.path.join(object_dir, file_name)
        with open(path, encoding="utf-8") as file:
            lines = [line.strip() for line in file if line.strip()]
        try:
            image_ids.add(int(lines[-1]))
        except (IndexError, ValueError) as error:
            raise DatasetError(f"{path}: expected an image id on its last line") from error
    return image_ids


def _mask_values(catalog, catalog_path):
    if catalog is None:
        return dict(OCCLUSION_MASK_VALUES)
    values = {}
    for object_id, entry in catalog.items():
        if "mask_value" not in entry:
            raise DatasetError(f"{catalog_path}: object {object_id}: missing field 'mask_value'")
        values[object_id] = int(entry["mask_value"])
    return values


def _object_ids_in(gt_path, gt):
    if not isinstance(gt, dict):
        raise DatasetError(f"{gt_path}: expected a mapping of image id -> objects")
    for image_id, entries in gt.items():
        for entry in entries or ():
            if not isinstance(entry, dict) or "obj_id" not in entry:
                raise DatasetError(f"{gt_path}: image {image_id}: an object lacks field 'obj_id'")
            yield int(entry["obj_id"])
