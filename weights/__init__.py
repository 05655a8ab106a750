"""Weights files: what they hold, and how they load (see README.md beside this file).

- ``weights.loading``: strict loading of this project's ``.keras`` / ``.weights.h5`` files and of
  the original's ``.h5`` files, with errors that say which φ and class count a file looks like;
- ``weights.original``: the original EfficientPose's Keras 2 ``.h5`` reader and its name mapping;
- ``weights.convert``: our network with the original's wiring, built and filled from such a file.
- ``weights.formats``: what a model file is, from its bytes: the cheap, TensorFlow-free checks that
  name a truncated, misnamed or incomplete model file of any format (``check_model_file``).

``model`` imports ``weights.loading``, so nothing here is re-exported: importing the package stays
free of Keras, and ``weights.convert`` (which imports ``model``) makes no cycle.
"""
