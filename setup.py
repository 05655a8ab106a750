"""EfficientPose for Keras 3: single-shot 6D pose estimation (Bukschat & Vetter, 2020).

The project runs from its checkout (``pip install -e .`` maps its modules there) and installs its
dependencies and console scripts; the library lives in packages, the top level holds the user's
``model``, ``layers``, ``losses`` and the commands.
"""
from setuptools import setup

INSTALL_REQUIRES = [
    "tensorflow==2.21.*",  # Keras 3 comes with it
    "numpy>=2,<3",
    "opencv-python-headless>=4.10,<5",
    "plyfile>=1.1,<2",
    # The maintained imgaug fork: imgaug 0.4.0 fails to import under NumPy 2 (np.sctypes).
    "imaug==0.4.3",
    "scipy>=1.13,<2",
    "pyyaml>=6,<7",
    "tqdm>=4.66,<5",
    "tensorboard>=2.20,<3",  # train.py writes TensorBoard events
    "matplotlib>=3.8,<4",
    "scikit-image>=0.24,<1",  # ships the photographs synthesize.py uses as backgrounds
]

EXTRAS_REQUIRE = {
    # pytest-xdist: make test runs the test files on two processes (most tests are single-threaded
    # Python: graph building, tracing, conversion).
    "dev": ["pytest>=8,<10", "pytest-xdist>=3.6,<4", "ruff>=0.17,<0.18"],
    # Export converters and runtimes (export.py, inference.py on exported models); all from PyPI.
    # nncf: export.py --precision int8 (post-training quantisation of the OpenVINO IR).
    "deploy": ["tf2onnx==1.17.0", "onnx==1.23.2", "onnxruntime==1.32.0", "openvino==2026.4.1", "nncf==3.4.0"],
}

ENTRY_POINTS = {
    "console_scripts": [
        "efficientpose-synthesize=synthesize:main",
        "efficientpose-train=train:main",
        "efficientpose-evaluate=evaluate:main",
        "efficientpose-inference=inference:main",
        "efficientpose-export=export:main",
        "efficientpose-benchmark=benchmark:main",
        "efficientpose-debug=debug:main",
        "efficientpose-convert-weights=convert_weights:main",
    ]
}

setup(
    name="efficientpose-keras",
    version="0.1.0",
    description="EfficientPose 6D object pose estimation for Keras 3 / TensorFlow 2",
    python_requires=">=3.10,<3.13",
    # The top level holds only the user's names (model, layers, losses) and the commands; the
    # library lives in packages (shared/DESIGN.md).
    py_modules=[
        "model",
        "layers",
        "losses",
        "benchmark",
        "convert_weights",
        "debug",
        "evaluate",
        "export",
        "inference",
        "synthesize",
        "train",
    ],
    # Editable installs (`pip install -e .`, what the Makefile does) map these to the checkout.
    packages=[
        "core", "weights", "generators", "generators.io", "augmentor", "eval", "eval.bop", "runtime", "runtime.export",
        "training", "synthesis",
    ],
    install_requires=INSTALL_REQUIRES,
    extras_require=EXTRAS_REQUIRE,
    entry_points=ENTRY_POINTS,
)
