"""6D augmentation (Bukschat & Vetter 2020, Sec. 3.5): in-plane rotation and scaling with the pose.

Rotating the image by θ about the principal point equals rotating the scene by ΔR_z(θ) about
the optical axis, and scaling the image by f about the principal point equals bringing every
object f times closer: x and y in the camera frame stay, only the depth becomes t_z / f. So the
new pose stays exact for the translation and for the rotation (up to the f_x ≠ f_y mismatch).

Example:
    >>> import numpy as np
    >>> K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    >>> image, mask = np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640), np.uint8)
    >>> _, _, R, t = augment_6dof(image, mask, np.eye(3)[None], np.array([[0, 0, 1000.0]]), K, 90, 2.0)
    >>> t.round(3).tolist()
    [[0.0, 0.0, 500.0]]
"""
import cv2
import numpy as np

from geometry import rotation_z


def augment_6dof(image, mask, rotations, translations, camera_matrix, angle, scale):
    """Rotates and scales an image about its principal point and moves the poses to match.

    R' = ΔR_z(θ)·R, t' = ΔR_z(θ)·t, then t'_z = t'_z / f, with ΔR_z from
    ``geometry.rotation_z`` (the same sign as ``cv2.getRotationMatrix2D``).

    Args:
        image (np.ndarray): (H, W, 3) image.
        mask (np.ndarray): (H, W) label image or (H, W, N) instance masks.
        rotations (np.ndarray): (N, 3, 3) object -> camera rotation matrices.
        translations (np.ndarray): (N, 3) translations.
        camera_matrix (np.ndarray): (3, 3) K of ``image``.
        angle (float): rotation in degrees, counter-clockwise as displayed.
        scale (float): image scale factor f > 0.

    Returns:
        tuple: warped image (bilinear), warped mask (nearest neighbour, so label values stay
        exact), rotations (N, 3, 3) and translations (N, 3).
    """
    if scale <= 0:
        raise ValueError(f"augment_6dof: scale must be positive, got {scale}")
    K = np.asarray(camera_matrix, dtype=np.float64)
    principal_point = (float(K[0, 2]), float(K[1, 2]))
    warp = cv2.getRotationMatrix2D(principal_point, float(angle), float(scale))
    height, width = image.shape[:2]
    warped_image = cv2.warpAffine(image, warp, (width, height), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    warped_mask = _warp_mask(mask, warp, (width, height))
    delta = rotation_z(angle)
    rotations = delta[None] @ np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    translations = np.asarray(translations, dtype=np.float64).reshape(-1, 3) @ delta.T
    translations[:, 2] /= scale
    return warped_image, warped_mask, rotations, translations


def _warp_mask(mask, warp, size):
    warped = cv2.warpAffine(mask, warp, size, flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    # OpenCV drops a trailing channel axis of length 1; keep the caller's layout.
    return warped.reshape(size[1], size[0], *mask.shape[2:])
