"""Strict loading of weights files, and errors that say what a file holds.

``build_EfficientPose(weights=...)``, train.py's fine-tuning and every command that loads a model
go through :func:`load_weights_by_name`. A file that does not fit the network is never loaded in
part (unless fine-tuning asks for ``skip_mismatch``): :func:`check_weights_file` lists the layers
and shapes that differ and which φ and class count the file looks like. The original
EfficientPose's Keras 2 ``.h5`` files load through :func:`load_original_weights`, with the names
that ``weights.original`` maps.

Example:
    >>> skipped = load_weights_by_name(training_model, "phi_0_best.weights.h5")  # doctest: +SKIP
"""
import collections
import dataclasses
import pathlib

import h5py
import keras

from core.anchors import NUM_ANCHORS_PER_LOCATION
from weights.formats import ModelFormatError, check_model_file, kind_for_name
from weights.original import (
    NOT_IN_ORIGINAL_FILES,
    WeightsFormatError,
    is_original_weights_file,
    phis_of_bifpn_width,
    read_original_weights,
)


class WeightsUnavailableError(RuntimeError):
    """Pretrained weights were asked for but cannot be obtained (no network, missing file)."""


class WeightsMismatchError(ValueError):
    """A weights file that does not fit the network: lists every unmatched layer and shape."""


def set_layer_weights(layer, weights):
    """``layer.set_weights`` that also refreshes a Normalization layer's cached mean and variance.

    keras' Normalization copies its variables into constants when built (``finalize_state``);
    ``set_weights`` alone would leave the old constants in the graph.
    """
    layer.set_weights(weights)
    if isinstance(layer, keras.layers.Normalization):
        layer.finalize_state()


def is_whole_network_file(weights):
    """A file with the whole network's weights (ours, or the original's), not a backbone's."""
    if str(weights).endswith((".keras", ".weights.h5")):
        return True
    return str(weights).endswith(".h5") and is_original_weights_file(str(weights))


def _saved_layer_paths(model):
    """{layer name: its group in a Keras 3 ``.weights.h5``} for a functional model.

    Keras stores a functional model's layers by position, under ``layers/<snake_case class
    name>[_<n>]`` numbered in ``model.layers`` order (``keras.src.saving.saving_lib``), not under
    their own names; this reproduces that naming so a mismatch can be reported by layer name.
    """
    used, paths = {}, {}
    for layer in model.layers:
        base = keras.src.utils.naming.to_snake_case(type(layer).__name__)
        count = used.get(base)
        used[base] = 0 if count is None else count + 1
        paths[layer.name] = f"layers/{base}" if count is None else f"layers/{base}_{count + 1}"
    return paths


def _weights_file_shapes(path):
    """{group: [variable shapes in order]} of a Keras 3 ``.weights.h5``."""
    shapes = {}
    try:
        with h5py.File(path, "r") as file:
            layers_group = file.get("layers")
            if layers_group is None:
                raise WeightsMismatchError(f"{path}: not a Keras 3 .weights.h5 file (no 'layers' group)")
            for name, group in layers_group.items():
                variables = group.get("vars")
                if variables is not None and len(variables):
                    shapes[f"layers/{name}"] = [tuple(variables[str(i)].shape) for i in range(len(variables))]
    except OSError as error:
        raise WeightsMismatchError(f"{path}: unreadable or truncated HDF5 file ({error})") from error
    return shapes


def _guess_phi(shapes):
    """φ whose BiFPN width is the most frequent 1-D variable length of a weights file, or None.

    Of two φ with the same width (6 and 7) the lower one is named.
    """
    counts = collections.Counter(shape[0] for layer in shapes.values() for shape in layer if len(shape) == 1)
    found = [(count, phis[0]) for length, count in counts.items() if (phis := phis_of_bifpn_width(length))]
    return max(found)[1] if found else None


