"""The project's constants, one home each: the φ table, the camera vector, the Linemod camera,
the ImageNet normalisation and the default score threshold. Imports only NumPy."""
import collections

import numpy as np

# Dataset units per network depth unit: the network predicts t_z in metres for data in mm
# (docs/CONVENTIONS.md, camera_parameters). One home for every reader, command and export.
DEFAULT_TRANSLATION_SCALE = 1000.0

# The camera input a = (f_x, f_y, p_x, p_y, s_translation, s_image) of the paper (Sec. 3.4): the
# position of each entry in the (B, 6) ``camera_parameters`` vector.
CAMERA_FX, CAMERA_FY, CAMERA_PX, CAMERA_PY, CAMERA_TRANSLATION_SCALE, CAMERA_IMAGE_SCALE = range(6)
NUM_CAMERA_PARAMETERS = 6

# Linemod's camera (Hinterstoisser et al. 2012) for its 640x480 images; the default wherever no
# camera is given (benchmarks, export checks, synthetic data).
LINEMOD_CAMERA_MATRIX = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
LINEMOD_IMAGE_SIZE = (640, 480)  # width, height

# ImageNet normalisation of the backbone input (keras.applications EfficientNet; the original's
# generators divide by 255, subtract this mean and divide by this std).
IMAGENET_MEAN_RGB = (0.485, 0.456, 0.406)
IMAGENET_STD_RGB = (0.229, 0.224, 0.225)

# The original's detection score threshold, and the older run configurations' when one is missing.
DEFAULT_SCORE_THRESHOLD = 0.5

PhiParameters = collections.namedtuple(
    "PhiParameters",
    [
        "input_size",
        "bifpn_width",
        "bifpn_depth",
        "subnet_depth",  # D_box = D_class; also the rotation / translation subnets' depth
        "iteration_depth",  # D_iter = 2 + floor(φ / 3) (paper Sec. 3.3)
        "iteration_steps",  # N_iter = 1 + floor(φ / 3) (paper Sec. 3.3)
        "num_groups_gn",  # about W / 16 channels per group, but a divisor of W (88 -> 4 at φ=1)
        "backbone",
    ],
)

# Paper Table 1 / the original get_scaled_parameters, extended to φ=7 as the paper does (B7).
PHI_PARAMETERS = {
    0: PhiParameters(512, 64, 3, 3, 2, 1, 4, "EfficientNetB0"),
    1: PhiParameters(640, 88, 4, 3, 2, 1, 4, "EfficientNetB1"),
    2: PhiParameters(768, 112, 5, 3, 2, 1, 7, "EfficientNetB2"),
    3: PhiParameters(896, 160, 6, 4, 3, 2, 10, "EfficientNetB3"),
    4: PhiParameters(1024, 224, 7, 4, 3, 2, 14, "EfficientNetB4"),
    5: PhiParameters(1280, 288, 7, 4, 3, 2, 18, "EfficientNetB5"),
    6: PhiParameters(1408, 384, 8, 5, 4, 3, 24, "EfficientNetB6"),
    7: PhiParameters(1536, 384, 8, 5, 4, 3, 24, "EfficientNetB7"),
}

# === The paper's recipe (Bukschat & Vetter 2020, Sec. 4.2) and the original train.py ===
DEFAULT_PHI = 0
DEFAULT_BATCH_SIZE = 1
DEFAULT_LEARNING_RATE = 1e-4
ADAM_CLIPNORM = 0.001
# Stochastic depth ("drop connect") of the EfficientNet backbone at its last block, rising linearly
# from 0 over the blocks (Tan & Le 2019, Sec. 5.2: survival probability 0.8): keras.applications'
# default and the original EfficientPose's. train.py --drop-connect-rate changes it.
KERAS_DROP_CONNECT_RATE = 0.2
DEFAULT_EPOCHS = 500
# The original's "epoch": 10 passes over the 179 training images of one Linemod object.
DEFAULT_STEPS = 179 * 10
DEFAULT_EVAL_EVERY = 1
DEFAULT_WORKERS = 4
DEFAULT_MAX_QUEUE_SIZE = 10
# Loss weights of paper eq. 12: L = L_class + L_bbox + λ_rep · L_trans, λ_rep = 0.02 (the original
# train.py's too). losses.efficientpose_losses uses them unless told otherwise.
LOSS_WEIGHTS = {"classification": 1.0, "regression": 1.0, "transformation": 0.02}
# Forms of the transformation loss (losses.TransformationLoss). "add": the paper's ADD(-S) of the
# whole pose (eqs. 9, 10). "separate": ADD(-S) of the estimated rotation placed at the target
# translation, plus the distance of the translations. By the triangle inequality it bounds ADD from
# above, with the same minimum, but a translation error no longer drowns the rotation's gradient:
# under ADD, while |Δt| is larger than what the rotation moves the points, every point's gradient
# points along Δt, and for a centred model the rotation gradients of the points cancel out.
TRANSFORMATION_LOSS_FORMS = ("add", "separate")
