"""Frame sources: V4L2 devices, video files, image folders, the virtual endoscope."""

from endolock.capture.base import FrameSource, open_source

__all__ = ["FrameSource", "open_source"]
