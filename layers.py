"""Custom in-graph layers of EfficientPose, all serialisable (``safe_mode=True`` loads them).

Layers that need the anchors (``RegressBoxes``, ``RegressTranslation``) keep only the input size in
their config and regenerate them (``core.anchors.anchors_for_shape``) when built: graph constants,
not weights, so weight files stay independent of the input size.

Example:
    >>> import numpy as np
    >>> fuse = wBiFPNAdd()
    >>> fuse([np.ones((1, 2, 2, 4)), 3 * np.ones((1, 2, 2, 4))]).shape
    TensorShape([1, 2, 2, 4])
"""
import math

import keras
import numpy as np
import tensorflow as tf
from keras import ops

from core import anchors as anchor_lib
from core import geometry
from core.config import DEFAULT_SCORE_THRESHOLD

PACKAGE = "EfficientPose"

# Fast normalised fusion (EfficientDet, Tan et al. 2020, eq. 3): O = Σ w_i I_i / (ε + Σ w_j).
FUSION_EPSILON = 1e-4
# FilterDetections defaults: the original's IoU 0.5 and 100 detections per image.
NMS_IOU_THRESHOLD = 0.5
MAX_DETECTIONS = 100
# Candidates (anchor, class pairs) kept by score before NMS: NMS over all 49k anchors x C classes
# makes a naive graph slow on CPU; real images rarely have more than a few hundred candidates.
PRE_NMS_TOP_K = 1000
# Value of padded detection slots, as in keras-retinanet: labels and scores -1, geometry 0.
PADDING_LABEL = -1
PADDING_SCORE = -1.0


def _anchors_for(input_size):
    """(anchors (A, 4), translation_anchors (A, 3)) as float32 arrays for an (H, W) input."""
    boxes, translation_anchors = anchor_lib.anchors_for_shape(tuple(int(s) for s in input_size))
    return np.asarray(boxes, np.float32), np.asarray(translation_anchors, np.float32)


def _check_input_size(input_size, layer):
    if input_size is None or len(input_size) != 2:
        raise ValueError(f"{layer}: input_size must be (height, width), got {input_size!r}")
    return [int(s) for s in input_size]


def recover_translation_ops(center_xy, tz, fx, fy, px, py):
    """``keras.ops`` twin of ``core.geometry.recover_translation`` (paper eq. 4-5): the (..., 3)
    translation from the (..., 2) centre in pixels, the (...) depth ``tz`` and the intrinsics."""
    center_xy = ops.convert_to_tensor(center_xy)
    tz, dtype = ops.expand_dims(ops.convert_to_tensor(tz, center_xy.dtype), -1), center_xy.dtype
    principal = ops.stack([ops.convert_to_tensor(px, dtype), ops.convert_to_tensor(py, dtype)], axis=-1)
    focal = ops.stack([ops.convert_to_tensor(fx, dtype), ops.convert_to_tensor(fy, dtype)], axis=-1)
    # Whole (..., 2) tensors, not per-coordinate slices: fewer graph ops over all 49k anchors.
    txy = (center_xy - principal) * (tz / focal)
    return ops.concatenate([txy, ops.broadcast_to(tz, ops.shape(txy[..., :1]))], axis=-1)


@keras.saving.register_keras_serializable(package=PACKAGE)
class wBiFPNAdd(keras.layers.Layer):  # the original's name, kept for familiarity
    """Fast normalised weighted fusion of same-shaped feature maps (EfficientDet eq. 3).

    One scalar weight per input, kept non-negative by a ReLU, normalised by their sum plus
    ``epsilon``. Weights start at 1/n, i.e. a plain average.

    Args:
        epsilon (float): added to the weight sum; 1e-4 as in EfficientDet.
        **kwargs: ``keras.layers.Layer`` arguments (name, dtype, ...).
    """

    def __init__(self, epsilon=FUSION_EPSILON, **kwargs):
        super().__init__(**kwargs)
        self.epsilon = float(epsilon)

    def build(self, input_shape):
        num_inputs = len(input_shape)
        self.fusion_weights = self.add_weight(
            name="fusion_weights",
            shape=(num_inputs,),
            initializer=keras.initializers.Constant(1.0 / num_inputs),
            trainable=True,
        )

    def call(self, inputs):
        weights = ops.relu(self.fusion_weights)
        weights = weights / (ops.sum(weights) + self.epsilon)  # a running sum: stacking would copy
        fused = inputs[0] * weights[0]
        for index in range(1, len(inputs)):
            fused = fused + inputs[index] * weights[index]
        return fused

    def compute_output_shape(self, input_shape):
        return input_shape[0]

    def get_config(self):
        return {**super().get_config(), "epsilon": self.epsilon}


