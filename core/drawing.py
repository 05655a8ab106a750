"""Drawing of boxes and 6D poses (projected 3D cuboids), shared by debug.py, inference and evaluation.

Images are RGB uint8 and are drawn on in place (and returned, for chaining). NumPy and OpenCV
only: the poses come in as arrays, never as model outputs.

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

from core.geometry import CUBOID_EDGES, axis_angle_to_matrix, project_points

LINE_THICKNESS = 2
FONT = cv2.FONT_HERSHEY_SIMPLEX
FONT_SCALE = 0.5
# Colours of the drawn model axes x, y, z (RGB).
AXIS_COLORS = ((255, 0, 0), (0, 255, 0), (0, 0, 255))
# Model axes are drawn this fraction of the object's diameter long.
AXES_FRACTION_OF_DIAMETER = 0.5
# Projections beyond this many pixels (an untrained network's nonsense poses) overflow OpenCV's
# integer drawing; such a pose is not drawn.
MAX_DRAWN_COORDINATE = 1e5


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


def _rotation_matrix(R):
    rotation = np.asarray(R, dtype=np.float64)
    return axis_angle_to_matrix(rotation) if rotation.shape == (3,) else rotation


def is_drawable(corners_3d, R, t, K):
    """Whether a pose can be drawn: finite, in front of the camera, its cuboid within OpenCV's range.

    Args:
        corners_3d (np.ndarray): (8, 3) from ``geometry.cuboid_corners``.
        R (np.ndarray): (3,) axis-angle radians or (3, 3) rotation matrix, model -> camera.
        t (np.ndarray): (3,) translation, unit of ``corners_3d``.
        K (np.ndarray): (3, 3) camera matrix.

    Returns:
        bool
    """
    rotation, translation = _rotation_matrix(R), np.asarray(t, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(rotation)) and np.all(np.isfinite(translation))) or translation[2] <= 0:
        return False
    projected = project_points(corners_3d, rotation, translation, K)
    return bool(np.all(np.isfinite(projected)) and np.abs(projected).max() < MAX_DRAWN_COORDINATE)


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
    rotation = _rotation_matrix(R)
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


def annotate(image_rgb, record, catalog):
    """Draws every detection of an inference record: cuboid and model axes, else the box; name and score.

    Args:
        image_rgb (np.ndarray): (H, W, 3) RGB uint8, drawn on in place.
        record (dict): from ``runtime.records.detection_record`` (``labels``, ``class_names``,
            ``scores``, ``boxes``, ``rotation_matrices``, ``translations``, ``camera_matrix``).
        catalog: ``len(catalog)`` labels with ``corners`` ((8, 3) or None) and ``diameters``
            (float or None) per label, e.g. ``runtime.catalog.ObjectCatalog``.

    Returns:
        np.ndarray: ``image_rgb``.
    """
    camera_matrix = np.asarray(record["camera_matrix"])
    for index, label in enumerate(record["labels"]):
        color = label_color(label)
        text = f"{record['class_names'][index]} {record['scores'][index]:.2f}"
        corners = catalog.corners[label] if 0 <= label < len(catalog) else None
        rotation = np.asarray(record["rotation_matrices"][index])
        translation = np.asarray(record["translations"][index])
        if corners is not None and is_drawable(corners, rotation, translation, camera_matrix):
            diameter = catalog.diameters[label] or float(np.ptp(corners, axis=0).max())
            draw_pose(image_rgb, rotation, translation, camera_matrix, corners, color, text,
                      axes_length=AXES_FRACTION_OF_DIAMETER * diameter)
        else:
            draw_box(image_rgb, record["boxes"][index], color, text)
    return image_rgb
