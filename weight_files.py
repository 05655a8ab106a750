"""Weights files: strict loading by layer, and errors that say what a file holds.

``build_EfficientPose(weights=...)``, train.py's fine-tuning and every command that loads a model
go through :func:`load_weights_by_name`. A file that does not fit the network is never loaded in
part (unless fine-tuning asks for ``skip_mismatch``): :func:`check_weights_file` lists the layers
and shapes that differ and which φ and class count the file looks like.

Example:
    >>> skipped = load_weights_by_name(training_model, "phi_0_best.weights.h5")  # doctest: +SKIP
"""
import collections
import pathlib

import keras

from anchors import NUM_ANCHORS_PER_LOCATION


class WeightsUnavailableError(RuntimeError):
    """Pretrained weights were asked for but cannot be obtained (no network, missing file)."""


def set_layer_weights(layer, weights):
    """``layer.set_weights`` that also refreshes a Normalization layer's cached mean and variance.

    keras' Normalization copies its variables into constants when built (``finalize_state``);
    ``set_weights`` alone would leave the old constants in the graph.
    """
    layer.set_weights(weights)
    if isinstance(layer, keras.layers.Normalization):
        layer.finalize_state()


def _is_whole_network_file(weights):
    """A file with the whole network's weights (ours, or the original's), not a backbone's."""
    if str(weights).endswith((".keras", ".weights.h5")):
        return True
    import convert_weights

    return str(weights).endswith(".h5") and convert_weights.is_original_weights_file(str(weights))


class WeightsMismatchError(ValueError):
    """A weights file that does not fit the network: lists every unmatched layer and shape."""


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
    import h5py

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
    """φ whose BiFPN width is the most frequent 1-D variable length of a weights file, or None."""
    from model import PHI_PARAMETERS  # the φ table (model.py imports this module)

    widths = {parameters.bifpn_width: phi for phi, parameters in sorted(PHI_PARAMETERS.items(), reverse=True)}
    counts = collections.Counter(shape[0] for layer in shapes.values() for shape in layer if len(shape) == 1)
    found = [(counts[width], phi) for width, phi in widths.items() if counts[width]]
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
      train.py starts from) go through ``convert_weights.load_original_weights``.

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
            unreadable.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise WeightsUnavailableError(f"weights file not found: {path}")
    try:
        return _load_weights_file(model, path, skip_mismatch)
    except OSError as error:  # h5py's message does not say which file
        raise WeightsMismatchError(f"{path}: unreadable or truncated weights file ({error})") from error


def _load_weights_file(model, path, skip_mismatch):
    import convert_weights

    name = path.name
    if name.endswith(".h5") and convert_weights.is_original_weights_file(str(path)):
        try:
            report = convert_weights.load_original_weights(model, str(path), skip_mismatch=skip_mismatch)
        except convert_weights.WeightsFormatError as error:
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
