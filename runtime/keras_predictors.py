"""The Keras backend: a prediction model in memory behind the ``runtime.predictors.Predictor`` interface.

:class:`KerasPredictor` runs a finished model through ``tf.function`` (batch norms folded);
:class:`LiveKerasPredictor` one that is still training. The score threshold of a Keras model sits
in its ``FilterDetections`` layer: :func:`get_score_threshold` and :func:`set_score_threshold`
read and change it (an export keeps the one it was made with, ``runtime.metadata``).

Example:
    >>> set_score_threshold(prediction_model, 0.5)  # doctest: +SKIP
    >>> outputs = KerasPredictor(prediction_model).predict(image[None], camera_parameters[None])  # doctest: +SKIP
"""
from layers import FilterDetections
from runtime.folding import fold_batch_normalization
from runtime.predictors import (  # noqa: F401  (LiveKerasPredictor and as_predictor: also reached from here)
    OUTPUT_NAMES,
    LiveKerasPredictor,
    ModelLoadError,
    Predictor,
    as_predictor,
)


def _filter_layer(prediction_model):
    found = [layer for layer in prediction_model.layers if isinstance(layer, FilterDetections)]
    if len(found) != 1:
        raise ModelLoadError(f"expected one FilterDetections layer in the prediction model, found {len(found)}")
    return found[0]


def has_filter_layer(prediction_model):
    """True when a Keras model has a ``FilterDetections`` layer (its own NMS and score threshold)."""
    return any(isinstance(layer, FilterDetections) for layer in prediction_model.layers)


def get_score_threshold(prediction_model):
    """The FilterDetections score threshold of a Keras prediction model."""
    return float(_filter_layer(prediction_model).score_threshold)


def set_score_threshold(prediction_model, score_threshold):
    """Changes the FilterDetections score threshold of a Keras prediction model in place.

    The layer reads the attribute when traced, so predictors created afterwards use it.

    Args:
        prediction_model (keras.Model): model containing one ``FilterDetections`` layer.
        score_threshold (float): new threshold.
    """
    _filter_layer(prediction_model).score_threshold = float(score_threshold)


class KerasPredictor(Predictor):
    """A Keras prediction model, called through ``tf.function`` traced once per batch size.

    With ``fixed_batch`` (the default) each batch size gets its own trace with the batch fixed in
    the input signature. ``FilterDetections`` then runs the per-image NMS op instead of
    ``tf.image.non_max_suppression_padded``, whose ``While`` loop is slower even without
    detections (README, Benchmark); both keep the same detections (``tests/e2e/test_inference.py``
    compares them). ``fixed_batch=False`` keeps one trace with a free batch size, as a
    SavedModel's signature has.

    Args:
        model (keras.Model): the prediction model of ``build_EfficientPose``.
        path (str): where it came from, for messages.
        fold_batch_norm (bool): run a copy with the batch norms folded into the convolutions
            (``runtime.folding.fold_batch_normalization``: same outputs, faster). The copy holds the
            weights of the moment it is made, so pass False for a model that is still training.
        fixed_batch (bool): one trace per batch size with the batch fixed (fast NMS), or one
            trace with a free batch size.
    """

    backend = "keras"

    def __init__(self, model, path="<in memory>", fold_batch_norm=True, fixed_batch=True):
        super().__init__(path, int(model.inputs[0].shape[1]))
        self.model = fold_batch_normalization(model) if fold_batch_norm else model
        self.fixed_batch = bool(fixed_batch)
        self._functions = {}  # batch size (None: free) -> traced tf.function
        self.graph_score_threshold = get_score_threshold(self.model) if has_filter_layer(self.model) else None

    def request_score_threshold(self, score_threshold):
        """A Keras model takes any threshold: it goes into its own NMS (retraced on next use)."""
        if score_threshold is not None and self.graph_score_threshold is not None:
            set_score_threshold(self.model, score_threshold)
            self.graph_score_threshold = float(score_threshold)
            self._functions.clear()

    def function_for(self, batch_size):
        """The traced function that runs a batch of ``batch_size`` images (traced on first use).

        Args:
            batch_size (int): B of the image batch.

        Returns:
            tf.types.experimental.GenericFunction: call with (image, camera_parameters).
        """
        import tensorflow as tf

        key = int(batch_size) if self.fixed_batch else None
        if key not in self._functions:
            size = self.input_size
            signature = [
                tf.TensorSpec((key, size, size, 3), tf.float32, name="image"),
                tf.TensorSpec((key, 6), tf.float32, name="camera_parameters"),
            ]

            def call(image, camera_parameters):
                return call_prediction_model(self.model, image, camera_parameters)

            function = tf.function(call, input_signature=signature, autograph=False)
            # TensorFlow counts traces of every predictor's function together and warns of
            # "excessive retracing"; each of these is one deliberate trace per batch size.
            logger = tf.get_logger()
            level = logger.level
            logger.setLevel("ERROR")
            try:
                function.get_concrete_function()
            finally:
                logger.setLevel(level)
            self._functions[key] = function
        return self._functions[key]

    def _run(self, image, camera_parameters):
        outputs = self.function_for(image.shape[0])(image, camera_parameters)
        return {name: value.numpy() for name, value in outputs.items()}


def call_prediction_model(model, image, camera_parameters):
    """Calls a Keras prediction model and names its outputs, whatever structure it returns.

    Args:
        model (keras.Model): prediction model with inputs ``image`` and ``camera_parameters``.
        image (Tensor): (B, S, S, 3).
        camera_parameters (Tensor): (B, 6).

    Returns:
        dict[str, Tensor]: keyed by ``OUTPUT_NAMES``.
    """
    input_names = [tensor.name.split(":")[0] for tensor in model.inputs]
    by_name = {"image": image, "camera_parameters": camera_parameters}
    ordered = [by_name[name] if name in by_name else (image, camera_parameters)[index]
               for index, name in enumerate(input_names)]
    outputs = model(ordered, training=False)
    if not isinstance(outputs, dict):
        outputs = dict(zip(OUTPUT_NAMES, outputs))
    # The vanilla EfficientDet (pose_heads=False) has no rotations and translations.
    return {name: outputs[name] for name in OUTPUT_NAMES if name in outputs}