class DecodingLayer(keras.layers.Layer):
    """Base of the geometry decoding layers: they compute in float32 under every dtype policy.

    Under ``mixed_float16`` the network's outputs are float16, and float16 cannot hold pixel
    coordinates shifted for class-aware NMS or translations of a metre to the millimetre
    (its spacing is 1 above 1024); ``tf.image`` NMS also refuses float16 boxes with a float32
    threshold. Keras casts the floating inputs of a float32 layer to float32, so decoding and NMS
    run as in full precision. An explicit ``dtype`` argument still wins.
    """

    def __init__(self, **kwargs):
        kwargs.setdefault("dtype", "float32")
        super().__init__(**kwargs)


@keras.saving.register_keras_serializable(package=PACKAGE)
class RegressBoxes(DecodingLayer):
    """Decodes EfficientDet box deltas (ty, tx, th, tw) into x1, y1, x2, y2 boxes in input pixels.

    cy = ty · h_a + cy_a, cx = tx · w_a + cx_a, h = exp(th) · h_a, w = exp(tw) · w_a: the
    original EfficientPose's ``bbox_transform_inv`` (no scale factors); the NumPy reference is
    ``anchors.decode_box_deltas``.

    Args:
        input_size (tuple[int, int]): (height, width) of the network input the anchors belong to.
        **kwargs: ``keras.layers.Layer`` arguments.

    Call args:
        deltas: (B, A, 4) predicted deltas.

    Returns:
        (B, A, 4) boxes, input pixels.
    """

    def __init__(self, input_size, **kwargs):
        super().__init__(**kwargs)
        self.input_size = _check_input_size(input_size, "RegressBoxes")
        boxes = _anchors_for(self.input_size)[0]
        sizes = boxes[:, 2:] - boxes[:, :2]
        # (cy, cx) and (h, w) of the anchors, in the deltas' (y, x) order.
        self._anchor_centres = (boxes[:, 1::-1] + sizes[:, ::-1] / 2).astype(np.float32)
        self._anchor_sizes = sizes[:, ::-1].astype(np.float32)

    def call(self, deltas):
        centres = ops.convert_to_tensor(self._anchor_centres, dtype=deltas.dtype)[None]
        sizes = ops.convert_to_tensor(self._anchor_sizes, dtype=deltas.dtype)[None]
        centre_yx = deltas[..., :2] * sizes + centres
        half_size_yx = ops.exp(deltas[..., 2:]) * sizes / 2
        corners_yx = ops.concatenate([centre_yx - half_size_yx, centre_yx + half_size_yx], axis=-1)
        return ops.take(corners_yx, [1, 0, 3, 2], axis=-1)  # (y1, x1, y2, x2) -> (x1, y1, x2, y2)

    def compute_output_shape(self, input_shape):
        return input_shape

    def get_config(self):
        return {**super().get_config(), "input_size": list(self.input_size)}

    @classmethod
    def from_config(cls, config):
        if "mean" in config or "std" in config:
            raise ValueError(
                "this model was saved by version 0.1 of this project, whose box deltas were keras-retinanet "
                "corner deltas (mean/std) with ratio-major anchors; it cannot be decoded with the original's "
                "numerics used since (docs/CONVENTIONS.md). Retrain it"
            )
        return cls(**config)


