"""Camera intrinsics for inference: ``--camera fx,fy,cx,cy`` or a camera file, per image or for all.

The camera files a user hands to inference.py: a Linemod ``info.yml`` or a BOP
``scene_camera.json`` (one ``cam_K`` per image id, matched by the number in the image's file name;
for a video, by the frame index), or a BOP ``camera.json`` (``fx``, ``fy``, ``cx``, ``cy``: one
camera for every image). ``generators.io.cameras``, the one camera-file reader, reads them.

Example:
    >>> source = CameraSource(single=parse_camera_argument("572.4,573.6,325.3,242.0"))
    >>> source.camera_for(None, "frame")[0].tolist()
    [572.4, 0.0, 325.3]
"""
import os
import re

import numpy as np

from generators.io.cameras import read_camera_file


class InferenceSetupError(ValueError):
    """The run cannot start: a missing camera, an unusable input or metadata file."""


def parse_camera_argument(text):
    """The camera matrix from ``--camera fx,fy,cx,cy``.

    Args:
        text (str): four comma-separated numbers.

    Returns:
        np.ndarray: (3, 3) float64.
    """
    try:
        fx, fy, cx, cy = (float(value) for value in text.split(","))
    except ValueError:
        raise InferenceSetupError(f"--camera: expected fx,fy,cx,cy (four numbers), got {text!r}") from None
    if fx <= 0 or fy <= 0:
        raise InferenceSetupError(f"--camera: focal lengths must be positive, got fx={fx}, fy={fy}")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def image_id_from_name(path):
    """The image id in a file name: the last run of digits of its stem (``000770.png`` -> 770)."""
    digits = re.findall(r"\d+", os.path.splitext(os.path.basename(path))[0])
    return int(digits[-1]) if digits else None


class CameraSource:
    """Intrinsics per image: one camera for all, or one per image id.

    Args:
        single (np.ndarray | None): (3, 3) camera for every image.
        per_image (dict[int, np.ndarray] | None): camera per image id.
        source (str): where they come from, for messages.
    """

    def __init__(self, single=None, per_image=None, source="--camera"):
        self.single = single
        self.per_image = per_image or {}
        self.source = source

    def camera_for(self, image_id, name):
        """The camera matrix of one image.

        Args:
            image_id (int | None): id from the file name (or the frame index).
            name (str): the image, for the message.

        Returns:
            np.ndarray: (3, 3).

        Raises:
            InferenceSetupError: the source has no camera for this image.
        """
        if self.single is not None:
            return self.single
        if image_id is None:
            raise InferenceSetupError(f"{name}: no image id in the file name to look up in {self.source}")
        if image_id not in self.per_image:
            raise InferenceSetupError(f"{self.source}: no 'cam_K' for image id {image_id} ({name})")
        return self.per_image[image_id]


def load_camera_file(path):
    """Reads a Linemod ``info.yml``, a BOP ``scene_camera.json`` or a BOP ``camera.json``.

    Args:
        path (str): the file.

    Returns:
        CameraSource: per image id (info.yml, scene_camera.json) or a single camera (camera.json).

    Raises:
        InferenceSetupError: no such file.
        generators.files.DatasetError: an empty file, not a mapping, or a malformed entry (the
            message names the file, the image and the field).
    """
    if not os.path.isfile(path):
        raise InferenceSetupError(f"--camera-file not found: {path}")
    single, per_image = read_camera_file(path)
    if single is not None:
        return CameraSource(single=single, source=path)
    return CameraSource(per_image={im_id: camera.camera_matrix for im_id, camera in per_image.items()}, source=path)


def camera_source(camera=None, camera_file=None):
    """The cameras of ``--camera`` or ``--camera-file``; neither is an error.

    Args:
        camera (str | None): ``fx,fy,cx,cy``.
        camera_file (str | None): see :func:`load_camera_file`.

    Returns:
        CameraSource
    """
    if camera:
        return CameraSource(single=parse_camera_argument(camera))
    if camera_file:
        return load_camera_file(camera_file)
    raise InferenceSetupError("no camera intrinsics: pass --camera fx,fy,cx,cy or --camera-file FILE")


def check_cameras(kind, paths, cameras):
    """Fails before the run when any image of a folder has no camera.

    Args:
        kind (str): ``"images"``, ``"video"`` or ``"camera"`` (``runtime.video.resolve_source``).
        paths (list[str] | None): the images, for ``"images"``.
        cameras (CameraSource): the intrinsics.

    Raises:
        InferenceSetupError: naming the first image without a camera and how many more there are.
    """
    if kind != "images":
        if cameras.single is None and not cameras.per_image:
            raise InferenceSetupError(f"{cameras.source}: no cameras")
        return
    missing = []
    for path in paths:
        try:
            cameras.camera_for(image_id_from_name(path), path)
        except InferenceSetupError as error:
            missing.append(str(error))
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise InferenceSetupError(f"missing camera: {missing[0]}{more}")
