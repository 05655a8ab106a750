"""Colour augmentation: RandAugment (Cubuk et al. 2020) without geometric operations, via imgaug.

EfficientPose (Bukschat & Vetter 2020, Sec. 3.5) keeps only the operations that leave the
pose untouched, and adds channel-wise Gaussian noise to the pool of operations, as the
original implementation does. Per image, n ∈ [1, 3] distinct operations are drawn at a strength
m ∈ [1, 14]; with probability 0.02 the image is left as it is.

Example:
    >>> import numpy as np
    >>> augmenter = ColorAugmenter()
    >>> image = np.full((32, 32, 3), 128, np.uint8)
    >>> augmenter(image, np.random.default_rng(0)).shape
    (32, 32, 3)
"""
import imgaug.augmenters as iaa
import numpy as np
from imgaug.augmenters import pillike

# Paper, Sec. 3.5: number of operations and strength drawn per image, both inclusive.
NUM_OPERATIONS_RANGE = (1, 3)
MAGNITUDE_RANGE = (1, 14)
SKIP_PROBABILITY = 0.02
# imgaug's RandAugment scales magnitudes on [0, 30]; strength m maps to the level m / 30, and the
# operation parameters below are imgaug's RandAugment ones at that level.
MAX_MAGNITUDE = 30.0
# Channel-wise additive Gaussian noise with standard deviation m / 100 * 255 (EfficientPose).
NOISE_SCALE_PER_MAGNITUDE = 255.0 / 100.0
MAX_ENHANCE_DEVIATION = 0.9  # PIL enhance factor 1 ± 0.9 * level
MAX_POSTERIZE_BITS_REMOVED = 6
MAX_CUTOUT_FRACTION = 20.0 / 32.0
CUTOUT_FILL = 128
# PIL's ImageFilter.SMOOTH and ImageFilter.BLUR kernels. Applied with imgaug's Convolve
# (cv2.filter2D): the same filters as pillike.FilterSmooth/FilterBlur at a fraction of the cost,
# which matters for the 40 ms per-sample budget.
SMOOTH_KERNEL = np.array([[1, 1, 1], [1, 5, 1], [1, 1, 1]], dtype=np.float32) / 13.0
BLUR_KERNEL = np.array(
    [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 0, 0, 0, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]], dtype=np.float32
) / 16.0
_IDENTITY_3X3 = np.pad(np.ones((1, 1), dtype=np.float32), 1)


def _enhance_factor(level, rng):
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return 1.0 + sign * MAX_ENHANCE_DEVIATION * level


def _enhance(enhancer):
    return lambda level, rng: enhancer(factor=_enhance_factor(level, rng))


def _sharpness(level, rng):
    # PIL's EnhanceSharpness blends the image with its SMOOTH-filtered copy,
    # factor * image + (1 - factor) * smooth(image): one linear filter.
    factor = _enhance_factor(level, rng)
    return iaa.Convolve(matrix=factor * _IDENTITY_3X3 + (1.0 - factor) * SMOOTH_KERNEL)


def _posterize(level, rng):
    return pillike.Posterize(nb_bits=8 - int(MAX_POSTERIZE_BITS_REMOVED * level))


def _solarize(level, rng):
    return pillike.Solarize(p=1.0, threshold=256 - int(256 * level))


def _cutout(level, rng):
    return iaa.Cutout(nb_iterations=1, size=max(MAX_CUTOUT_FRACTION * level, 1e-3), squared=True,
                      fill_mode="constant", cval=CUTOUT_FILL)


def _noise(level, rng):
    return iaa.AdditiveGaussianNoise(scale=level * MAX_MAGNITUDE * NOISE_SCALE_PER_MAGNITUDE, per_channel=True)


# Every operation is built from (level in [0, 1], rng); magnitude-free ones ignore both.
OPERATIONS = {
    "autocontrast": lambda level, rng: pillike.Autocontrast(cutoff=0),
    "equalize": lambda level, rng: pillike.Equalize(),
    "invert": lambda level, rng: iaa.Invert(p=1.0),
    "posterize": _posterize,
    "solarize": _solarize,
    "color": _enhance(pillike.EnhanceColor),
    "contrast": _enhance(pillike.EnhanceContrast),
    "brightness": _enhance(pillike.EnhanceBrightness),
    "sharpness": _sharpness,
    "cutout": _cutout,
    "blur": lambda level, rng: iaa.Convolve(matrix=BLUR_KERNEL),
    "smooth": lambda level, rng: iaa.Convolve(matrix=SMOOTH_KERNEL),
    "noise": _noise,
}


class ColorAugmenter:
    """RandAugment without geometry plus channel-wise Gaussian noise, reproducible per call.

    Everything random (skip, n, m, the operations, their signs and imgaug's own draws) comes
    from the ``rng`` passed in, so a sample's augmentation depends only on its random stream.

    Args:
        num_operations_range (tuple[int, int]): inclusive range of n.
        magnitude_range (tuple[int, int]): inclusive range of m.
        skip_probability (float): chance to return the image unchanged.
        operations (Iterable[str] | None): subset of ``OPERATIONS`` names (default: all).
    """

    def __init__(self, num_operations_range=NUM_OPERATIONS_RANGE, magnitude_range=MAGNITUDE_RANGE,
                 skip_probability=SKIP_PROBABILITY, operations=None):
        self.num_operations_range = tuple(num_operations_range)
        self.magnitude_range = tuple(magnitude_range)
        self.skip_probability = float(skip_probability)
        self.operations = list(OPERATIONS if operations is None else operations)
        unknown = [name for name in self.operations if name not in OPERATIONS]
        if unknown:
            raise ValueError(f"unknown colour operations {unknown}; known: {sorted(OPERATIONS)}")

    def draw(self, rng):
        """The random choices of one call: None (skip) or (operation names, magnitude m)."""
        if rng.random() < self.skip_probability:
            return None
        num_operations = int(rng.integers(self.num_operations_range[0], self.num_operations_range[1] + 1))
        magnitude = int(rng.integers(self.magnitude_range[0], self.magnitude_range[1] + 1))
        chosen = rng.choice(len(self.operations), size=min(num_operations, len(self.operations)), replace=False)
        return [self.operations[i] for i in chosen], magnitude

    def __call__(self, image, rng):
        """Augments one RGB uint8 image.

        Args:
            image (np.ndarray): (H, W, 3) uint8.
            rng (np.random.Generator): the sample's random stream.

        Returns:
            np.ndarray: (H, W, 3) uint8.
        """
        choice = self.draw(rng)
        if choice is None:
            return image
        names, magnitude = choice
        level = magnitude / MAX_MAGNITUDE
        pipeline = iaa.Sequential([OPERATIONS[name](level, rng) for name in names])
        # Reseeds every child too: a seed given to the constructor would reach only the parent.
        pipeline.seed_(int(rng.integers(0, 2**31 - 1)))
        return pipeline(image=image)
