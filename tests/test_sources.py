"""Frame sources: recorded files and folders (generated here), and the V4L2 source's logic
with the capture object substituted (there is no /dev/video on a CI machine)."""

import glob
import threading
import time

import cv2
import numpy as np
import pytest
from _poll import poll

from endolock.capture.base import open_source
from endolock.capture.files import ImageFolderSource, VideoFileSource
from endolock.capture.v4l2 import V4L2Source
from endolock.errors import SourceError


def _numbered(i, w=160, h=120):
    img = np.zeros((h, w, 3), np.uint8)
    cv2.putText(img, str(i), (20, 80), cv2.FONT_HERSHEY_SIMPLEX, 2, (255, 255, 255), 3)
    img[:, :, 0] = i * 10  # a value that survives lossless coding exactly
    return img


def test_image_folder_is_read_in_name_order_with_timestamps(tmp_path):
    for i in (2, 0, 1, 10):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), _numbered(i))
    (tmp_path / "notes.txt").write_text("not an image")
    src = open_source(str(tmp_path))
    assert isinstance(src, ImageFolderSource)
    frames = list(src)
    assert [f.seq for f in frames] == [0, 1, 2, 3]
    assert [int(f.image[0, 0, 0]) for f in frames] == [0, 10, 20, 100]
    assert [f.t_capture_ns for f in frames] == [0, 40_000_000, 80_000_000, 120_000_000]
    assert src.exhausted and src.read() is None


def test_video_file_frames_and_frame_rate(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (160, 120))
    for i in range(7):
        writer.write(_numbered(i))
    writer.release()
    src = open_source(str(path))
    assert isinstance(src, VideoFileSource)
    frames = list(src)
    assert len(frames) == 7
    assert src.fps == pytest.approx(20.0)
    assert frames[-1].t_capture_ns == 300_000_000
    assert frames[3].image.shape == (120, 160, 3)
    assert abs(int(frames[3].image[60, 5, 0]) - 30) < 8  # lossy, but the right frame


def test_bad_sources_give_one_line_errors(tmp_path):
    with pytest.raises(SourceError, match="no such file"):
        open_source(str(tmp_path / "nope.mp4"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="folder holds no images"):
        open_source(str(tmp_path / "empty"))
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"this is not a video" * 10)
    with pytest.raises(SourceError):
        src = open_source(str(junk))
        src.read()


def test_folder_with_mixed_sizes_is_refused(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), _numbered(0))
    cv2.imwrite(str(tmp_path / "b.png"), _numbered(1, w=80))
    src = open_source(str(tmp_path))
    src.read()
    with pytest.raises(SourceError, match="but the first image is 160x120"):
        src.read()


class FakeCapture:
    """Stands in for cv2.VideoCapture: frames on demand, can be unplugged."""

    def __init__(self):
        self.props = {}
        self.opened = True
        self.plugged = True
        self.produced = 0
        self.gate = threading.Semaphore(0)

    def isOpened(self):
        return self.opened

    def set(self, prop, value):
        self.props[prop] = value
        return True

    def get(self, prop):
        return self.props.get(prop, 0)

    def read(self):
        if not self.plugged:
            time.sleep(0.002)
            return False, None
        if not self.gate.acquire(timeout=0.01):
            return False, None
        self.produced += 1
        return True, np.full((4, 4, 3), self.produced % 256, np.uint8)

    def release(self):
        self.opened = False


def _wait(cond, timeout=2.0):
    assert poll(cond, timeout), "condition not reached"


def test_v4l2_requests_format_and_a_single_buffer():
    caps = []

    def factory(dev):
        caps.append(FakeCapture())
        return caps[-1]

    src = V4L2Source("/dev/video7", width=320, height=240, fps=30, fourcc="YUYV", capture_factory=factory)
    src.open()
    try:
        props = caps[0].props
        assert props[cv2.CAP_PROP_BUFFERSIZE] == 1
        assert props[cv2.CAP_PROP_FPS] == 30
        assert props[cv2.CAP_PROP_FOURCC] == cv2.VideoWriter_fourcc(*"YUYV")
        assert (props[cv2.CAP_PROP_FRAME_WIDTH], props[cv2.CAP_PROP_FRAME_HEIGHT]) == (320, 240)
    finally:
        src.close()


def test_v4l2_keeps_only_the_freshest_frame_and_counts_the_rest():
    cap = FakeCapture()
    src = V4L2Source("/dev/video0", capture_factory=lambda d: cap, wait_s=0.5)
    src.open()
    try:
        for _ in range(3):
            cap.gate.release()
        _wait(lambda: cap.produced == 3)
        frame = src.read()
        assert int(frame.image[0, 0, 0]) == 3  # the newest, not the oldest
        assert src.frames_skipped == 2
        assert frame.t_capture_ns > 0
        src.wait_s = 0.02
        assert src.read() is None  # nothing new: no frame is handed out twice
        cap.gate.release()
        assert int(src.read().image[0, 0, 0]) == 4
    finally:
        src.close()


def test_v4l2_detects_a_stall_and_reopens_the_device():
    caps = []

    def factory(dev):
        caps.append(FakeCapture())
        return caps[-1]

    src = V4L2Source("/dev/video0", capture_factory=factory, stall_s=0.05, wait_s=0.5)
    src.open()
    try:
        caps[0].plugged = False  # unplugged: reads fail
        _wait(lambda: src.reopens >= 1)
        assert caps[0].opened is False  # the dead handle was released
        _wait(lambda: len(caps) >= 2)
        caps[-1].gate.release()
        assert src.read() is not None  # frames flow again from the new handle
        assert src.stalled is False
    finally:
        src.close()


def test_v4l2_absent_device_is_a_source_error():
    class Closed(FakeCapture):
        def isOpened(self):
            return False

    src = V4L2Source("/dev/video9", capture_factory=lambda d: Closed())
    with pytest.raises(SourceError, match="cannot open the V4L2 device"):
        src.open()


@pytest.mark.skipif(not glob.glob("/dev/video*"), reason="no V4L2 device on this machine (/dev/video* absent)")
def test_real_v4l2_device_delivers_a_frame():
    src = V4L2Source(sorted(glob.glob("/dev/video*"))[0], wait_s=2.0)
    with src:
        assert src.read() is not None
