"""Target trackers by name. Every tracker has the same small interface:

``init(frame, x_px, y_px, radius_px)`` — the operator's circle on one frame;
``update(frame) -> TargetObservation`` — one observation per frame, with an honest status.

Factories take ``equalize`` (none / hist / clahe; default: the method's own) and
``calibration`` (a ``CameraCalibration`` for undistortion, or None); trackers with a motion
model also offer ``predict(t_ns)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from endolock.errors import ConfigError
from endolock.types import Frame, TargetObservation


class Tracker(Protocol):
    def init(self, frame: Frame, x_px: float, y_px: float, radius_px: float) -> None: ...

    def update(self, frame: Frame) -> TargetObservation: ...


def _pre(equalize: str | None, calibration, own: str):
    from endolock.vision.preprocess import Preprocessor

    return Preprocessor(equalize=equalize or own, calibration=calibration)


def _default(equalize: str | None = None, calibration=None, **kw) -> Tracker:
    from endolock.vision.feature_tracker import FeatureTracker

    return FeatureTracker(_pre(equalize, calibration, "clahe"), **kw)


def _seed002(equalize: str | None = None, calibration=None, **kw) -> Tracker:
    from endolock.vision.seed002 import EQUALIZE, Seed002Tracker

    return Seed002Tracker(_pre(equalize, calibration, EQUALIZE), **kw)


def _mil(equalize: str | None = None, calibration=None, **kw) -> Tracker:
    from endolock.vision.mil import MilTracker

    return MilTracker(_pre(equalize, calibration, "hist"), **kw)


def _template(equalize: str | None = None, calibration=None, **kw) -> Tracker:
    from endolock.vision.template_tracker import TemplateTracker

    return TemplateTracker(**kw)


TRACKERS: dict[str, Callable[..., Tracker]] = {
    "default": _default,  # local features + RANSAC similarity + Kalman + re-acquisition
    "seed002": _seed002,  # source C, reproduced faithfully (the baseline)
    "mil": _mil,  # OpenCV TrackerMIL
    "template": _template,  # the skeleton's first form (normalised cross-correlation)
}


def make_tracker(name: str, **options) -> Tracker:
    try:
        factory = TRACKERS[name]
    except KeyError:
        raise ConfigError(f"tracker {name!r}: expected one of {', '.join(TRACKERS)}") from None
    return factory(**options)
