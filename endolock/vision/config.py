"""Configuration of the vision stages ([vision] in the deployment file)."""

from __future__ import annotations

from dataclasses import dataclass

from endolock.configschema import param


@dataclass(frozen=True)
class VisionConfig:
    """Pre-processing and the target tracker."""

    tracker: str = param("default", "target tracker", choices=("default",))
    equalize: str = param("clahe", "contrast step before measuring", choices=("none", "hist", "clahe"))
    calibration: str = param("", "OpenCV FileStorage YAML of the camera; empty = no undistortion")