@keras.saving.register_keras_serializable(package=PACKAGE)
class ClipBoxes(DecodingLayer):
    """Clips boxes to the image: x to [0, W - 1], y to [0, H - 1] (as keras-retinanet).

    Call args:
        inputs: [image (B, H, W, C), boxes (B, A, 4) x1, y1, x2, y2 in pixels of ``image``].

    Returns:
        (B, A, 4) clipped boxes.
    """

    def call(self, inputs):
        image, boxes = inputs
        shape = ops.shape(image)
        height = ops.cast(shape[1], boxes.dtype)
        width = ops.cast(shape[2], boxes.dtype)
        upper = ops.stack([width, height, width, height]) - 1.0
        return ops.minimum(ops.maximum(boxes, 0.0), upper)

    def compute_output_shape(self, input_shape):
        return input_shape[1]


@keras.saving.register_keras_serializable(package=PACKAGE)
class RegressTranslation(DecodingLayer):
    """Adds the stride-normalised centre offsets to the translation anchors.

    c = anchor centre + offset · stride, in input (resized) pixels; t_z passes through.

    Args:
        input_size (tuple[int, int]): (height, width) of the network input.
        **kwargs: ``keras.layers.Layer`` arguments.

    Call args:
        raw_translation: (B, A, 3) = (offset_x, offset_y, t_z as predicted).

    Returns:
        (B, A, 3) = (c_x, c_y, t_z), centre in input pixels.
    """

    def __init__(self, input_size, **kwargs):
        super().__init__(**kwargs)
        self.input_size = _check_input_size(input_size, "RegressTranslation")
        translation_anchors = _anchors_for(self.input_size)[1]
        # One multiply-add over (B, A, 3): scale (stride, stride, 1), offset (x, y, 0).
        stride = translation_anchors[:, 2:3]
        self._scale = np.concatenate([stride, stride, np.ones_like(stride)], axis=1)
        self._offset = np.concatenate([translation_anchors[:, 0:2], np.zeros_like(stride)], axis=1)

    def call(self, raw_translation):
        scale = ops.convert_to_tensor(self._scale, dtype=raw_translation.dtype)[None]
        offset = ops.convert_to_tensor(self._offset, dtype=raw_translation.dtype)[None]
        return raw_translation * scale + offset

    def compute_output_shape(self, input_shape):
        return input_shape

    def get_config(self):
        return {**super().get_config(), "input_size": list(self.input_size)}


@keras.saving.register_keras_serializable(package=PACKAGE)
class CalculateTxTy(DecodingLayer):
    """Full translation from the centre point, t_z and the camera input (paper eq. 4-5).

    t_z = t_z,net · translation_scale; the centre is mapped back to the original image
    (c / image_scale) and t_x, t_y follow from ``geometry.recover_translation_ops`` with the
    original image's f_x, f_y, p_x, p_y. No camera defaults are hidden here: everything comes from
    the ``camera_parameters`` input (docs/CONVENTIONS.md).

    Call args:
        inputs: [center_tz (B, A, 3) from ``RegressTranslation``,
                 camera_parameters (B, 6) = (f_x, f_y, p_x, p_y, translation_scale, image_scale)].

    Returns:
        (B, A, 3) translation in the dataset unit.
    """

    def call(self, inputs):
        center_tz, camera_parameters = inputs
        camera = ops.cast(camera_parameters, center_tz.dtype)[:, None, :]
        fx, fy = camera[..., geometry.CAMERA_FX], camera[..., geometry.CAMERA_FY]
        px, py = camera[..., geometry.CAMERA_PX], camera[..., geometry.CAMERA_PY]
        translation_scale = camera[..., geometry.CAMERA_TRANSLATION_SCALE]
        image_scale = camera[..., geometry.CAMERA_IMAGE_SCALE]
        center_original = center_tz[..., 0:2] / image_scale[..., None]
        tz = center_tz[..., 2] * translation_scale
        return recover_translation_ops(center_original, tz, fx, fy, px, py)

    def compute_output_shape(self, input_shape):
        return input_shape[0]


