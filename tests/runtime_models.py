"""Tiny hand-built models with the predictor's inputs and outputs, for the runtime tests (no training, no φ=0)."""
import numpy as np


def tiny_onnx(path, size=8):
    """An ONNX model: the score is the image mean, the box the camera's first four values, the label
    the score cast to an integer (0 for scores in [0, 1)).

    Args:
        path (pathlib.Path): the ``.onnx`` file to write.
        size (int): the image side S of the (1, S, S, 3) input.

    Returns:
        pathlib.Path: ``path``.
    """
    import onnx
    from onnx import TensorProto, helper

    nodes = [
        helper.make_node("ReduceMean", ["image"], ["mean"], keepdims=0, axes=[1, 2, 3]),
        helper.make_node("Unsqueeze", ["mean", "one"], ["scores"]),
        helper.make_node("Slice", ["camera_parameters", "zero", "four", "one"], ["first_four"]),
        helper.make_node("Unsqueeze", ["first_four", "one"], ["boxes"]),
        helper.make_node("Cast", ["scores"], ["labels"], to=TensorProto.INT32),
    ]
    constants = [helper.make_tensor(name, TensorProto.INT64, [1], [value])
                 for name, value in (("zero", 0), ("one", 1), ("four", 4))]
    graph = helper.make_graph(
        nodes, "tiny",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, size, size, 3]),
         helper.make_tensor_value_info("camera_parameters", TensorProto.FLOAT, [1, 6])],
        [helper.make_tensor_value_info("boxes", TensorProto.FLOAT, [1, 1, 4]),
         helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, 1]),
         helper.make_tensor_value_info("labels", TensorProto.INT32, [1, 1])],
        initializer=constants,
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)]), str(path))
    return path


def constant_image(value, size=8):
    """A (1, S, S, 3) float32 image whose every pixel is ``value`` (the tiny model's score)."""
    return np.full((1, size, size, 3), value, np.float32)
