"""The mechanical plant of the virtual scope: motors, tendon backlash, bending section,
insertion and roll, integrated on a fixed 1 ms sub-step so that results depend only on the
command history and the seed, never on how often the loop looks."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from endolock.hil.config import PlantConfig

SUBSTEP_NS = 1_000_000


@dataclass(frozen=True, slots=True)
class TipState:
    t_ns: int
    bend_rad: tuple[float, float]  # (about camera x: up/down, about camera y: left/right)
    insertion_mm: float
    roll_rad: float


def backlash(output: float, command: float, half_width: float) -> float:
    """Play between a knob and its tendon: the output moves only once the command has
    taken up the slack on one side (the classic backlash, or 'hysteresis', element)."""
    if command - half_width > output:
        return command - half_width
    if command + half_width < output:
        return command + half_width
    return output


class Plant:
    """Motor positions follow their goals through a rate-limited first-order lag."""

    def __init__(self, cfg: PlantConfig, start_ns: int = 0) -> None:
        self.cfg = cfg
        n = cfg.n_motors
        self.n_motors = n
        self.pos = [0.0] * n
        self.vel = [0.0] * n
        self.goal = [0.0] * n
        self.torque = False
        self.t_ns = start_ns
        self._through_backlash = [0.0, 0.0]  # knob angle that reached the tendons
        #: fault injection: the tendons slip on the knob pulleys, so the knobs turn but the
        #: tip stays where it is (what source A's E = R − F check is there to catch)
        self.tendons_slip = False
        self._slip_offset = [0.0, 0.0]  # knob travel lost to slip: the knob-to-tip relation shifts for good
        self._alpha = 1.0 - math.exp(-SUBSTEP_NS / 1e9 / cfg.motor_tau_s)
        self._max_step = cfg.motor_max_speed_rad_s * SUBSTEP_NS / 1e9
        self._knob_limit = cfg.bend_limit_rad / cfg.bend_per_motor
        self.history: deque[TipState] = deque(maxlen=4000)  # 4 s at the 1 ms sub-step
        self.history.append(self.tip_state())
        self._rng = np.random.default_rng(cfg.seed)

    def advance_to(self, t_ns: int) -> None:
        while self.t_ns + SUBSTEP_NS <= t_ns:
            self._substep()
            self.t_ns += SUBSTEP_NS
            self.history.append(self.tip_state())

    def _substep(self) -> None:
        half = self.cfg.backlash_rad / 2
        dt = SUBSTEP_NS / 1e9
        for i in range(self.n_motors):
            if self.torque:
                step = (self.goal[i] - self.pos[i]) * self._alpha
                step = max(-self._max_step, min(self._max_step, step))
            else:
                step = 0.0
            new = self.pos[i] + step
            if i < 2:  # the knobs stop at the bending section's travel limit
                new = max(-self._knob_limit, min(self._knob_limit, new))
            self.vel[i] = (new - self.pos[i]) / dt
            if i < 2 and self.tendons_slip:
                self._slip_offset[i] += new - self.pos[i]
            self.pos[i] = new
        for i in range(2):
            driven = self.pos[i] - self._slip_offset[i]
            self._through_backlash[i] = backlash(self._through_backlash[i], driven, half)

    def tip_state(self) -> TipState:
        k = self.cfg.bend_per_motor
        ins = self.pos[2] * self.cfg.insertion_mm_per_rad if self.n_motors > 2 else 0.0
        roll = self.pos[3] if self.n_motors > 3 else 0.0
        return TipState(
            t_ns=self.t_ns,
            bend_rad=(self._through_backlash[0] * k, self._through_backlash[1] * k),
            insertion_mm=ins,
            roll_rad=roll,
        )

    def state_at(self, t_ns: int) -> TipState:
        """The tip as it was at ``t_ns`` (for a camera that delivers late). The history
        holds one state per sub-step, so the index follows from the time directly."""
        hist = self.history
        if t_ns >= hist[-1].t_ns:
            return hist[-1]
        back = (hist[-1].t_ns - t_ns + SUBSTEP_NS - 1) // SUBSTEP_NS
        return hist[max(0, len(hist) - 1 - back)]

    def encoder(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        return tuple(self.pos), tuple(self.vel)


def tip_pose(state: TipState, cfg: PlantConfig) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-world rotation and camera centre (mm) for a constant-curvature section.

    The world frame is the straight tip's camera frame (x right, y down, z forward).
    A bend of (a, b) rotates the tip about the axis (a, b, 0)/|(a, b)| by |(a, b)|.
    """
    a, b = state.bend_rad
    theta = math.hypot(a, b)
    length = cfg.bending_length_mm
    z = np.array([0.0, 0.0, 1.0])
    if theta < 1e-9:
        rot = np.eye(3)
        pos = np.zeros(3)
    else:
        axis = np.array([a, b, 0.0]) / theta
        rot = _rodrigues(axis, theta)
        towards = np.cross(axis, z)
        pos = (length / theta) * ((1 - math.cos(theta)) * towards + math.sin(theta) * z) - length * z
    roll = _rodrigues(z, state.roll_rad)
    return roll @ rot, roll @ pos + state.insertion_mm * z


def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)
