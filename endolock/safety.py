"""The last stage before the drives: limits, rate limits, stale-measurement watchdog and
e-stop, applied whatever the controller asked for.

Everything here commands *positions*: to hold is to keep the goal where the motors are,
which stops them. There is no velocity that could keep going when something fails.
"""

from __future__ import annotations

from dataclasses import dataclass

from endolock.types import MotorSetpoints, MotorState


@dataclass
class SafetyVerdict:
    setpoints: MotorSetpoints | None  # None = disable the drives
    holding: bool
    reason: str = ""


class SafetyFilter:
    def __init__(self, position_limit_rad, rate_limit_rad_s, stale_s: float, lost_action: str = "hold") -> None:
        self.position_limit = tuple(float(x) for x in position_limit_rad)
        self.rate_limit = tuple(float(x) for x in rate_limit_rad_s)
        self.stale_ns = round(stale_s * 1e9)
        self.lost_action = lost_action
        self.estopped = False
        self._last: tuple[float, ...] | None = None
        self.last_usable_ns: int | None = None
        self.limited = 0  # setpoints clipped by a limit: shows a controller pushing too hard
        self.holds = 0

    def estop(self) -> None:
        self.estopped = True

    def reset(self, state: MotorState, t_ns: int) -> None:
        """Start from where the motors are (bumpless: the first goal is the present)."""
        n = len(state.positions_rad)
        self._last = tuple(state.positions_rad)
        self.last_usable_ns = t_ns
        self.position_limit = self.position_limit[:n]
        self.rate_limit = self.rate_limit[:n]

    def measurement(self, usable: bool, t_ns: int) -> None:
        if usable:
            self.last_usable_ns = t_ns

    def filter(self, wanted: MotorSetpoints | None, state: MotorState, t_ns: int, dt_s: float,
               target_lost: bool = False) -> SafetyVerdict:
        if self._last is None:
            self.reset(state, t_ns)
        if self.estopped:
            return SafetyVerdict(None, True, "e-stop")
        if not state.ok:
            return SafetyVerdict(None, True, f"drive fault: {state.fault.value} {state.detail}".strip())
        reason = ""
        if target_lost:
            if self.lost_action == "disable":
                return SafetyVerdict(None, True, "target lost")
            reason = "target lost"
        elif self.last_usable_ns is None or t_ns - self.last_usable_ns > self.stale_ns:
            reason = "stale measurement"
        if reason or wanted is None:
            self.holds += 1
            return SafetyVerdict(MotorSetpoints(self._last, t_ns), True, reason or "no demand")
        out = []
        for i, goal in enumerate(wanted.positions_rad):
            lo_rate = self._last[i] - self.rate_limit[i] * dt_s
            hi_rate = self._last[i] + self.rate_limit[i] * dt_s
            g = min(max(goal, lo_rate), hi_rate)
            g = min(max(g, -self.position_limit[i]), self.position_limit[i])
            if g != goal:
                self.limited += 1
            out.append(g)
        self._last = tuple(out)
        return SafetyVerdict(MotorSetpoints(self._last, t_ns), False)