@keras.saving.register_keras_serializable(package=PACKAGE)
class ScaleRotation(keras.layers.Layer):
    """Multiplies the raw rotation head output by a constant (π: the head predicts r / π).

    Predicting r / π keeps the head's outputs near unit scale, as in the original EfficientPose.

    Args:
        factor (float): the scale, π by default.
        **kwargs: ``keras.layers.Layer`` arguments.
    """

    def __init__(self, factor=math.pi, **kwargs):
        super().__init__(**kwargs)
        self.factor = float(factor)

    def call(self, inputs):
        return inputs * self.factor

    def compute_output_shape(self, input_shape):
        return input_shape

    def get_config(self):
        return {**super().get_config(), "factor": self.factor}


@keras.saving.register_keras_serializable(package=PACKAGE)
class BatchNormalization(keras.layers.BatchNormalization):
    """``keras.layers.BatchNormalization`` whose moving variance follows the UNBIASED batch variance.

    As Keras 2 (TensorFlow's fused batch norm), with which the original trained: the moving variance
    moves towards variance · n / (n − 1), n = values per channel in the batch; Keras 3 uses the
    biased variance (docs/CONVENTIONS.md, Network numerics). Inference mode, the weights, the config
    and the class name are keras' own (``.weights.h5`` layer groups are unchanged). Training mode on
    4-D float32 runs TensorFlow's fused kernel (keras.ops has none), whose gradient is one kernel, not
    ~20 element-wise ops over the activation: a quarter of the CPU train step (docs/benchmarks.md).
    """

    def call(self, inputs, training=None, mask=None):
        if not (training and self.trainable) or mask is not None or self.renorm or self.synchronized:
            return super().call(inputs, training=training, mask=mask)
        x = ops.cast(inputs, keras.backend.result_type(inputs.dtype, "float32"))
        rank, scaled = len(x.shape), self.scale and self.center
        channel_axis = self.axis % rank
        if keras.backend.backend() == "tensorflow" and rank == 4 and channel_axis == 3 and x.dtype == "float32" and scaled:
            empty = tf.zeros([0], "float32")
            outputs, mean, unbiased, _, _, _ = tf.raw_ops.FusedBatchNormV3(  # returns the unbiased variance
                x=x, scale=ops.cast(self.gamma, "float32"), offset=ops.cast(self.beta, "float32"), mean=empty,
                variance=empty, epsilon=self.epsilon, exponential_avg_factor=1.0, data_format="NHWC", is_training=True)
        else:
            mean, variance = ops.moments(x, axes=[axis for axis in range(rank) if axis != channel_axis])
            count = ops.cast(ops.size(x) // x.shape[channel_axis], x.dtype)
            unbiased = variance * (count / ops.maximum(count - 1.0, 1.0))
            gamma = ops.cast(self.gamma, x.dtype) if self.scale else None
            beta = ops.cast(self.beta, x.dtype) if self.center else None
            outputs = ops.batch_normalization(x, mean, variance, axis=channel_axis, offset=beta, scale=gamma,
                                              epsilon=self.epsilon)  # fmt: skip
        momentum = self.momentum
        self.moving_mean.assign(ops.cast(self.moving_mean, x.dtype) * momentum + mean * (1.0 - momentum))
        self.moving_variance.assign(ops.cast(self.moving_variance, x.dtype) * momentum + unbiased * (1.0 - momentum))
        return ops.cast(outputs, self.compute_dtype)


@keras.saving.register_keras_serializable(package=PACKAGE)
class GroupNormalization(keras.layers.GroupNormalization):
    """``keras.layers.GroupNormalization`` with its statistics taken per channel first.

    The same layer, weights and config as keras'. The moments are taken per channel over the
    spatial axes and combined into group moments with the law of total variance, then applied as
    one multiply-add (docs/CONVENTIONS.md, Network numerics): equal to keras' up to float rounding
    (tests/test_layers.py) and faster on CPU. Other axes fall back to keras' code.
    """

    def call(self, inputs):
        rank = len(inputs.shape)
        if rank < 3 or self.axis not in (-1, rank - 1):
            return super().call(inputs)
        channels = inputs.shape[-1]
        per_group = channels // self.groups
        x = ops.cast(inputs, keras.backend.result_type(inputs.dtype, "float32"))
        channel_mean, channel_variance = ops.moments(x, axes=list(range(1, rank - 1)))
        channel_mean = ops.reshape(channel_mean, (-1, self.groups, per_group))
        channel_variance = ops.reshape(channel_variance, (-1, self.groups, per_group))
        group_mean = ops.mean(channel_mean, axis=-1, keepdims=True)
        group_variance = ops.mean(channel_variance + ops.square(channel_mean - group_mean), axis=-1, keepdims=True)
        scale = ops.rsqrt(group_variance + self.epsilon)
        if self.scale:
            scale = scale * ops.reshape(ops.cast(self.gamma, x.dtype), (self.groups, per_group))
        scale = ops.broadcast_to(scale, ops.shape(channel_mean))
        shift = -group_mean * scale
        if self.center:
            shift = shift + ops.reshape(ops.cast(self.beta, x.dtype), (self.groups, per_group))
        broadcast = (-1,) + (1,) * (rank - 2) + (channels,)
        outputs = x * ops.reshape(scale, broadcast) + ops.reshape(shift, broadcast)
        return ops.cast(outputs, self.compute_dtype)


@keras.saving.register_keras_serializable(package=PACKAGE)
class RescaleBoxes(DecodingLayer):
    """Maps detected boxes from input pixels to original-image pixels (divide by image_scale).

    Padded detections (label -1) keep their zero boxes.

    Call args:
        inputs: [boxes (B, D, 4), labels (B, D), camera_parameters (B, 6)].

    Returns:
        (B, D, 4) boxes in original-image pixels.
    """

    def call(self, inputs):
        boxes, labels, camera_parameters = inputs
        image_scale = ops.cast(camera_parameters[:, geometry.CAMERA_IMAGE_SCALE], boxes.dtype)[:, None, None]
        valid = ops.cast(labels >= 0, boxes.dtype)[..., None]
        return boxes / image_scale * valid

    def compute_output_shape(self, input_shape):
        return input_shape[0]


@keras.saving.register_keras_serializable(package=PACKAGE)
class FilterDetections(DecodingLayer):
    """Class-aware NMS that carries rotations and translations through.

    Steps, all batched (no Python loop over classes or images):

    1. Keep the ``pre_nms_top_k`` best (anchor, class) pairs (one ``top_k`` over A·C scores): the
       same as per-class filtering while fewer pairs pass ``score_threshold``.
    2. Make NMS class-aware by shifting each candidate box by ``label · (coordinate span + 1)``, so
       boxes of different classes never overlap, then run one batched
       ``tf.image.non_max_suppression_padded``; with the batch fixed in the graph (export.py's
       batch-1 graphs) each image runs the per-image ``NonMaxSuppressionV4`` instead, which ONNX
       and OpenVINO run natively where the padded one becomes a slow ``Loop``. Both keep the
       same boxes (the export parity tests compare them).
    3. Gather boxes, scores, labels, rotations and translations of the survivors; padded slots
       get label -1, score -1 and zero geometry.

    Args:
        score_threshold (float): minimum class score of a detection.
        nms_threshold (float): IoU above which the lower-scored box of the same class is dropped.
        max_detections (int): D, detections per image.
        pre_nms_top_k (int): candidates kept before NMS.
        **kwargs: ``keras.layers.Layer`` arguments.

    Call args:
        inputs: [boxes (B, A, 4), classification (B, A, C), rotation (B, A, R), translation (B, A, 3)];
            the last two are left out for the vanilla EfficientDet.

    Returns:
        dict with ``boxes`` (B, D, 4), ``scores`` (B, D), ``labels`` (B, D) int32, and with pose
        inputs ``rotations`` (B, D, R) and ``translations`` (B, D, 3).
    """

    def __init__(
        self,
        score_threshold=DEFAULT_SCORE_THRESHOLD,
        nms_threshold=NMS_IOU_THRESHOLD,
        max_detections=MAX_DETECTIONS,
        pre_nms_top_k=PRE_NMS_TOP_K,
        **kwargs,
    ):
        super().__init__(**kwargs)
        self.score_threshold = float(score_threshold)
        self.nms_threshold = float(nms_threshold)
        self.max_detections = int(max_detections)
        self.pre_nms_top_k = int(pre_nms_top_k)

    def call(self, inputs):
        boxes, classification, *pose = inputs
        num_classes = ops.shape(classification)[2]
        flat_scores = ops.reshape(classification, (ops.shape(classification)[0], -1))
        top_k = min(self.pre_nms_top_k, int(classification.shape[1] * classification.shape[2]))
        candidate_scores, candidate_index = ops.top_k(flat_scores, k=top_k, sorted=True)
        anchor_index = candidate_index // num_classes
        candidate_labels = candidate_index % num_classes
        candidate_boxes = ops.take_along_axis(boxes, anchor_index[..., None], axis=1)

        # Wider than the span of all coordinates, so shifted boxes of two classes never touch.
        offset = ops.max(candidate_boxes) - ops.min(candidate_boxes) + 1.0
        shifted = candidate_boxes + ops.cast(candidate_labels, boxes.dtype)[..., None] * offset
        if shifted.shape[0] is None:
            selected, num_valid = self._batched_nms(shifted, candidate_scores)
        else:
            selected, num_valid = self._unrolled_nms(shifted, candidate_scores)
        valid = ops.arange(self.max_detections)[None, :] < ops.cast(num_valid, "int32")[:, None]
        selected_anchor = ops.take_along_axis(anchor_index, selected, axis=1)

        def gather_anchor(values):
            return ops.take_along_axis(values, selected_anchor[..., None], axis=1) * ops.cast(
                valid[..., None], values.dtype
            )

        scores = ops.where(valid, ops.take_along_axis(candidate_scores, selected, axis=1), PADDING_SCORE)
        labels = ops.where(valid, ops.take_along_axis(candidate_labels, selected, axis=1), PADDING_LABEL)
        detections = {"boxes": gather_anchor(boxes), "scores": scores, "labels": ops.cast(labels, "int32")}
        if pose:
            detections["rotations"] = gather_anchor(pose[0])
            detections["translations"] = gather_anchor(pose[1])
        return detections

    def _batched_nms(self, boxes, scores):
        # tf.image NMS is the only batched, padded NMS; keras.ops has none.
        return tf.image.non_max_suppression_padded(
            boxes,
            scores,
            max_output_size=self.max_detections,
            iou_threshold=self.nms_threshold,
            score_threshold=self.score_threshold,
            pad_to_max_output_size=True,
            sorted_input=True,
        )

    def _unrolled_nms(self, boxes, scores):
        # NonMaxSuppressionV4 pads to max_output_size itself and returns the valid count, which
        # TFLite (a builtin), tf2onnx and OpenVINO all convert; the variable-length V3 output is
        # padded differently by TFLite.
        selected, num_valid = [], []
        for image in range(boxes.shape[0]):
            kept, count = tf.raw_ops.NonMaxSuppressionV4(
                boxes=boxes[image],
                scores=scores[image],
                max_output_size=self.max_detections,
                iou_threshold=self.nms_threshold,
                score_threshold=self.score_threshold,
                pad_to_max_output_size=True,
            )
            selected.append(kept)
            num_valid.append(count)
        return ops.stack(selected), ops.stack(num_valid)

    def get_config(self):
        return {
            **super().get_config(),
            "score_threshold": self.score_threshold,
            "nms_threshold": self.nms_threshold,
            "max_detections": self.max_detections,
            "pre_nms_top_k": self.pre_nms_top_k,
        }
