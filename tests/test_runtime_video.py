"""runtime/video.py: inference's inputs (folder, image, video, camera index) and its annotated outputs."""
import cv2
import numpy as np
import pytest

from runtime import video
from runtime.cameras import InferenceSetupError


def _frames(count, shape=(48, 64)):
    return [np.full((*shape, 3), 40 * index, np.uint8) for index in range(count)]


def test_inputs_are_told_apart(tmp_path):
    folder = tmp_path / "rgb"
    folder.mkdir()
    for name in ("000002.png", "000001.jpg", "notes.txt"):
        (folder / name).write_bytes(b"")
    assert video.resolve_source(str(folder)) == ("images", [str(folder / "000001.jpg"), str(folder / "000002.png")])
    assert video.resolve_source(str(folder / "000002.png")) == ("images", [str(folder / "000002.png")])
    (tmp_path / "clip.MP4").write_bytes(b"")
    assert video.resolve_source(str(tmp_path / "clip.MP4")) == ("video", str(tmp_path / "clip.MP4"))
    assert video.resolve_source("0") == ("camera", 0)
    with pytest.raises(InferenceSetupError, match="not an image folder, image or video"):
        video.resolve_source(str(folder / "notes.txt"))
    with pytest.raises(InferenceSetupError, match="no such folder or file, and not a camera index"):
        video.resolve_source(str(tmp_path / "absent"))


def test_image_frames_decode_to_rgb_and_report_unreadable_files(tmp_path):
    image = np.zeros((4, 6, 3), np.uint8)
    image[..., 2] = 255  # red in RGB
    cv2.imwrite(str(tmp_path / "000007.png"), image[..., ::-1])
    (tmp_path / "000008.png").write_bytes(b"not a png")
    (name, image_id, rgb, frame), unreadable = video.image_frames([str(tmp_path / "000007.png"),
                                                                   str(tmp_path / "000008.png")])  # fmt: skip
    assert (image_id, frame) == (7, None) and name.endswith("000007.png")
    np.testing.assert_array_equal(rgb, image)
    assert unreadable[1:] == (8, None, None)


def test_a_video_round_trips_through_the_sink_and_the_stream(tmp_path):
    path = str(tmp_path / "clip.mp4")
    sink = video.VideoSink(path, fps=0)  # no fps reported: the default
    for frame in _frames(3):
        sink.write(frame)
    sink.close()
    assert sink.fps == video.DEFAULT_VIDEO_FPS
    with video.InputStream("video", path, str(tmp_path), max_frames=2) as stream:
        frames = list(stream.frames)
        assert stream.expected == 3 and stream.sink.path == str(tmp_path / "clip_annotated.mp4")
    assert [(name, image_id, index) for name, image_id, _, index in frames] == [("clip.mp4#0", 0, 0), ("clip.mp4#1", 1, 1)]
    # mp4v is lossy: the grey levels come back close.
    assert abs(float(frames[1][2].mean()) - 40.0) < 3.0
    with pytest.raises(InferenceSetupError, match="cannot open video"):
        video.InputStream("video", str(tmp_path / "absent.mp4"), str(tmp_path))


def test_annotated_images_keep_their_input_names(tmp_path):
    with video.InputStream("images", [str(tmp_path / "in" / "a.png")], str(tmp_path / "out")) as stream:
        stream.sink.write(_frames(2)[1], str(tmp_path / "in" / "a.png"))
    written = cv2.imread(str(tmp_path / "out" / "annotated" / "a.png"))
    np.testing.assert_array_equal(written, _frames(2)[1])
