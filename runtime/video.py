"""Inference's frame sources (an image folder, a video file, a camera) and sinks (images, an mp4).

A frame is ``(name, image id, RGB image or None when unreadable, frame index or None)``: the name
is the image path (or ``<video>#<index>``), the id looks up its camera (the number in the file
name; for a video or camera, the frame index).

Example:
    >>> kind, source = resolve_source("data/02/rgb")  # doctest: +SKIP
    >>> with open_input(kind, source, "out") as stream:  # doctest: +SKIP
    ...     for name, image_id, image_rgb, frame_index in stream.frames:
    ...         stream.sink.write(image_rgb, name)
"""
import contextlib
import os

import cv2

from core import cli
from runtime.cameras import InferenceSetupError, image_id_from_name

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".mpg", ".mpeg", ".m4v")
VIDEO_CODEC = "mp4v"
DEFAULT_VIDEO_FPS = 30.0


def resolve_source(text):
    """``("images", [paths])``, ``("video", path)`` or ``("camera", index)`` from ``--input``."""
    if os.path.isdir(text):
        paths = sorted(
            os.path.join(text, name) for name in os.listdir(text) if name.lower().endswith(IMAGE_EXTENSIONS)
        )
        if not paths:
            raise InferenceSetupError(f"--input {text}: no images ({', '.join(IMAGE_EXTENSIONS)}) in the folder")
        return "images", paths
    if os.path.isfile(text):
        if text.lower().endswith(VIDEO_EXTENSIONS):
            return "video", text
        if text.lower().endswith(IMAGE_EXTENSIONS):
            return "images", [text]
        raise InferenceSetupError(f"--input {text}: not an image folder, image or video ({', '.join(VIDEO_EXTENSIONS)})")
    if text.isdigit():
        return "camera", int(text)
    raise InferenceSetupError(f"--input {text}: no such folder or file, and not a camera index")


def image_frames(paths):
    """(name, image id, RGB image or None when unreadable, frame index None) per file."""
    for path in paths:
        bgr = cv2.imread(path, cv2.IMREAD_COLOR)
        rgb = None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        yield path, image_id_from_name(path), rgb, None


def capture_frames(capture, name, max_frames=None):
    """(frame name, frame index as image id, RGB frame, frame index) from an OpenCV capture."""
    index = 0
    while max_frames is None or index < max_frames:
        ok, bgr = capture.read()
        if not ok:
            return
        yield f"{name}#{index}", index, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), index
        index += 1


def open_capture(kind, source):
    """An opened cv2.VideoCapture, or a setup error naming the source."""
    capture = cv2.VideoCapture(source)
    if not capture.isOpened():
        raise InferenceSetupError(f"--input {source}: cannot open {'camera' if kind == 'camera' else 'video'}")
    return capture


def check_source(kind, source):
    """Opens a video or camera, reads its first frame and lets it go: the check that runs before the model loads.

    OpenCV's and FFmpeg's own complaints (``moov atom not found``, ``can't open camera by index``)
    are kept off stderr unless ``--debug``: the setup error says what failed.

    Raises:
        InferenceSetupError: the source cannot be opened, or gives no frame.
    """
    if kind == "images":
        return
    with contextlib.nullcontext() if cli.debug_enabled() else cli.silenced_stderr():
        capture = cv2.VideoCapture(source)
        try:
            opened = capture.isOpened()
            read = opened and capture.read()[0]
        finally:
            capture.release()
    what = "camera" if kind == "camera" else "video"
    if not opened:
        raise InferenceSetupError(f"--input {source}: cannot open {what}")
    if not read:
        raise InferenceSetupError(f"--input {source}: the {what} opens but gives no frame")


class ImageFolderSink:
    """Writes each annotated image into a folder under its input's file name."""

    def __init__(self, folder):
        self.path = folder
        os.makedirs(folder, exist_ok=True)

    def write(self, image_rgb, name):
        cv2.imwrite(os.path.join(self.path, os.path.basename(name)), cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR))

    def close(self):
        """Nothing to flush: every image is written whole."""


class VideoSink:
    """Writes annotated frames to an mp4 (opened on the first frame, when its size is known)."""

    def __init__(self, path, fps):
        self.path = path
        self.fps = fps if fps and fps > 0 else DEFAULT_VIDEO_FPS
        self._writer = None

    def write(self, image_rgb, name=None):
        if self._writer is None:
            height, width = image_rgb.shape[:2]
            self._writer = cv2.VideoWriter(self.path, cv2.VideoWriter_fourcc(*VIDEO_CODEC), self.fps, (width, height))
            if not self._writer.isOpened():
                raise OSError(f"cannot write video {self.path} (codec {VIDEO_CODEC})")
        self._writer.write(cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR))

    def close(self):
        if self._writer is not None:
            self._writer.release()


class InputStream:
    """The frames of one ``--input`` and the sink of their annotated images; a context manager.

    Args:
        kind (str): ``"images"``, ``"video"`` or ``"camera"`` (:func:`resolve_source`).
        source (list[str] | str | int): the image paths, the video file or the camera index.
        output_dir (str): images go to ``<output_dir>/<annotated_dir>``, a video's frames to
            ``<output_dir>/<name>_annotated.mp4``.
        annotated_dir (str): the images' folder name.
        max_frames (int | None): stop a video or camera after this many frames.

    Attributes:
        frames (Iterator): (name, image id, RGB image or None, frame index).
        expected (int | None): the number of frames, when known (for a progress bar).
        sink (ImageFolderSink | VideoSink): where the annotated images go.
    """

    def __init__(self, kind, source, output_dir, annotated_dir="annotated", max_frames=None):
        self._capture = None
        if kind == "images":
            self.frames, self.expected = image_frames(source), len(source)
            self.sink = ImageFolderSink(os.path.join(output_dir, annotated_dir))
            return
        self._capture = open_capture(kind, source)
        name = os.path.basename(source) if kind == "video" else f"camera{source}"
        self.expected = int(self._capture.get(cv2.CAP_PROP_FRAME_COUNT)) or None if kind == "video" else max_frames
        self.frames = capture_frames(self._capture, name, max_frames)
        stem = os.path.splitext(name)[0]
        self.sink = VideoSink(os.path.join(output_dir, f"{stem}_annotated.mp4"), self._capture.get(cv2.CAP_PROP_FPS))

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.sink.close()
        if self._capture is not None:
            self._capture.release()
