"""Did the commanded tip motion really happen? Source A's E(t) = R(t) − F(t) as a check.

R is the pose change the loop commanded over a frame interval (from kinematics), F the
pose change the camera measured (a PoseDelta). Both are summed over a short sliding window
(single frames are noisy, a stuck tip shows over several) and compared:

- ``ok``: F agrees with R within ``tol_mm + rel_tol·|R|`` (and the same for rotation);
- ``slip``: the tip moved much less than commanded (tendon slip, backlash, a tip held back);
- ``looping``: insertion was commanded but the tip did not advance (the shaft loops or
  buckles instead of carrying the tip forward);
- ``contact``: the tip moved, but not where it was sent (the wall deflects it);
- ``unknown``: the measurement is too poor to judge (low quality): no verdict either way.

A disagreement is reported only after ``trip_frames`` consecutive disagreeing updates, so
that one bad frame does not stop a procedure. ``update`` is pure in time: the caller passes
one commanded and one measured change per frame.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from endolock.configschema import param


class MotionStatus(StrEnum):
    OK = "ok"
    SLIP = "slip"
    LOOPING = "looping"
    CONTACT = "contact"
    UNKNOWN = "unknown"


@dataclass(frozen=True)
class MotionCheckConfig:
    window: int = param(5, "frames summed before comparing commanded and measured motion", ge=1)
    tol_mm: float = param(1.0, "absolute translation tolerance over the window, mm", ge=0)
    tol_deg: float = param(1.0, "absolute rotation tolerance over the window, degrees", ge=0)
    rel_tol: float = param(0.35, "tolerance as a fraction of the commanded motion", ge=0, le=1)
    min_quality: float = param(0.3, "measurements below this quality are not judged", ge=0, le=1)
    trip_frames: int = param(3, "consecutive disagreements before a fault is reported", ge=1)
    stall_ratio: float = param(0.3, "measured/commanded length below which the tip 'did not move'", ge=0, le=1)


@dataclass(frozen=True, slots=True)
class MotionVerdict:
    status: MotionStatus
    error_t_mm: tuple[float, float, float]  # E = R − F over the window, translation
    error_r_rad: tuple[float, float, float]  # and rotation (vector difference)
    ratio: float  # |F| / |R| of the dominant part (translation, or rotation if none)
    consecutive: int  # disagreeing updates in a row

    @property
    def fault(self) -> bool:
        return self.status in (MotionStatus.SLIP, MotionStatus.LOOPING, MotionStatus.CONTACT)


def _vec(d, attr: str) -> np.ndarray:
    return np.asarray(getattr(d, attr), dtype=np.float64).reshape(3)


class MotionCheck:
    def __init__(self, cfg: MotionCheckConfig | None = None) -> None:
        self.cfg = cfg or MotionCheckConfig()
        self._cmd: deque[np.ndarray] = deque(maxlen=self.cfg.window)
        self._meas: deque[np.ndarray] = deque(maxlen=self.cfg.window)
        self._bad = 0
        self._last_bad = MotionStatus.OK

    def reset(self) -> None:
        self._cmd.clear()
        self._meas.clear()
        self._bad = 0

    def update(self, commanded, measured) -> MotionVerdict:
        """``commanded``: anything with ``t_mm`` and ``r_rad`` (a PoseDelta); ``measured``: a
        PoseDelta from an estimator, in the same (earlier camera) frame."""
        c = self.cfg
        quality = float(getattr(measured, "quality", 1.0))
        if quality < c.min_quality:
            return MotionVerdict(MotionStatus.UNKNOWN, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), float("nan"), self._bad)
        self._cmd.append(np.r_[_vec(commanded, "t_mm"), _vec(commanded, "r_rad")])
        self._meas.append(np.r_[_vec(measured, "t_mm"), _vec(measured, "r_rad")])
        R = np.sum(self._cmd, axis=0)
        F = np.sum(self._meas, axis=0)
        E = R - F
        status, ratio = self._classify(R, F, E)
        if status is MotionStatus.OK:
            self._bad = 0
        else:
            self._bad += 1
        reported = status if (status is MotionStatus.OK or self._bad >= c.trip_frames) else MotionStatus.OK
        return MotionVerdict(reported, tuple(float(v) for v in E[:3]), tuple(float(v) for v in E[3:]),
                             ratio, self._bad)

    def _classify(self, R: np.ndarray, F: np.ndarray, E: np.ndarray) -> tuple[MotionStatus, float]:
        c = self.cfg
        rt, ft = np.linalg.norm(R[:3]), np.linalg.norm(F[:3])
        rr, fr = np.linalg.norm(R[3:]), np.linalg.norm(F[3:])
        ok_t = np.linalg.norm(E[:3]) <= c.tol_mm + c.rel_tol * rt
        ok_r = np.linalg.norm(E[3:]) <= math.radians(c.tol_deg) + c.rel_tol * rr
        # the dominant part of the command decides what 'moved' means
        use_t = rt >= 1e-9 and (rt / 10.0 >= rr * 57.3 / 10.0 or rr < 1e-9)  # 1 mm ~ 1 degree
        ratio = (ft / rt) if use_t else (fr / rr if rr > 1e-9 else float("nan"))
        if ok_t and ok_r:
            return MotionStatus.OK, ratio
        if use_t and R[2] > c.tol_mm and F[2] < c.stall_ratio * R[2]:
            return MotionStatus.LOOPING, ratio
        if math.isfinite(ratio) and ratio < c.stall_ratio:
            return MotionStatus.SLIP, ratio
        return MotionStatus.CONTACT, ratio
