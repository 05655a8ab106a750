"""runtime/catalog.py: class names, ids, symmetry and model boxes, against a models_info file written here."""
import json

import numpy as np
import pytest

from core.run_config import RunConfig
from runtime.cameras import InferenceSetupError
from runtime.catalog import ObjectCatalog, catalog_for

INFO = {
    "12": {"diameter": 145.5, "min_x": -50.0, "min_y": -54.0, "min_z": -45.0, "size_x": 100.0, "size_y": 108.0,
           "size_z": 90.0},
    "1": {"diameter": 102.1, "min_x": -38.0, "min_y": -39.0, "min_z": -46.0, "size_x": 76.0, "size_y": 78.0,
          "size_z": 92.0, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]},
}  # fmt: skip


@pytest.fixture()
def models_info(tmp_path):
    path = tmp_path / "models_info.json"
    path.write_text(json.dumps(INFO))
    return str(path)


def test_labels_follow_ascending_object_ids_with_linemod_names(models_info):
    catalog = ObjectCatalog.from_models_info(models_info)
    assert catalog.object_ids == [1, 12] and catalog.names == ["ape", "holepuncher"]
    assert catalog.symmetric == [True, False] and catalog.diameters == [102.1, 145.5]
    # The cuboid spans the model box: min corner and min + size.
    np.testing.assert_allclose(catalog.corners[1].min(axis=0), [-50.0, -54.0, -45.0])
    np.testing.assert_allclose(catalog.corners[1].max(axis=0), [50.0, 54.0, 45.0])
    assert (catalog.name(5), catalog.object_id(5)) == ("class_5", None)


def test_the_training_runs_names_and_order_win(models_info):
    config = RunConfig(phi=0, input_size=128, num_classes=2, class_names=["punch", "monkey"], object_ids=[12, 1],
                       symmetric=[False, False], models_info_path=models_info)  # fmt: skip
    catalog = catalog_for(config)
    assert catalog.names == ["punch", "monkey"] and catalog.object_ids == [12, 1] and catalog.symmetric == [False] * 2
    assert catalog.diameters == [145.5, 102.1]


def test_missing_metadata_is_a_setup_error(models_info, tmp_path):
    with pytest.raises(InferenceSetupError, match="no object metadata"):
        catalog_for(None)
    with pytest.raises(InferenceSetupError, match=r"no entry for object id\(s\) \[7\]"):
        ObjectCatalog.from_models_info(models_info, object_ids=[1, 7])
    gone = RunConfig(phi=0, input_size=128, num_classes=1, class_names=["x"], models_info_path=str(tmp_path / "gone"))
    with pytest.raises(InferenceSetupError, match="does not exist; pass --models-info"):
        catalog_for(gone)
    # Without any models_info: names only, no cuboids.
    bare = catalog_for(RunConfig(phi=0, input_size=128, num_classes=2, class_names=["a", "b"]))
    assert bare.names == ["a", "b"] and bare.corners == [None, None] and bare.object_ids == [None, None]
