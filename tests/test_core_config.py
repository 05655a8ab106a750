"""core.config: the φ table against the paper's scaling rules (Bukschat & Vetter 2020, Sec. 3.3)."""
import math

from core.config import LINEMOD_CAMERA_MATRIX, LOSS_WEIGHTS, PHI_PARAMETERS


def test_phi_table_follows_the_papers_rules():
    for phi, parameters in PHI_PARAMETERS.items():
        assert parameters.iteration_depth == 2 + math.floor(phi / 3)  # D_iter
        assert parameters.iteration_steps == 1 + math.floor(phi / 3)  # N_iter
        assert parameters.backbone == f"EfficientNetB{phi}"
        assert parameters.bifpn_width % parameters.num_groups_gn == 0  # GroupNorm needs a divisor
    # EfficientDet's resolutions: 512 + 128 φ up to D4, then 1280 (D5), and here 1408 and 1536.
    assert [PHI_PARAMETERS[phi].input_size for phi in range(5)] == [512 + 128 * phi for phi in range(5)]
    assert [PHI_PARAMETERS[phi].input_size for phi in (5, 6, 7)] == [1280, 1408, 1536]


def test_loss_weights_and_linemod_camera_are_the_papers():
    assert LOSS_WEIGHTS == {"classification": 1.0, "regression": 1.0, "transformation": 0.02}  # eq. 12
    assert LINEMOD_CAMERA_MATRIX[0, 0] == 572.4114 and LINEMOD_CAMERA_MATRIX[1, 2] == 242.04899
