"""Drawing of boxes and 6D poses (projected 3D cuboids), shared by debug.py, inference and evaluation.

Images are RGB uint8 and are drawn on in place (and returned, for chaining).

Example:
    >>> import numpy as np
    >>> from geometry import cuboid_corners
    >>> image = np.zeros((480, 640, 3), np.uint8)
    >>> corners = cuboid_corners({"min_x": -50, "min_y": -50, "min_z": -50, "size_x": 100, "size_y": 100, "size_z": 100})
    >>> K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    >>> _ = draw_pose(image, np.zeros(3), np.array([0, 0, 1000.0]), K, corners, (0, 255, 0), "ape")
    >>> bool(image.any())
    True
"""
import cv2
import numpy as np

from geometry import CUBOID_EDGES, axis_angle_to_matrix, project_points

LINE_THICKNESS = 2
FONT = cv2.FONT_HERSHEY_SIMPLEX
FONT_SCALE = 0.5
# Colours of the drawn model axes x, y, z (RGB).
AXIS_COLORS = ((255, 0, 0), (0, 255, 0), (0, 0, 255))


def label_color(label):
    """A distinct, bright RGB colour per class index (golden-ratio hue steps)."""
    hue = int((int(label) * 0.618033988749895 % 1.0) * 180)
    hsv = np.uint8([[[hue, 220, 255]]])
    return tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0])


def draw_text(image, text, origin, color):
    """Text on a dark background box so that it stays legible on any image."""
    (width, height), baseline = cv2.getTextSize(text, FONT, FONT_SCALE, 1)
    x, y = int(origin[0]), max(int(origin[1]), height + baseline)
    cv2.rectangle(image, (x, y - height - baseline), (x + width, y), (0, 0, 0), cv2.FILLED)
    cv2.putText(image, text, (x, y - baseline), FONT, FONT_SCALE, tuple(int(c) for c in color), 1, cv2.LINE_AA)
    return image


def draw_box(image, box, color, label_text=None, thickness=LINE_THICKNESS):
    """An axis-aligned x1, y1, x2, y2 box with an optional caption above it."""
    x1, y1, x2, y2 = (round(v) for v in box)
    cv2.rectangle(image, (x1, y1), (x2, y2), tuple(int(c) for c in color), thickness, cv2.LINE_AA)
    if label_text:
        draw_text(image, label_text, (x1, y1 - 2), color)
    return image


def draw_pose(image, R, t, K, corners_3d, color, label_text=None, thickness=LINE_THICKNESS, axes_length=None):
    """The model's 3D bounding cuboid projected with a pose, plus optional model axes.

    Args:
        image (np.ndarray): (H, W, 3) RGB uint8, drawn on in place.
        R (np.ndarray): (3,) axis-angle radians or (3, 3) rotation matrix, model -> camera.
        t (np.ndarray): (3,) translation, unit of ``corners_3d``.
        K (np.ndarray): (3, 3) camera matrix of ``image``.
        corners_3d (np.ndarray): (8, 3) from ``geometry.cuboid_corners``.
        color (tuple[int, int, int]): RGB.
        label_text (str | None): caption at the top-most corner.
        thickness (int): line width.
        axes_length (float | None): draws the model x/y/z axes (red, green, blue) this long.

    Returns:
        np.ndarray: ``image``.
    """
    rotation = np.asarray(R, dtype=np.float64)
    rotation = axis_angle_to_matrix(rotation) if rotation.shape == (3,) else rotation
    t = np.asarray(t, dtype=np.float64).reshape(3)
    if t[2] <= 0:
        return image  # behind the camera: nothing meaningful to draw
    corners = project_points(corners_3d, rotation, t, K)
    points = [tuple(round(v) for v in corner) for corner in corners]
    for start, end in CUBOID_EDGES:
        cv2.line(image, points[start], points[end], tuple(int(c) for c in color), thickness, cv2.LINE_AA)
    if axes_length:
        origin_and_tips = np.vstack([np.zeros(3), np.eye(3) * axes_length])
        axes = project_points(origin_and_tips, rotation, t, K)
        origin = tuple(round(v) for v in axes[0])
        for tip, axis_color in zip(axes[1:], AXIS_COLORS):
            cv2.line(image, origin, tuple(round(v) for v in tip), axis_color, thickness, cv2.LINE_AA)
    if label_text:
        top = corners[np.argmin(corners[:, 1])]
        draw_text(image, label_text, (top[0], top[1] - 2), color)
    return image


def draw_point(image, point, color, radius=4):
    """A filled dot with a dark outline (e.g. a 2D object centre)."""
    center = tuple(round(v) for v in point)
    cv2.circle(image, center, radius + 1, (0, 0, 0), cv2.FILLED, cv2.LINE_AA)
    cv2.circle(image, center, radius, tuple(int(c) for c in color), cv2.FILLED, cv2.LINE_AA)
    return image
