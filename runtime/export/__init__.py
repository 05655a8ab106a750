"""Exporting a Keras prediction model for deployment, and checking the export against it.

- ``common``: the formats and the precisions each takes, file names and output paths, the export's
  NMS threshold (what the command line needs before any converter is imported);
- ``saved_model``, ``onnx``, ``tflite``, ``openvino``: one exporter per format (batch 1 with the NMS
  in the graph; the SavedModel with a free batch);
- ``quantize``: OpenVINO int8 through NNCF (calibration, float scopes, accuracy control);
- ``dispatch``: ``export()``, any format written safely;
- ``verify``: the export loaded back through ``runtime.loading`` and compared with Keras.

Every export keeps a low score threshold in its NMS (``common.graph_score_threshold``), recorded in
the file (``runtime.metadata``): the predictors apply the threshold a user asks for on top of it.
Nothing is imported here, so that ``common`` loads without TensorFlow.
"""
