"""Configuration of the vision stages ([vision] in the deployment file)."""

from __future__ import annotations

from dataclasses import dataclass

from endolock.configschema import param


@dataclass(frozen=True)
class VisionConfig:
    """Pre-processing and the target tracker."""

    tracker: str = param("default", "target tracker: default (features + similarity + Kalman), seed002 (source C), "
                         "mil (OpenCV TrackerMIL), template (cross-correlation)",
                         choices=("default", "seed002", "mil", "template"))
    equalize: str = param("auto", "contrast step before measuring; auto = the tracker's own (default: clahe, "
                          "seed002: hist)", choices=("auto", "none", "hist", "clahe"))
    calibration: str = param("", "OpenCV FileStorage YAML of the camera; empty = no undistortion")
    blur_gate: float = param(0.3, "default tracker: reject a frame whose sharpness around the target falls "
                             "below this fraction of the lock-time sharpness", ge=0, lt=1)
    lost_after: int = param(10, "rejected frames in a row before the target is lost", ge=1, le=1000)

    def tracker_options(self) -> dict:
        """Keyword options for ``make_tracker`` (calibration is loaded by the caller)."""
        opts: dict = {"equalize": None if self.equalize == "auto" else self.equalize}
        if self.tracker in ("default", "seed002", "mil", "template"):
            opts["lost_after"] = self.lost_after
        if self.tracker == "default":
            opts["blur_gate"] = self.blur_gate
        return opts
