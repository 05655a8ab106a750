"""weights.loading: strict loading, and what a mismatched file looks like."""
import h5py
import keras
import numpy as np
import pytest

from weights.loading import (
    WeightsMismatchError,
    _guess_phi,
    _saved_layer_paths,
    _weights_file_shapes,
    check_weights_file,
    load_original_weights,
    load_weights_by_name,
    set_layer_weights,
)
from weights.original import WeightsFormatError, read_original_weights


def _small_model(units=3):
    inputs = keras.Input((4,), name="x")
    hidden = keras.layers.Dense(5, name="first")(inputs)
    hidden = keras.layers.BatchNormalization(name="norm")(hidden)
    hidden = keras.layers.Dense(5, name="second")(hidden)
    return keras.Model(inputs, keras.layers.Dense(units, name="head")(hidden))


def test_saved_layer_paths_are_the_groups_keras_writes(tmp_path):
    model = _small_model()
    path = tmp_path / "small.weights.h5"
    model.save_weights(path)
    with h5py.File(path, "r") as file:
        written = {f"layers/{name}" for name, group in file["layers"].items() if len(group.get("vars", {}))}
    paths = _saved_layer_paths(model)
    assert {paths[layer.name] for layer in model.layers if layer.weights} == written
    assert paths["first"] == "layers/dense" and paths["second"] == "layers/dense_1" and paths["head"] == "layers/dense_2"
    assert _weights_file_shapes(str(path))["layers/dense_2"] == [(5, 3), (3,)]


def test_a_mismatched_file_is_refused_naming_the_layer_and_both_shapes(tmp_path):
    path = tmp_path / "three.weights.h5"
    _small_model(units=3).save_weights(path)
    check_weights_file(_small_model(units=3), str(path))
    other = _small_model(units=4)
    before = [weight.numpy().copy() for weight in other.weights]
    with pytest.raises(WeightsMismatchError, match=r"head: file \[\(5, 3\), \(3,\)\], network \[\(5, 4\), \(4,\)\]"):
        load_weights_by_name(other, path)
    for weight, value in zip(other.weights, before):  # nothing loaded in part
        np.testing.assert_array_equal(weight.numpy(), value)
    with pytest.warns(UserWarning, match="could not be loaded"):  # keras names the skipped layer
        assert load_weights_by_name(other, path, skip_mismatch=True) == []
    np.testing.assert_array_equal(other.get_layer("first").kernel.numpy(), _loaded_first_kernel(path))


def _loaded_first_kernel(path):
    reference = _small_model(units=3)
    reference.load_weights(path)
    return reference.get_layer("first").kernel.numpy()


def test_guess_phi_takes_the_most_frequent_bifpn_width():
    # BiFPN widths: φ=0 64, φ=1 88 (the φ table); 3-D shapes and unknown lengths do not count.
    assert _guess_phi({"a": [(64,), (64,), (3, 3, 64, 64)], "b": [(88,)], "c": [(7,), (7,), (7,)]}) == 0
    assert _guess_phi({"a": [(88,), (88,)], "b": [(64,)]}) == 1
    assert _guess_phi({"a": [(384,)]}) == 6 and _guess_phi({"a": [(7,)]}) is None


def test_set_layer_weights_refreshes_the_normalization_constants():
    layer = keras.layers.Normalization(axis=-1)
    layer.build((None, 3))
    mean, variance = np.array([1.0, -2.0, 3.0], "float32"), np.array([4.0, 0.25, 9.0], "float32")
    set_layer_weights(layer, [mean, variance, np.array(1, "int64")])
    x = np.array([[3.0, -1.0, 0.0]], "float32")
    np.testing.assert_allclose(np.asarray(layer(x)), (x - mean) / np.sqrt(variance), rtol=1e-6)

def _coco_layout_copy(source, target, num_classes=90):
    """An EfficientDet-style file: no pose subnets, a class head for ``num_classes`` classes."""
    with h5py.File(source, "r") as original, h5py.File(target, "w") as coco:
        names = [name.decode() if isinstance(name, bytes) else name for name in original.attrs["layer_names"]]
        kept = [name for name in names if name not in ("rotation_net", "translation_net")]
        for key, value in original.attrs.items():
            coco.attrs[key] = value
        coco.attrs["layer_names"] = np.array([name.encode() for name in kept])
        for name in original:
            if name not in ("rotation_net", "translation_net"):
                original.copy(name, coco)
        head = "class_net/class_net/class-predict/"
        group = coco["class_net"]
        rng = np.random.default_rng(0)
        for variable, shape in (("pointwise_kernel:0", (1, 1, 64, 9 * num_classes)), ("bias:0", (9 * num_classes,))):
            del group[head + variable]
            group.create_dataset(head + variable, data=rng.normal(0, 0.05, shape).astype(np.float32))
    return target


def test_coco_file_skips_exactly_the_class_head(original_weights_fixture, tmp_path):
    import model as model_lib

    coco = _coco_layout_copy(original_weights_fixture / "original_phi0_1class.h5", tmp_path / "efficientdet-d0.h5")
    assert read_original_weights(str(coco)).describe() == "φ=0, 90 classes, without pose heads (EfficientDet)"
    training_model, _ = model_lib.build_EfficientPose(0, 8, original_bifpn_outputs=True)
    report = load_original_weights(training_model, str(coco), skip_mismatch=True)
    assert [entry.split(":")[0] for entry in report.mismatched] == ["class_net_predict"]
    assert report.not_in_file and all(name.startswith(("rotation_net", "translation_net")) for name in report.not_in_file)
    assert report.not_in_model == []
    expected = read_original_weights(str(coco)).layers["bifpn2_node7_conv"]
    for weight, (_, array) in zip(training_model.get_layer("bifpn2_node7_conv").weights, expected):
        np.testing.assert_array_equal(np.asarray(weight), array)
    with pytest.raises(WeightsFormatError, match="class_net_predict"):
        load_original_weights(training_model, str(coco))


def test_a_truncated_or_misnamed_file_is_refused_before_any_layer_is_read(tmp_path):
    model = _small_model()
    path = tmp_path / "small.weights.h5"
    model.save_weights(path)
    data = path.read_bytes()
    path.write_bytes(data[:-500])
    with pytest.raises(WeightsMismatchError, match=rf"small.weights.h5: a truncated HDF5 file \({len(data) - 500} bytes "
                                                   rf"of the {len(data)} its header records\)"):  # fmt: skip
        load_weights_by_name(model, path)
    misnamed = tmp_path / "small.keras"
    misnamed.write_bytes(data)
    with pytest.raises(WeightsMismatchError, match="small.keras is an HDF5 weights file, not a .keras archive: rename it "
                                                   "small.weights.h5"):  # fmt: skip
        load_weights_by_name(model, misnamed)
    renamed = tmp_path / "small_renamed.weights.h5"
    misnamed.rename(renamed)
    assert load_weights_by_name(model, renamed) == []  # renamed as told, it loads
