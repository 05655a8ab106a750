"""Shared layer test helper in the keras-hub style, stricter about configs.

``run_layer_test`` checks that every constructor argument is reported back by ``get_config``
with the value passed (a wrong value can still round-trip unchanged), that ``from_config``
reproduces the config, that the layer builds and runs, and that a tiny model containing it saves
and loads in safe mode with identical outputs.
"""
import keras
import numpy as np
from keras import tree


def _as_plain(value):
    """Tuples -> lists and NumPy scalars -> Python, so configs compare by value."""
    if isinstance(value, (tuple, list)):
        return [_as_plain(item) for item in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _assert_config_has_kwargs(config, init_kwargs, layer_cls):
    for key, value in init_kwargs.items():
        assert key in config, f"{layer_cls.__name__}.get_config() lacks {key!r}"
        assert _as_plain(config[key]) == _as_plain(value), (
            f"{layer_cls.__name__}.get_config()[{key!r}] = {config[key]!r}, expected {value!r}"
        )


def _symbolic_inputs(input_data):
    return tree.map_structure(lambda array: keras.Input(shape=np.shape(array)[1:], dtype=str(array.dtype)), input_data)


def _to_numpy(outputs):
    return tree.map_structure(keras.ops.convert_to_numpy, outputs)


def run_layer_test(layer_cls, init_kwargs, input_data, tmp_path, expected_output_shape=None):
    """Config, build, call and safe-mode save/load checks for one layer.

    Args:
        layer_cls (type): the layer class.
        init_kwargs (dict): constructor arguments; each must come back from ``get_config``.
        input_data (np.ndarray | list[np.ndarray]): a batch of inputs.
        tmp_path (pathlib.Path): directory for the saved model.
        expected_output_shape (tuple | dict | None): shape(s) the call must return.

    Returns:
        The layer's output on ``input_data`` (NumPy, same structure).
    """
    layer = layer_cls(**init_kwargs)
    config = layer.get_config()
    _assert_config_has_kwargs(config, init_kwargs, layer_cls)
    assert layer_cls.from_config(config).get_config() == config

    outputs = _to_numpy(layer(input_data))
    if expected_output_shape is not None:
        shapes = tree.map_structure(lambda array: tuple(array.shape), outputs)
        assert _as_plain(shapes) == _as_plain(expected_output_shape)

    symbolic = _symbolic_inputs(input_data)
    model = keras.Model(symbolic, layer_cls(**init_kwargs)(symbolic))
    expected = _to_numpy(model(input_data))
    path = tmp_path / f"{layer_cls.__name__}.keras"
    model.save(path)
    restored = keras.saving.load_model(path, safe_mode=True)
    tree.map_structure(
        lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6), expected, _to_numpy(restored(input_data))
    )
    restored_layer = restored.layers[-1]
    assert isinstance(restored_layer, layer_cls)
    _assert_config_has_kwargs(restored_layer.get_config(), init_kwargs, layer_cls)
    return outputs
