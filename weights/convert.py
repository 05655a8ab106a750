"""Our network with the original EfficientPose's wiring, filled from one of its Keras 2 ``.h5`` files.

This module sits above ``model`` (it builds the network); ``weights.original`` and
``weights.loading`` sit below it, so that ``model`` can load weights strictly without a cycle.

Example:
    >>> training_model, prediction_model = build_converted_model("phi_0_linemod_best_ADD.h5", 0, 1)  # doctest: +SKIP
"""
import model as model_lib
from core.config import DEFAULT_SCORE_THRESHOLD, PHI_PARAMETERS
from weights.loading import load_original_weights
from weights.original import WeightsFormatError, read_original_weights


def build_converted_model(path, phi, num_classes, score_threshold=DEFAULT_SCORE_THRESHOLD, **build_options):
    """Builds our network with the original's wiring and loads an original file into it (strict).

    Args:
        path (str): the original file.
        phi (int): φ of the file.
        num_classes (int): its class count.
        score_threshold (float): of the prediction model.
        **build_options: more ``model.build_EfficientPose`` arguments (e.g. ``input_size``).

    Returns:
        tuple[keras.Model, keras.Model]: training and prediction models.

    Raises:
        WeightsFormatError: the file is not the original's or is of another φ / class count.
    """
    original = read_original_weights(path)  # format errors before a network is built
    file_classes, file_width = original.class_count_and_width()
    expected_width = PHI_PARAMETERS[phi].bifpn_width
    if file_classes is not None and (file_classes != num_classes or file_width != expected_width):
        raise WeightsFormatError(
            f"{path}: the file looks like {original.describe()}, but φ={phi} with {num_classes} "
            f"class{'es' if num_classes != 1 else ''} was asked for; pass --phi and --num-classes to match the file"
        )
    training_model, prediction_model = model_lib.build_EfficientPose(
        phi, num_classes, score_threshold=score_threshold, original_bifpn_outputs=True,
        pose_heads=original.has_pose_heads(), **build_options)  # fmt: skip
    load_original_weights(training_model, path)
    return training_model, prediction_model
