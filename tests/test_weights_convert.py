"""weights.convert: a network of the original's wiring, built only for the file's φ and class count.

(The converted network's outputs against the original's are in tests/test_original_weights.py.)
"""
import pytest

from weights.convert import build_converted_model
from weights.original import WeightsFormatError


@pytest.mark.parametrize(("phi", "num_classes"), [(1, 1), (0, 8)])
def test_another_phi_or_class_count_is_refused_before_building(original_weights_fixture, phi, num_classes):
    path = str(original_weights_fixture / "original_phi0_1class.h5")
    with pytest.raises(WeightsFormatError, match=rf"looks like φ=0, 1 class, .* but φ={phi} with {num_classes} class"):
        build_converted_model(path, phi, num_classes)
