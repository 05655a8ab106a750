"""The export check: an export loaded back and compared with its Keras model on the same inputs.

At f32 the kept detections must match and every value agree within ``PARITY_RTOL``
(``runtime.detections.compare_outputs``); at bf16 and int8 the confident detections must match and
the drift is reported (``runtime.detections.detection_drift``).

Example:
    >>> verify(prediction_model, "model.onnx", "onnx")["detections"]  # doctest: +SKIP
    3
"""
import cv2
import numpy as np

from core import geometry
from core.preprocessing import camera_parameters_vector
from runtime.detections import ParityError, compare_outputs, detection_drift
from runtime.export.common import ExportError
from runtime.keras_predictors import KerasPredictor, get_score_threshold
from runtime.loading import load_predictor

# The default parity image: uniform noise on a grid of one cell per PARITY_NOISE_CELL pixels,
# upsampled bicubically. Per-pixel noise is far outside what a trained network has seen: a trained
# model then fires everywhere with sigmoid scores saturated at exactly 1.0, whose order (and so NMS'
# choice among them) is arbitrary on either runtime, and the check fails a correct export.
PARITY_NOISE_CELL = 16


def parity_inputs(input_size, seed=0, image=None):
    """Inputs for the parity check: a given preprocessed image, or a reproducible smooth random one.

    Args:
        input_size (int): S.
        seed (int): seed of the random image.
        image (np.ndarray | None): (S, S, 3) float32 preprocessed image to use instead.

    Returns:
        tuple: image (1, S, S, 3) float32 in [0, 255], camera_parameters (1, 6) float32 (Linemod
        camera, translation scale 1000, image scale S / 640).
    """
    if image is None:
        cells = max(1, input_size // PARITY_NOISE_CELL)
        coarse = np.random.default_rng(seed).uniform(0.0, 255.0, (cells, cells, 3)).astype(np.float32)
        image = np.clip(cv2.resize(coarse, (input_size, input_size), interpolation=cv2.INTER_CUBIC), 0.0, 255.0)
    image_scale = input_size / geometry.LINEMOD_IMAGE_SIZE[0]
    camera = camera_parameters_vector(geometry.LINEMOD_CAMERA_MATRIX, image_scale, geometry.DEFAULT_TRANSLATION_SCALE)[None]
    return np.asarray(image, np.float32)[None], camera


def verify(prediction_model, path, export_format, threads=None, image=None, precision="f32", camera=None):
    """Loads an export back and compares it with the Keras model on the same inputs.

    Args:
        prediction_model (keras.Model): the Keras prediction model.
        path (str): the export.
        export_format (str): its format.
        threads (int | None): runtime threads.
        image (np.ndarray | None): (S, S, 3) preprocessed image; a random one by default.
        precision (str): below f32 the detections must agree, the drift is reported
            (``runtime.detections.detection_drift``).
        camera (np.ndarray | None): (6,) camera parameters of ``image`` (default: Linemod's).

    Returns:
        dict: see ``runtime.detections.compare_outputs`` (and ``max_absolute_error`` below f32).

    Raises:
        ExportError: the export's detections differ from the Keras model's.
    """
    keras_predictor = KerasPredictor(prediction_model)
    threshold = get_score_threshold(prediction_model)
    # At the graph's own threshold: every detection the export can give is compared.
    exported = load_predictor(path, backend=export_format, threads=threads, score_threshold=threshold)
    image, default_camera = parity_inputs(keras_predictor.input_size, image=image)
    camera = default_camera if camera is None else np.asarray(camera, np.float32).reshape(1, 6)
    reference, candidate = keras_predictor.predict(image, camera), exported.predict(image, camera)
    try:
        if precision != "f32":
            return detection_drift(reference, candidate, score_threshold=threshold)
        return compare_outputs(reference, candidate, score_threshold=threshold)
    except ParityError as error:
        raise ExportError(str(error)) from error
