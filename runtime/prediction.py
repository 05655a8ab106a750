"""Images in, poses out: the one preprocessing call and the one prediction loop, timed.

inference.py, benchmark.py, evaluate.py and the evaluator (hence the training callback) all run a
model through :func:`timed_prediction`: the training preprocessing per image (``prepare_inputs``),
one ``predict`` call, then the detections decoded (the kept ones, or every row with its padding
for the evaluator) with their rotation matrices. :func:`predict_frames` is the loop over many
images; :class:`StageTimes` sums up its stage times.

Example:
    >>> frames = [Frame(image_rgb, camera_matrix, tag="000003.png")]  # doctest: +SKIP
    >>> for frame, detections, seconds in predict_frames(predictor, frames, 1000.0):  # doctest: +SKIP
    ...     print(frame.tag, len(detections["scores"]), seconds[-1])
"""
import dataclasses
import time

import numpy as np

from core import geometry
from core.preprocessing import camera_parameters_vector, preprocess_image
from runtime.detections import kept_detections
from runtime.predictors import as_predictor


def prepare_inputs(image_rgb, camera_matrix, input_size, translation_scale=geometry.DEFAULT_TRANSLATION_SCALE):
    """Training's preprocessing: the network image and camera vector, batched.

    Args:
        image_rgb (np.ndarray): (H, W, 3) RGB uint8.
        camera_matrix (np.ndarray): (3, 3) of the original image.
        input_size (int): side S of the network input.
        translation_scale (float): dataset units per network depth unit.

    Returns:
        tuple[np.ndarray, np.ndarray]: (1, S, S, 3) float32 and (1, 6) float32.
    """
    image, image_scale = preprocess_image(image_rgb, input_size)
    camera = camera_parameters_vector(camera_matrix, image_scale, translation_scale)
    return image[None], camera[None]


def image_outputs(outputs, index):
    """Every output row of one image of a batch, padding (label -1) included."""
    return {name: np.asarray(value[index]) for name, value in outputs.items()}


def timed_prediction(predictor, images_rgb, camera_matrices, translation_scale=None, score_threshold=None,
                     keep_padding=False, input_size=None):
    """Images in, poses out, with the time of each stage: the one path of inference, benchmark and evaluation.

    Preprocessing is :func:`prepare_inputs` per image (batched when there are several), the network
    is one ``predict`` call, and the end-to-end time also covers decoding the detections
    (``runtime.detections.kept_detections`` and the rotation matrices).

    Args:
        predictor (runtime.Predictor | keras.Model): any runtime's predictor, or a Keras prediction
            model (``runtime.as_predictor`` wraps it).
        images_rgb (list[np.ndarray]): (H, W, 3) RGB uint8 images, already decoded.
        camera_matrices (list[np.ndarray]): (3, 3) per image.
        translation_scale (float | None): dataset units per network depth unit (None: the default,
            ``geometry.DEFAULT_TRANSLATION_SCALE``).
        score_threshold (float | None): extra threshold on the kept detections.
        keep_padding (bool): return every output row of each image, padding included (the
            evaluator's records), instead of the kept detections.
        input_size (int | None): the network input side (None: the predictor's).

    Returns:
        tuple[list[dict[str, np.ndarray]], tuple[float, float, float]]: per image the detections
        plus ``rotation_matrices`` (N, 3, 3) where the model has rotations; and (preprocessing,
        network, end to end) in seconds.
    """
    predictor = as_predictor(predictor)
    input_size = predictor.input_size if input_size is None else input_size
    if translation_scale is None:
        translation_scale = geometry.DEFAULT_TRANSLATION_SCALE
    start = time.perf_counter()
    prepared = [prepare_inputs(image, camera_matrix, input_size, translation_scale)
                for image, camera_matrix in zip(images_rgb, camera_matrices)]  # fmt: skip
    if len(prepared) == 1:
        image, camera = prepared[0]
    else:
        image, camera = (np.concatenate(parts) for parts in zip(*prepared))
    preprocessed = time.perf_counter()
    outputs = predictor.predict(image, camera)
    predicted = time.perf_counter()
    if keep_padding:
        detections = [image_outputs(outputs, index) for index in range(len(prepared))]
    else:
        detections = [kept_detections(outputs, index, score_threshold) for index in range(len(prepared))]
    for found in detections:
        if "rotations" in found:
            found["rotation_matrices"] = geometry.axis_angle_to_matrix(np.asarray(found["rotations"]).reshape(-1, 3))
    finished = time.perf_counter()
    return detections, (preprocessed - start, predicted - preprocessed, finished - start)


@dataclasses.dataclass
class Frame:
    """One image to predict.

    Attributes:
        image (np.ndarray): (H, W, 3) RGB uint8.
        camera_matrix (np.ndarray): (3, 3) of this image.
        tag (object): whatever the caller keeps with it (a name, an index, the ground truth).
    """

    image: np.ndarray
    camera_matrix: np.ndarray
    tag: object = None


def predict_frames(predictor, frames, translation_scale=None, score_threshold=None, keep_padding=False,
                   input_size=None, warm_up=False):
    """The one prediction loop: each frame through :func:`timed_prediction`, one at a time.

    Args:
        predictor (runtime.Predictor | keras.Model): see :func:`timed_prediction`.
        frames (Iterable[Frame]): the images, read as the loop goes.
        translation_scale, score_threshold, keep_padding, input_size: see :func:`timed_prediction`.
        warm_up (bool): predict the first frame once untimed first, so that graph tracing stays
            out of its time (BOP19 results report the time per image).

    Yields:
        tuple[Frame, dict[str, np.ndarray], tuple[float, float, float]]: the frame, its
        detections and its (preprocessing, network, end to end) seconds.
    """
    predictor = as_predictor(predictor)
    options = {"translation_scale": translation_scale, "score_threshold": score_threshold,
               "keep_padding": keep_padding, "input_size": input_size}  # fmt: skip
    for count, frame in enumerate(frames):
        if warm_up and count == 0:
            timed_prediction(predictor, [frame.image], [frame.camera_matrix], **options)
        (detections,), seconds = timed_prediction(predictor, [frame.image], [frame.camera_matrix], **options)
        yield frame, detections, seconds


def predict_image(predictor, image_rgb, camera_matrix, input_size=None, translation_scale=None):
    """One image's outputs, padding included (the evaluator's prediction record).

    Returns:
        dict[str, np.ndarray]: ``boxes`` (D, 4), ``scores`` (D,), ``labels`` (D,; -1 = padding),
        ``rotations`` (D, 3), ``translations`` (D, 3) and ``rotation_matrices`` (D, 3, 3).
    """
    (outputs,), _ = timed_prediction(predictor, [image_rgb], [camera_matrix], translation_scale, keep_padding=True,
                                     input_size=input_size)  # fmt: skip
    return outputs


class StageTimes:
    """Per-image stage times in seconds, summed up as medians and frames per second."""

    def __init__(self):
        self.stages = {"preprocess": [], "network": [], "total": []}

    def add(self, preprocess, network, total):
        self.stages["preprocess"].append(preprocess)
        self.stages["network"].append(network)
        self.stages["total"].append(total)

    def summary(self):
        """``images``, and with at least one: ``median_ms`` per stage, ``fps`` and ``network_fps``."""
        total = self.stages["total"]
        if not total:
            return {"images": 0}
        medians = {name: 1000.0 * float(np.median(values)) for name, values in self.stages.items()}
        return {
            "images": len(total),
            "median_ms": medians,
            "fps": len(total) / float(np.sum(total)),
            "network_fps": 1000.0 / medians["network"],
        }
