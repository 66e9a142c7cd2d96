"""Configuration of the controller ([controller] in the deployment file)."""

from __future__ import annotations

from dataclasses import dataclass

from endolock.configschema import param


@dataclass(frozen=True)
class ControllerConfig:
    """The law that turns the target's pixel error into tip motion."""

    kind: str = param("pid", "control law", choices=("pid",))
    mode: str = param("centre", "centre: bring the target to the image centre; hold: keep it where it was locked", choices=("centre", "hold"))
    kp: float = param(2.0, "proportional gain, (rad/s of tip bending) per (rad of angular error)", ge=0)
    ki: float = param(0.3, "integral gain, per second", ge=0)
    kd: float = param(0.0, "derivative gain, seconds", ge=0)
    max_rate_rad_s: float = param(1.0, "largest tip bending rate the controller may ask for", gt=0)
    bend_per_motor: float = param(0.5, "tip bending angle per knob angle of the scope (pulley radius / tendon offset)", gt=0)
