"""Target trackers by name. Every tracker has the same small interface:

``init(frame, x_px, y_px, radius_px)`` — the operator's circle on one frame;
``update(frame) -> TargetObservation`` — one observation per frame, with an honest status.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from endolock.errors import ConfigError
from endolock.types import Frame, TargetObservation


class Tracker(Protocol):
    def init(self, frame: Frame, x_px: float, y_px: float, radius_px: float) -> None: ...

    def update(self, frame: Frame) -> TargetObservation: ...


def _template(**kw) -> Tracker:
    from endolock.vision.template_tracker import TemplateTracker

    return TemplateTracker(**kw)


TRACKERS: dict[str, Callable[..., Tracker]] = {
    "default": _template,  # the skeleton's first form; replaced by the feature tracker
    "template": _template,
}


def make_tracker(name: str, **options) -> Tracker:
    try:
        factory = TRACKERS[name]
    except KeyError:
        raise ConfigError(f"tracker {name!r}: expected one of {', '.join(TRACKERS)}") from None
    return factory(**options)
