"""A small PID controller: every knob a documented attribute, time passed in (dt), no clock.

The skeleton's first form: integral clamping against windup and symmetric output limits.
"""

from __future__ import annotations

import math


class PID:
    def __init__(self, kp: float, ki: float = 0.0, kd: float = 0.0,
                 output_limit: float = math.inf) -> None:
        self.kp = kp  #: proportional gain
        self.ki = ki  #: integral gain (per second)
        self.kd = kd  #: derivative gain (seconds)
        self.output_limit = output_limit  #: |output| ceiling; the integral stops growing there
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self._last_error: float | None = None

    def update(self, error: float, dt: float) -> float:
        if dt <= 0:
            raise ValueError("dt must be positive")
        derivative = 0.0 if self._last_error is None else (error - self._last_error) / dt
        self._last_error = error
        candidate = self.integral + self.ki * error * dt
        out = self.kp * error + candidate + self.kd * derivative
        if abs(out) < self.output_limit:
            self.integral = candidate  # clamping anti-windup: integrate only while unsaturated
        out = self.kp * error + self.integral + self.kd * derivative
        return max(-self.output_limit, min(self.output_limit, out))
