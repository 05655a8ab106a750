"""The project's foundation: constants, geometry, anchors, preprocessing, the run configuration,
safe outputs and the command-line helpers. Imports no Keras or TensorFlow, and nothing above it."""