def check_weights_file(model, path):
    """Checks, before loading, that a ``.weights.h5`` holds exactly the weights of ``model``.

    Args:
        model (keras.Model): the training model to fill.
        path (str): the weights file.

    Raises:
        WeightsMismatchError: listing the layers whose shapes differ, that the file lacks or that
            only the file has, and which φ and class count the file looks like.
    """
    shapes = _weights_file_shapes(path)
    paths = _saved_layer_paths(model)
    expected = {paths[layer.name]: (layer.name, [tuple(w.shape) for w in layer.weights]) for layer in model.layers
                if layer.weights}  # fmt: skip
    differ = [f"{name}: file {shapes[group]}, network {want}" for group, (name, want) in expected.items()
              if group in shapes and shapes[group] != want]  # fmt: skip
    missing = [name for group, (name, _) in expected.items() if group not in shapes]
    extra = [f"{group} {shapes[group]}" for group in shapes if group not in expected]
    if not (differ or missing or extra):
        return
    lines = [(f"{path}: the weights do not fit this network ({len(differ)} layers differ in shape, "
              f"{len(missing)} missing from the file, {len(extra)} only in the file)")]  # fmt: skip
    for title, items in (("shapes differ", differ), ("missing from the file", missing), ("only in the file", extra)):
        if items:
            lines.append(f"  {title}: " + "; ".join(items[:6]) + (f"; … ({len(items) - 6} more)" if len(items) > 6 else ""))
    phi = _guess_phi(shapes)
    hint = f"the file looks like φ={phi}" if phi is not None else "the file's φ is unclear"
    head = paths.get("class_net_predict")
    if head in shapes and not missing and len(shapes[head][1]) == 4:
        hint += f" with {shapes[head][1][-1] // NUM_ANCHORS_PER_LOCATION} classes"
    lines.append(f"  {hint}; pass the --phi and --num-classes it was trained with (or keep its training_info.json beside it)")
    raise WeightsMismatchError("\n".join(lines))


