"""Identification runs: drive a knob through a sweep, record the response, fit the play.

``run_sweep`` is hardware-agnostic: it takes a function that moves the knob and waits for
it to settle, and a function that measures the response (the tracker's image position of
a static target converted to an angle, a pose estimate, or a tendon-side encoder). On the
real robot these wrap the driver and the tracker; ``identify_sim_backlash`` wraps the
simulated plant.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from endolock.controllers.hysteresis import BacklashEstimate, identify_backlash, sweep_profile


def run_sweep(move: Callable[[float], None], measure: Callable[[], float],
              profile: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    u, y = [], []
    for q in profile:
        move(float(q))
        u.append(float(q))
        y.append(float(measure()))
    return np.asarray(u), np.asarray(y)


def identify_sim_backlash(plant_cfg, axis: int = 0, amplitude_rad: float = 0.3,
                          settle_s: float = 0.2, noise_rad: float = 0.0, seed: int = 0) -> BacklashEstimate:
    """Sweep knob ``axis`` of the simulated plant and fit its play (knob radians) from the
    tip's bending angle, optionally with measurement noise (rad of tip bend)."""
    from endolock.hil.plant import Plant

    plant = Plant(plant_cfg)
    plant.torque = True
    rng = np.random.default_rng(seed)
    t = [0]

    def move(q: float) -> None:
        plant.goal[axis] = q
        t[0] += round(settle_s * 1e9)
        plant.advance_to(t[0])

    def measure() -> float:
        return plant.tip_state().bend_rad[axis] + (rng.normal(0, noise_rad) if noise_rad else 0.0)

    u, y = run_sweep(move, measure, sweep_profile(amplitude_rad, cycles=2, points_per_leg=30))
    return identify_backlash(u, y)
