"""The one preprocessing of an image and its camera: what training, evaluation, inference, export
checks and benchmarks feed the network (docs/CONVENTIONS.md, Preprocessing)."""
import cv2
import numpy as np

from core.config import DEFAULT_TRANSLATION_SCALE, IMAGENET_MEAN_RGB

# ImageNet statistics of RGB values in [0, 1]: the network normalises (x / 255 - mean) / std in-graph
# (model._set_imagenet_normalization), as the original EfficientPose does in its generator.
# The padding pixel: the original pads with 0 after normalisation, i.e. with the mean pixel.
PAD_PIXEL = tuple(255.0 * mean for mean in IMAGENET_MEAN_RGB)

def resize_image(image, input_size):
    """Resizes so that the longer side is ``input_size`` (cv2.INTER_LINEAR).

    Args:
        image (np.ndarray): (H, W, 3) image.
        input_size (int): target length of the longer side.

    Returns:
        tuple[np.ndarray, float]: the resized image (same dtype) and the factor image_scale.
    """
    height, width = image.shape[:2]
    image_scale = input_size / max(height, width)
    resized_width = min(input_size, round(width * image_scale))
    resized_height = min(input_size, round(height * image_scale))
    resized = cv2.resize(image, (resized_width, resized_height), interpolation=cv2.INTER_LINEAR)
    return resized, float(image_scale)


def pad_image(image, input_size):
    """Pads right and bottom to (S, S, 3) float32 with the mean pixel (``PAD_PIXEL``).

    The original normalises first and pads with 0, so its padding is the mean pixel; padding
    with the same value here gives the network the same input.
    """
    padded = np.empty((input_size, input_size, 3), dtype=np.float32)
    padded[...] = PAD_PIXEL
    padded[: image.shape[0], : image.shape[1]] = image
    return padded


def preprocess_image(image, input_size):
    """Resizes the longer side to ``input_size`` and pads right and bottom to a square (mean pixel).

    Pixel values stay in [0, 255]: ``keras.applications.EfficientNet*`` normalises in-graph.

    Args:
        image (np.ndarray): (H, W, 3) RGB uint8.
        input_size (int): side S of the square network input.

    Returns:
        tuple[np.ndarray, float]: (S, S, 3) float32 image and the resize factor image_scale.
    """
    resized, image_scale = resize_image(image, input_size)
    return pad_image(resized, input_size), image_scale


def camera_parameters_vector(camera_matrix, image_scale, translation_scale=DEFAULT_TRANSLATION_SCALE):
    """The camera input a = (f_x, f_y, p_x, p_y, translation_scale, image_scale).

    Args:
        camera_matrix (np.ndarray): (3, 3) K of the original, un-resized image.
        image_scale (float): factor from :func:`preprocess_image`.
        translation_scale (float): dataset units per network depth unit.

    Returns:
        np.ndarray: (6,) float32.
    """
    K = np.asarray(camera_matrix, dtype=np.float64)
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], translation_scale, image_scale], dtype=np.float32)
