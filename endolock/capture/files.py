"""Recorded sources: a video file, or a folder of images sorted by name.

Timestamps come from the frame index and the file's frame rate (the capture clock of a
recording), so results do not depend on how fast the file is read.
"""

from __future__ import annotations

from pathlib import Path

import cv2

from endolock.capture.base import FrameSource
from endolock.errors import SourceError
from endolock.types import Frame

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm"}


class VideoFileSource(FrameSource):
    def __init__(self, path: str | Path) -> None:
        super().__init__()
        self.path = Path(path)
        self.name = str(self.path)
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise SourceError(f"source {self.path}: not a video OpenCV can read")
        self.fps = self._cap.get(cv2.CAP_PROP_FPS) or 25.0
        if not 0 < self.fps < 10_000:
            self.fps = 25.0
        self.width = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self._seq = 0

    def read(self) -> Frame | None:
        if self._cap is None or self.exhausted:
            return None
        ok, image = self._cap.read()
        if not ok:
            self.exhausted = True
            if self._seq == 0:
                raise SourceError(f"source {self.path}: no frame could be decoded")
            return None
        frame = Frame(image, round(self._seq * 1e9 / self.fps), self._seq, self.name)
        self._seq += 1
        self.frames_read += 1
        return frame

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ImageFolderSource(FrameSource):
    def __init__(self, path: str | Path, fps: float = 25.0) -> None:
        super().__init__()
        self.path = Path(path)
        self.name = str(self.path)
        self.fps = fps
        self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise SourceError(f"source {self.path}: folder holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        first = cv2.imread(str(self.files[0]), cv2.IMREAD_COLOR)
        if first is None:
            raise SourceError(f"source {self.files[0]}: not an image OpenCV can read")
        self.height, self.width = first.shape[:2]
        self._seq = 0

    def read(self) -> Frame | None:
        if self._seq >= len(self.files):
            self.exhausted = True
            return None
        path = self.files[self._seq]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise SourceError(f"source {path}: not an image OpenCV can read")
        if image.shape[:2] != (self.height, self.width):
            raise SourceError(f"source {path}: {image.shape[1]}x{image.shape[0]} but the first image is {self.width}x{self.height}")
        frame = Frame(image, round(self._seq * 1e9 / self.fps), self._seq, self.name)
        self._seq += 1
        self.frames_read += 1
        return frame

    def __len__(self) -> int:
        return len(self.files)
