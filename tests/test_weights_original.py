"""weights.original: the original's .h5 reader and its name mapping, on the fixture its own code wrote
(``../shared/data/original_weights``; the tests that need it skip without it)."""
import json
import zipfile

import h5py
import numpy as np
import pytest

from weights.original import (
    WeightsFormatError,
    converted_training_info,
    is_original_weights_file,
    phis_of_bifpn_width,
    port_layer_name,
    read_original_weights,
)


@pytest.fixture(scope="module")
def original_file(original_weights_fixture):
    return original_weights_fixture / "original_phi0_1class.h5"


def _whole_model_copy(source, target):
    """The fixture in the layout of a whole-model .h5 (what the original's ModelCheckpoint writes)."""
    with h5py.File(source, "r") as original, h5py.File(target, "w") as whole:
        whole.attrs["model_config"] = json.dumps({"class_name": "Functional", "config": {}})
        group = whole.create_group("model_weights")
        for key, value in original.attrs.items():
            group.attrs[key] = value
        for name in original:
            original.copy(name, group)
    return target


def test_whole_model_layout_loads_the_same_weights(original_file, tmp_path):
    whole = _whole_model_copy(original_file, tmp_path / "whole_model.h5")
    assert is_original_weights_file(str(whole))
    saved_weights = read_original_weights(str(original_file))
    whole_model = read_original_weights(str(whole))
    assert whole_model.whole_model and not saved_weights.whole_model
    assert whole_model.layers.keys() == saved_weights.layers.keys()
    for name, weights in saved_weights.layers.items():
        for (_, expected), (_, actual) in zip(weights, whole_model.layers[name]):
            np.testing.assert_array_equal(actual, expected)


def test_every_original_layer_has_a_rule(original_file):
    original = read_original_weights(str(original_file))
    # 3,943,316 parameters in the original training model (the fixture's README).
    assert sum(array.size for weights in original.layers.values() for _, array in weights) == 3_943_316
    assert original.describe() == "φ=0, 1 class, with pose heads"


def test_bad_files_name_the_file(original_file, tmp_path):
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    with pytest.raises(WeightsFormatError, match="notes.h5: not an HDF5 file"):
        read_original_weights(str(text))
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(original_file.read_bytes()[: 1 << 20])
    size = original_file.stat().st_size  # the original's files end where their superblock says
    with pytest.raises(WeightsFormatError, match=rf"truncated.h5: a truncated HDF5 file \({1 << 20} bytes of the {size} "
                                                 r"its header records\)"):  # fmt: skip
        read_original_weights(str(truncated))
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as file:
        file.create_dataset("x", data=np.zeros(3))
    with pytest.raises(WeightsFormatError, match="foreign.h5: an HDF5 file without Keras 2"):
        read_original_weights(str(foreign))
    assert not is_original_weights_file(str(foreign)) and not is_original_weights_file(str(text))


@pytest.mark.parametrize(("original_name", "subnet", "ours"), [
    ("block6a_expand_conv", None, "block6a_expand_conv"),
    ("fpn_cells/cell_0/fnode2/resample_0_1_7/conv2d", None, "bifpn0_node2_input_p4_conv"),
    ("fpn_cells/cell_2/fnode7/op_after_combine12/bn", None, "bifpn2_node7_bn"),
    ("class-0-bn-3", "class_net", "class_net_0_norm_p3"),
    ("iterative-translation-sub-1-2-gn-5", "translation_net", "translation_net_iter1_2_norm_p5"),
    ("no-such-layer", None, None),
])  # fmt: skip
def test_port_layer_names_by_hand(original_name, subnet, ours):
    assert port_layer_name(original_name, subnet=subnet) == ours


def test_phis_of_a_bifpn_width_follow_the_paper_table():
    # EfficientDet's BiFPN widths (Tan et al. 2020, Table 1): 64, 88, 112, 160, 224, 288, 384, 384.
    assert phis_of_bifpn_width(64) == [0] and phis_of_bifpn_width(224) == [4]
    assert phis_of_bifpn_width(384) == [6, 7] and phis_of_bifpn_width(65) == []


def test_converted_training_info_keeps_the_originals_conventions():
    info = converted_training_info(0, 2, 512, source="/x/original.h5")
    assert (info.class_names, info.object_ids, info.symmetric) == (["class_0", "class_1"], [0, 1], [False, False])
    assert info.original_bifpn_outputs and info.converted_from == "/x/original.h5"
    assert (info.translation_scale, info.score_threshold) == (1000.0, 0.5)


def _original_layout(path):
    """An HDF5 file in the original's save_weights layout (Keras 2 attributes, one BiFPN layer group)."""
    with h5py.File(path, "w") as file:
        file.attrs["keras_version"] = b"2.4.0"
        file.attrs["layer_names"] = [b"fpn_cells/cell_0/fnode0/add"]
        group = file.create_group("fpn_cells/cell_0/fnode0/add")
        group.attrs["weight_names"] = [b"fpn_cells/cell_0/fnode0/add/w:0"]
        group.create_dataset("fpn_cells/cell_0/fnode0/add/w:0", data=np.ones(3000, np.float32))
    return path


def test_a_truncated_or_misnamed_original_file_is_named_without_the_fixture(tmp_path):
    path = _original_layout(tmp_path / "phi_0_linemod_best_ADD.h5")
    assert is_original_weights_file(str(path))
    data = path.read_bytes()
    path.write_bytes(data[:-4000])
    with pytest.raises(WeightsFormatError, match=rf"phi_0_linemod_best_ADD.h5: a truncated HDF5 file "
                                                 rf"\({len(data) - 4000} bytes of the {len(data)} its header"):  # fmt: skip
        read_original_weights(str(path))
    archive = tmp_path / "model.h5"
    with zipfile.ZipFile(archive, "w") as zipped:
        zipped.writestr("config.json", "{}")
    with pytest.raises(WeightsFormatError, match="model.h5 is a .keras archive, not an HDF5 weights file: rename it "
                                                 "model.keras"):  # fmt: skip
        read_original_weights(str(archive))