def load_weights_by_name(model, path, skip_mismatch=False):
    """Loads weights into ``model``: strictly, or (fine-tuning) skipping what does not fit.

    - ``.weights.h5`` files (``model.save_weights``) are matched by the model structure, as Keras
      does; strict loading checks every layer first (:func:`check_weights_file`).
    - ``.keras`` archives are matched by layer name (works across class counts, with or without
      pose heads).
    - the original EfficientPose's Keras 2 ``.h5`` files (and the COCO EfficientDet files its
      train.py starts from) go through :func:`load_original_weights`.

    Args:
        model (keras.Model): the model to fill.
        path (str | pathlib.Path): the weights file.
        skip_mismatch (bool): skip layers that do not fit instead of raising (train.py's
            fine-tuning only).

    Returns:
        list[str]: names of the layers that were skipped or left fresh.

    Raises:
        WeightsUnavailableError: the file does not exist or has an unknown suffix.
        WeightsMismatchError: a layer does not fit, with ``skip_mismatch=False``, or the file is
            unreadable, truncated or misnamed (``weights.formats.check_model_file``'s message).
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise WeightsUnavailableError(f"weights file not found: {path}")
    if kind_for_name(path) in ("keras", "hdf5"):
        try:
            check_model_file(path)
        except ModelFormatError as error:
            raise WeightsMismatchError(str(error)) from error
    try:
        return _load_weights_file(model, path, skip_mismatch)
    except OSError as error:  # h5py's message does not say which file
        raise WeightsMismatchError(f"{path}: unreadable or truncated weights file ({error})") from error


def _load_weights_file(model, path, skip_mismatch):
    name = path.name
    if name.endswith(".h5") and is_original_weights_file(str(path)):
        try:
            report = load_original_weights(model, str(path), skip_mismatch=skip_mismatch)
        except WeightsFormatError as error:
            raise WeightsMismatchError(str(error)) from error
        return report.mismatched + report.not_in_file
    if name.endswith(".weights.h5"):
        if skip_mismatch:
            model.load_weights(path, skip_mismatch=True)
            return []
        check_weights_file(model, str(path))
        model.load_weights(path)
        return []
    if not name.endswith(".keras"):
        raise WeightsUnavailableError(
            f"{path}: expected a .keras, .weights.h5 or the original EfficientPose's Keras 2 .h5 file"
        )
    return _load_keras_archive_by_name(model, path, skip_mismatch)


def _load_keras_archive_by_name(model, path, skip_mismatch):
    donor = keras.saving.load_model(path, compile=False, safe_mode=True)
    donor_layers = {layer.name: layer for layer in donor.layers}
    skipped = []
    for layer in model.layers:
        if not layer.weights:
            continue
        source = donor_layers.get(layer.name)
        source_weights = source.get_weights() if source is not None else None
        shapes_match = source_weights is not None and [w.shape for w in source_weights] == [
            tuple(w.shape) for w in layer.weights
        ]
        if shapes_match:
            set_layer_weights(layer, source_weights)
            continue
        skipped.append(layer.name)
    if skipped and not skip_mismatch:
        raise WeightsMismatchError(
            f"{path}: {len(skipped)} layers of the network have no weights of the same shape in the file: "
            + ", ".join(skipped[:8]) + (" …" if len(skipped) > 8 else "")
        )
    return skipped


@dataclasses.dataclass
class LoadReport:
    """What :func:`load_original_weights` did.

    Attributes:
        loaded (list[str]): our layers that received weights.
        mismatched (list[str]): layers skipped because the shapes differ (``skip_mismatch``).
        not_in_file (list[str]): our weighted layers the file does not hold (built fresh).
        not_in_model (list[str]): layers of the file our network does not have.
    """

    loaded: list
    mismatched: list
    not_in_file: list
    not_in_model: list


def load_original_weights(model, path, skip_mismatch=False):
    """Loads an original file into one of our models (built with ``original_bifpn_outputs=True``).

    Loading is strict: every weight of the file must find its layer and every layer of the network
    must receive its weights, except the in-graph ImageNet Normalization. ``skip_mismatch=True``
    (train.py's fine-tuning from COCO EfficientDet files) loads what matches and reports the rest.

    Args:
        model (keras.Model): our training model (or any model with our layer names).
        path (str): the original file.
        skip_mismatch (bool): load what matches and report the rest (fine-tuning), instead of
            failing on the first difference.

    Returns:
        LoadReport: what was loaded and skipped.

    Raises:
        WeightsFormatError: see ``weights.original.read_original_weights``; with
            ``skip_mismatch=False`` also any layer without weights, weights without a layer, or a
            shape difference, all listed, with what the file looks like (φ, classes, heads).
    """
    original = read_original_weights(path)
    ours = {layer.name: layer for layer in model.layers if layer.weights}
    report = LoadReport([], [], [], sorted(set(original.layers) - set(ours)))
    assignments = {}
    for name, layer in ours.items():
        if name not in original.layers:
            if not NOT_IN_ORIGINAL_FILES.fullmatch(name):
                report.not_in_file.append(name)
            continue
        arrays = [array for _, array in original.layers[name]]
        expected = [tuple(weight.shape) for weight in layer.weights]
        if [array.shape for array in arrays] != expected:
            report.mismatched.append(f"{name}: file {[a.shape for a in arrays]}, network {expected}")
            continue
        assignments[name] = arrays
    problems = report.mismatched + report.not_in_file + report.not_in_model
    if problems and not skip_mismatch:
        raise WeightsFormatError(_original_mismatch_message(path, original, report))
    for name, arrays in assignments.items():
        set_layer_weights(ours[name], arrays)
        report.loaded.append(name)
    return report


def _original_mismatch_message(path, original, report):
    lines = [f"{path}: the original weights do not fit this network (the file looks like {original.describe()})."]
    for title, items in (("shapes differ", report.mismatched), ("layers missing from the file", report.not_in_file),
                         ("layers of the file the network lacks", report.not_in_model)):  # fmt: skip
        if items:
            shown = ", ".join(items[:8]) + (f", … ({len(items) - 8} more)" if len(items) > 8 else "")
            lines.append(f"  {title} ({len(items)}): {shown}")
    lines.append("  Pass the --phi and --num-classes the file was trained with.")
    return "\n".join(lines)
