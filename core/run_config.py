"""The run configuration: what a trained model needs to be used again (``training_info.json``).

train.py writes one beside its checkpoints, convert_weights.py beside a converted file, and
export.py copies it beside an export. Every command that reads a model reads it through
:func:`read_for_model`, which returns a typed :class:`RunConfig` and checks every key.

Two formats load:

- **version 2** (current): a ``"version": 2`` key and every field of :class:`RunConfig`, optional
  ones as ``null``;
- **version 1** (files written before the version key, and hand-written ones): ``phi`` and
  ``num_classes`` are required; missing fields take the defaults below (the φ table's input size,
  translation scale 1000, score threshold 0.5, no object metadata).

An unknown key, a missing required key or a value of the wrong type is a :class:`RunConfigError`
that names the file and the key. This module imports only the standard library and core.config, so
that ``--help`` stays fast.

Example:
    >>> config = RunConfig.from_dict({"phi": 0, "num_classes": 8, "input_size": 512}, "info.json")
    >>> config.score_threshold, config.version
    (0.5, 2)
"""
import dataclasses
import difflib
import json
import os

from core.config import DEFAULT_SCORE_THRESHOLD, DEFAULT_TRANSLATION_SCALE, PHI_PARAMETERS
from core.outputs import write_json_atomic

FILENAME = "training_info.json"
VERSION = 2
CONVENTIONS = ("original",)


class RunConfigError(ValueError):
    """A training_info.json that cannot be used: names the file and the key."""


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """A trained model's run configuration.

    Attributes:
        phi (int): scaling coefficient φ.
        input_size (int): network input side S, decided once by the training run.
        num_classes (int): classes of the model.
        class_names (list[str] | None): one name per class.
        object_ids (list[int] | None): the dataset's object id of each class.
        symmetric (list[bool] | None): ADD-S (True) or ADD (False) per class.
        diameters (list[float] | None): model diameters per class, in the dataset unit.
        models_info_path (str | None): the dataset's models_info file (model boxes for drawing).
        translation_scale (float): dataset units per network depth unit.
        score_threshold (float): FilterDetections score threshold.
        original_bifpn_outputs (bool): the original's top-down BiFPN outputs (converted models).
        conventions (str): numeric conventions of the weights ("original", docs/CONVENTIONS.md).
        dataset_type, dataset_path, object_id, monitor, best_checkpoint, last_checkpoint, recipe:
            where a train.py run's model came from (None for converted models).
        converted_from (str | None): the original ``.h5`` a converted model came from.
        precision (str | None): inference precision of the export this file sits beside.
        version (int): format version, :data:`VERSION` once loaded.
        path (str | None): the file it was read from (not written).
    """

    phi: int
    input_size: int
    num_classes: int
    class_names: list = None
    object_ids: list = None
    symmetric: list = None
    diameters: list = None
    models_info_path: str = None
    translation_scale: float = DEFAULT_TRANSLATION_SCALE
    score_threshold: float = DEFAULT_SCORE_THRESHOLD
    original_bifpn_outputs: bool = False
    conventions: str = "original"
    dataset_type: str = None
    dataset_path: str = None
    object_id: int = None
    monitor: str = None
    best_checkpoint: str = None
    last_checkpoint: str = None
    recipe: str = None
    converted_from: str = None
    precision: str = None
    version: int = VERSION
    path: str = dataclasses.field(default=None, compare=False)

    def __post_init__(self):
        source = self.path or FILENAME
        for field in dataclasses.fields(self):
            if field.name != "path":
                _check_type(source, field.name, getattr(self, field.name))
        if self.conventions not in CONVENTIONS:
            raise RunConfigError(f"{source}: conventions = {self.conventions!r}; this version reads {CONVENTIONS}")
        for name in ("class_names", "object_ids", "symmetric", "diameters"):
            values = getattr(self, name)
            if values is not None and len(values) != self.num_classes:
                raise RunConfigError(f"{source}: {name} has {len(values)} entries for num_classes = {self.num_classes}")

    @classmethod
    def from_dict(cls, data, source=FILENAME):
        """Checks and loads a decoded ``training_info.json`` of either format.

        Args:
            data (dict): the decoded JSON.
            source (str): the file, for error messages.

        Returns:
            RunConfig: with ``version`` = :data:`VERSION` and ``path`` = ``source``.

        Raises:
            RunConfigError: unknown or missing key, wrong type; the message names ``source`` and the key.
        """
        if not isinstance(data, dict):
            raise RunConfigError(f"{source}: expected a JSON object, got {type(data).__name__}")
        known = {field.name for field in dataclasses.fields(cls)} - {"path"}
        for key in data:
            if key not in known:
                close = difflib.get_close_matches(key, sorted(known), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise RunConfigError(f"{source}: unknown key {key!r}{hint}; known keys: {', '.join(sorted(known))}")
        version = data.get("version", 1)
        if version not in (1, VERSION) or isinstance(version, bool):
            raise RunConfigError(f"{source}: version = {version!r}; this version reads 1 and {VERSION}")
        required = known - {"version"} if version == VERSION else {"phi", "num_classes"}
        missing = sorted(required - set(data))
        if missing:
            need = "every field of run_config.RunConfig" if version == VERSION else "phi and num_classes"
            raise RunConfigError(f"{source}: missing key{'s' if len(missing) > 1 else ''} "
                                 f"{', '.join(map(repr, missing))} (a version {version} file needs {need})")  # fmt: skip
        values = {key: value for key, value in data.items() if key != "version"}
        _check_type(source, "phi", values["phi"])
        if values.get("input_size") is None:
            try:
                values["input_size"] = resolve_input_size(values["phi"])
            except ValueError as error:
                raise RunConfigError(f"{source}: {error}") from error
        for key in ("translation_scale", "score_threshold"):
            if key in values and values[key] is None:
                del values[key]  # version 1 files wrote null for "the default"
        return cls(**values, path=os.fspath(source))

    @classmethod
    def read(cls, path):
        """Reads and checks a ``training_info.json``.

        Raises:
            RunConfigError: not JSON, or see :meth:`from_dict`.
        """
        path = os.fspath(path)
        with open(path, encoding="utf-8") as file:
            try:
                data = json.load(file)
            except json.JSONDecodeError as error:
                raise RunConfigError(f"{path}: not valid JSON ({error})") from error
        return cls.from_dict(data, path)

    def to_dict(self):
        """The version-2 JSON object (every field, ``path`` left out)."""
        data = dataclasses.asdict(self)
        del data["path"]
        return data

    def write(self, path):
        """Writes the version-2 JSON atomically (:func:`core.outputs.write_json_atomic`)."""
        return write_json_atomic(path, self.to_dict())

    def replace(self, **changes):
        """A copy with ``changes`` applied (and checked)."""
        return dataclasses.replace(self, **changes)

    def cross_check(self, **asked):
        """Raises when a command-line value contradicts this file (``phi=``, ``num_classes=``, ...)."""
        for key, value in asked.items():
            recorded = getattr(self, key)
            if value is not None and recorded is not None and int(value) != int(recorded):
                raise RunConfigError(
                    f"{self.path or FILENAME} says {key} = {recorded}, but {value} was asked for "
                    f"({_ASKED_BY.get(key, '--' + key.replace('_', '-'))}); the weights beside it were "
                    f"trained with {key} = {recorded}"
                )


_ASKED_BY = {"phi": "--phi", "num_classes": "--num-classes, or the dataset's object count", "input_size": "--input-size"}

# The JSON type of each field: a Python type, or a list's element type; None allowed where listed.
_TYPES = {
    "phi": (int, False), "input_size": (int, False), "num_classes": (int, False),
    "class_names": ([str], True), "object_ids": ([int], True), "symmetric": ([bool], True),
    "diameters": ([float], True), "models_info_path": (str, True),
    "translation_scale": (float, False), "score_threshold": (float, False),
    "original_bifpn_outputs": (bool, False), "conventions": (str, False),
    "dataset_type": (str, True), "dataset_path": (str, True), "object_id": (int, True),
    "monitor": (str, True), "best_checkpoint": (str, True), "last_checkpoint": (str, True),
    "recipe": (str, True), "converted_from": (str, True), "precision": (str, True), "version": (int, False),
}  # fmt: skip


def _is(value, kind):
    if kind is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, kind)


