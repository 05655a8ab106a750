"""What each class label of a model stands for: names, object ids, symmetry and model boxes.

Inference labels, records and draws its detections with it. It comes from the ``training_info.json``
the training run wrote beside the model, or from a models_info file (Linemod ``models_info.yml``
or BOP ``models_info.json``; class k is the k-th object id in ascending order).

Example:
    >>> catalog = ObjectCatalog.from_models_info("lmo/models/models_info.json")  # doctest: +SKIP
    >>> catalog.name(0), catalog.object_ids[0]  # doctest: +SKIP
    ('ape', 1)
"""
import os

from core import geometry, run_config
from generators.files import linemod_name
from generators.object_models import load_models_info
from runtime.cameras import InferenceSetupError


class ObjectCatalog:
    """What each class label stands for.

    Attributes:
        names (list[str]): class name per label.
        object_ids (list[int | None]): dataset object id per label.
        symmetric (list[bool]): symmetry flag per label.
        corners (list[np.ndarray | None]): (8, 3) model cuboid per label (dataset unit).
        diameters (list[float | None]): model diameter per label.
    """

    def __init__(self, names, object_ids, symmetric, corners, diameters):
        self.names = list(names)
        self.object_ids = list(object_ids)
        self.symmetric = list(symmetric)
        self.corners = list(corners)
        self.diameters = list(diameters)

    def __len__(self):
        return len(self.names)

    def name(self, label):
        """The class name of ``label``, ``class_<label>`` for a label the catalog does not know."""
        return self.names[label] if 0 <= label < len(self.names) else f"class_{label}"

    def object_id(self, label):
        """The dataset object id of ``label``, None for a label the catalog does not know."""
        return self.object_ids[label] if 0 <= label < len(self) else None

    @classmethod
    def from_models_info(cls, path, object_ids=None, names=None, symmetric=None):
        """From a models_info file; labels follow ``object_ids`` (default: ascending ids).

        Args:
            path (str): ``models_info.yml`` or ``models_info.json``.
            object_ids (list[int] | None): object id per label.
            names (list[str] | None): names per label (default: Linemod names, else ``obj_NN``).
            symmetric (list[bool] | None): flags per label (default: BOP symmetry fields).

        Returns:
            ObjectCatalog.
        """
        info = load_models_info(path)
        object_ids = sorted(info) if object_ids is None else [int(i) for i in object_ids]
        missing = [i for i in object_ids if i not in info]
        if missing:
            raise InferenceSetupError(f"{path}: no entry for object id(s) {missing}")
        entries = [info[i] for i in object_ids]
        if symmetric is None:
            symmetric = [bool(e.get("symmetries_discrete") or e.get("symmetries_continuous")) for e in entries]
        return cls(
            names if names is not None else [linemod_name(i) for i in object_ids],
            object_ids,
            symmetric,
            [geometry.cuboid_corners(e) for e in entries],
            [float(e["diameter"]) for e in entries],
        )

    @classmethod
    def from_run_config(cls, config, models_info_path=None):
        """From a model's :class:`core.run_config.RunConfig`; ``models_info_path`` overrides its path."""
        path = models_info_path or config.models_info_path
        names, object_ids, symmetric = config.class_names, config.object_ids, config.symmetric
        if path and os.path.isfile(path):
            return cls.from_models_info(path, object_ids, names, symmetric)
        if path:
            raise InferenceSetupError(
                f"{config.path or run_config.FILENAME}: models_info_path {path} does not exist; pass --models-info"
            )
        count = len(names or [])
        return cls(names or [], object_ids or [None] * count, symmetric or [False] * count,
                   [None] * count, config.diameters or [None] * count)  # fmt: skip


def catalog_for(config, models_info_path=None):
    """The catalog from ``--models-info`` and/or the model's run configuration.

    Args:
        config (core.run_config.RunConfig | None): the model's ``training_info.json``.
        models_info_path (str | None): ``--models-info``.

    Raises:
        InferenceSetupError: neither is there.
    """
    if config is not None:
        return ObjectCatalog.from_run_config(config, models_info_path)
    if models_info_path:
        return ObjectCatalog.from_models_info(models_info_path)
    raise InferenceSetupError(
        "no object metadata: pass --models-info (models_info.yml/json) or keep the training run's "
        f"{run_config.FILENAME} beside the weights"
    )
