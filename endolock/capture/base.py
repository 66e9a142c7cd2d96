"""The frame-source interface.

``read()`` returns the freshest frame not yet returned, or ``None`` when none is ready
(live sources) or the source is exhausted (files: check ``exhausted``). Live sources keep
only the newest frame; frames that were captured but never read are counted in
``frames_skipped`` so the loop can report how much it could not keep up with.
"""

from __future__ import annotations

import abc
import os
from pathlib import Path

from endolock.errors import SourceError
from endolock.types import Frame


class FrameSource(abc.ABC):
    name: str = ""
    width: int = 0
    height: int = 0
    fps: float = 0.0
    live: bool = False

    def __init__(self) -> None:
        self.frames_skipped = 0
        self.frames_read = 0
        self.exhausted = False

    def open(self) -> None:  # noqa: B027 - optional hook
        """Acquire the device or file. Sources open lazily if this is not called."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the device or file. Idempotent."""

    def __enter__(self) -> FrameSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @abc.abstractmethod
    def read(self) -> Frame | None: ...

    def __iter__(self):
        """All frames to the end (files and folders); live sources iterate forever."""
        while True:
            frame = self.read()
            if frame is None:
                if self.exhausted or not self.live:
                    return
                continue
            yield frame


def open_source(spec: str, **options) -> FrameSource:
    """A source from a user's string: a V4L2 device path or index, a folder of images, or a
    video file. Raises ``SourceError`` with one line when it cannot be used."""
    from endolock.capture.files import ImageFolderSource, VideoFileSource
    from endolock.capture.v4l2 import V4L2Source

    if spec.startswith("/dev/video") or spec.isdigit():
        return V4L2Source(spec, **{k: v for k, v in options.items() if k in V4L2Source.OPTIONS})
    path = Path(spec)
    if not path.exists():
        raise SourceError(f"source {spec}: no such file, folder or device")
    if path.is_dir():
        return ImageFolderSource(path, fps=options.get("fps", 25.0))
    if not os.access(path, os.R_OK):
        raise SourceError(f"source {spec}: not readable")
    return VideoFileSource(path)