def _check_type(source, key, value):
    kind, nullable = _TYPES[key]
    if value is None:
        if nullable:
            return
        raise RunConfigError(f"{source}: {key} is null; expected {_describe(kind)}")
    if isinstance(kind, list):
        ok = isinstance(value, (list, tuple)) and all(_is(item, kind[0]) for item in value)
    else:
        ok = _is(value, kind)
    if not ok:
        raise RunConfigError(f"{source}: {key} = {value!r}; expected {_describe(kind)}")


def _describe(kind):
    name = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}
    if isinstance(kind, list):
        return f"a list of {name[kind[0]].split(' ', 1)[1]}s" if kind[0] is not bool else "a list of true/false"
    return name[kind]


def resolve_input_size(phi, input_size=None):
    """The network input side of a run: ``input_size`` when given, else the φ table's (512 at φ=0).

    The one place the input size is decided; train.py records it in the run configuration, and
    the generators and the model are built with it.

    Raises:
        ValueError: ``phi`` is not in the φ table.
    """
    if phi not in PHI_PARAMETERS:
        raise ValueError(f"phi must be one of {sorted(PHI_PARAMETERS)}, got {phi!r}")
    if input_size is None:
        return int(PHI_PARAMETERS[phi].input_size)
    return int(input_size)


def find(model_path):
    """Path of the ``training_info.json`` that belongs to a model, or None.

    Looked for inside a SavedModel directory, then beside the file (train.py writes it next to its
    checkpoints; export.py copies it next to its exports).

    Args:
        model_path (str | os.PathLike): weights file, exported model or SavedModel directory.
    """
    path = os.path.abspath(os.fspath(model_path))
    candidates = [os.path.join(path, FILENAME)] if os.path.isdir(path) else []
    candidates.append(os.path.join(os.path.dirname(path), FILENAME))
    return next((candidate for candidate in candidates if os.path.isfile(candidate)), None)


def read_for_model(model_path):
    """The :class:`RunConfig` that belongs to a model, or None when it has none (see :func:`find`)."""
    found = find(model_path)
    return None if found is None else RunConfig.read(found)
