"""Configuration of the motor backends ([drivers] in the deployment file)."""

from __future__ import annotations

from dataclasses import dataclass

from endolock.configschema import param


@dataclass(frozen=True)
class DriversConfig:
    """Which motor backend to use and how to reach it."""

    backend: str = param("sim", "backend name: sim (in-process), dynamixel (serial), cia402 (CAN)", choices=("sim", "dynamixel", "cia402"))
    n_motors: int = param(4, "motors driven: up/down knob, left/right knob, insertion, roll", ge=1, le=16)
