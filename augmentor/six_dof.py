"""6D augmentation (Bukschat & Vetter 2020, Sec. 3.5): in-plane rotation and scaling with the pose.

Rotating the image by θ about the principal point equals rotating the scene by ΔR_z(θ) about
the optical axis, and scaling the image by f about the principal point equals bringing every
object f times closer: x and y in the camera frame stay, only the depth becomes t_z / f. So the
new pose stays exact for the translation and for the rotation (up to the f_x ≠ f_y mismatch).
The angle means what it means in the original code (clockwise as displayed); its image, mask
and pose are reproduced bitwise / to float32 rounding (tests/e2e/test_training_parity.py).

Example:
    >>> import numpy as np
    >>> K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    >>> image, mask = np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640), np.uint8)
    >>> _, _, R, t = augment_6dof(image, mask, np.eye(3)[None], np.array([[100.0, 0, 1000.0]]), K, 90, 2.0)
    >>> t.round(3).tolist()  # 90° clockwise on screen: right of the optical axis becomes below it
    [[0.0, 100.0, 500.0]]
"""
import cv2
import numpy as np

from core.geometry import rotation_z


def augment_6dof(image, mask, rotations, translations, camera_matrix, angle, scale):
    """Rotates and scales an image about its principal point and moves the poses to match.

    The original EfficientPose's augmentation, with its meaning of ``angle``: the image is warped
    with ``cv2.getRotationMatrix2D(principal point, -angle, scale)``, which turns the content
    CLOCKWISE as displayed (x right, y down) by ``angle`` degrees, and the pose follows the
    right-handed rotation by ``angle`` about the camera's +z (optical) axis,
    ΔR = Rodrigues([0, 0, angle]) = ``geometry.rotation_z(-angle)``:

        R' = ΔR·R,    t' = ΔR·t,    then t'_z = t'_z / f.

    Args:
        image (np.ndarray): (H, W, 3) image.
        mask (np.ndarray): (H, W) label image or (H, W, N) instance masks.
        rotations (np.ndarray): (N, 3, 3) object -> camera rotation matrices.
        translations (np.ndarray): (N, 3) translations.
        camera_matrix (np.ndarray): (3, 3) K of ``image``.
        angle (float): rotation in degrees, clockwise as displayed (the original's sign).
        scale (float): image scale factor f > 0 (> 1 enlarges).

    Returns:
        tuple: warped image (bilinear), warped mask (nearest neighbour, so label values stay
        exact), rotations (N, 3, 3) and translations (N, 3).
    """
    if scale <= 0:
        raise ValueError(f"augment_6dof: scale must be positive, got {scale}")
    K = np.asarray(camera_matrix, dtype=np.float64)
    principal_point = (float(K[0, 2]), float(K[1, 2]))
    # OpenCV's positive angle turns the picture counter-clockwise; the original passes -angle.
    opencv_angle = -float(angle)
    warp = cv2.getRotationMatrix2D(principal_point, opencv_angle, float(scale))
    height, width = image.shape[:2]
    warped_image = cv2.warpAffine(image, warp, (width, height), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    warped_mask = _warp_mask(mask, warp, (width, height))
    # rotation_z(a) is the 3D rotation that matches cv2.getRotationMatrix2D(..., a, ...).
    delta = rotation_z(opencv_angle)
    rotations = delta[None] @ np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    translations = np.asarray(translations, dtype=np.float64).reshape(-1, 3) @ delta.T
    translations[:, 2] /= scale
    return warped_image, warped_mask, rotations, translations


def _warp_mask(mask, warp, size):
    warped = cv2.warpAffine(mask, warp, size, flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    # OpenCV drops a trailing channel axis of length 1; keep the caller's layout.
    return warped.reshape(size[1], size[0], *mask.shape[2:])
