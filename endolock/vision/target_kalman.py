"""Constant-velocity Kalman filter of the target's image position (filterpy).

State (x, y, vx, vy) in px and px/s; the process noise is white acceleration of
``accel_px_s2``; the measurement is the tracker's position with ``meas_px`` standard
deviation. ``advance(t_ns)`` moves the filter to a capture time (smoothing and prediction
across rejected frames); ``predict(t_ns)`` looks ahead without changing the filter, e.g.
by the camera's latency.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter


class TargetKalman:
    def __init__(self, accel_px_s2: float = 4000.0, meas_px: float = 0.5) -> None:
        self.accel = accel_px_s2
        self.meas = meas_px
        self.kf = KalmanFilter(dim_x=4, dim_z=2)
        self.kf.H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
        self.kf.R = np.eye(2) * meas_px**2
        self.t_ns: int | None = None

    def reset(self, x: float, y: float, t_ns: int, vx: float = 0.0, vy: float = 0.0) -> None:
        self.kf.x = np.array([[x], [y], [vx], [vy]], float)
        self.kf.P = np.diag([self.meas**2, self.meas**2, 200.0**2, 200.0**2])
        self.t_ns = t_ns

    def _fq(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        F = np.array([[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        q = self.accel**2
        a, b, c = dt**4 / 4, dt**3 / 2, dt**2
        Q = q * np.array([[a, 0, b, 0], [0, a, 0, b], [b, 0, c, 0], [0, b, 0, c]])
        return F, Q

    def advance(self, t_ns: int) -> tuple[float, float]:
        """Predict the filter forward to ``t_ns`` (no-op for an earlier time)."""
        if self.t_ns is None:
            raise RuntimeError("reset() first")
        dt = (t_ns - self.t_ns) / 1e9
        if dt > 0:
            F, Q = self._fq(dt)
            self.kf.predict(F=F, Q=Q)
            self.t_ns = t_ns
        return self.position

    def correct(self, x: float, y: float, meas_px: float | None = None) -> tuple[float, float]:
        R = None if meas_px is None else np.eye(2) * meas_px**2
        self.kf.update(np.array([[x], [y]]), R=R)
        return self.position

    def damp(self, factor: float) -> None:
        """Shrink the velocity (a long gap: do not let the prediction run away)."""
        self.kf.x[2:] *= factor

    def predict(self, t_ns: int) -> tuple[float, float]:
        """Where the target will be at ``t_ns`` (filter unchanged)."""
        if self.t_ns is None:
            raise RuntimeError("reset() first")
        dt = (t_ns - self.t_ns) / 1e9
        x = self.kf.x[:, 0]
        return float(x[0] + x[2] * dt), float(x[1] + x[3] * dt)

    @property
    def position(self) -> tuple[float, float]:
        return float(self.kf.x[0, 0]), float(self.kf.x[1, 0])

    @property
    def velocity(self) -> tuple[float, float]:
        return float(self.kf.x[2, 0]), float(self.kf.x[3, 0])
