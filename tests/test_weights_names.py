"""weights.names: the original's layer paths, worked out by hand from its naming scheme."""
import pytest

from weights.names import original_layer_path


@pytest.mark.parametrize("ours, original", [
    # BiFPN cell 1, node 4: its features are numbered after the 5 inputs, so op_after_combine 5 + 4.
    ("bifpn1_node4_conv", "fpn_cells/cell_1/fnode4/op_after_combine9/conv"),
    ("bifpn2_node7_bn", "fpn_cells/cell_2/fnode7/op_after_combine12/bn"),
    ("bifpn0_node3_add", "fpn_cells/cell_0/fnode3/add"),
    # The first cell's input convolution of P4 for node 2: resample_0_{4 - 3}_{5 + 2}.
    ("bifpn0_node2_input_p4_conv", "fpn_cells/cell_0/fnode2/resample_0_1_7/conv2d"),
    ("resample_p6_bn", "resample_p6/bn"),
    ("class_net_conv0", "class_net/class_net/class-0"),
    ("box_net_2_norm_p5", "box_net/box_net/box-2-bn-5"),
    ("rotation_net_1_norm_p3", "rotation_net/rotation_net/rotation-1-gn-3"),
    ("translation_net_init_xy", "translation_net/translation_net/translation-xy-init-predict"),
    ("rotation_net_iter_conv0", "rotation_net/iterative_rotation_subnet/iterative_rotation_subnet/iterative-rotation-sub-0"),
    ("block2b_expand_conv", "block2b_expand_conv"),
    ("image_normalization", None),
])  # fmt: skip
def test_original_layer_paths(ours, original):
    assert original_layer_path(ours) == original
