"""The target-lock system the loop drives: capture → measure → control → kinematics →
safety → drives, one span per stage.

The controller acts only on fresh observations (a new frame measured this cycle); in a
cycle without one the goals stay where they are. Whatever fails, ``safe_stop`` holds the
motors (or disables them when even that fails).
"""

from __future__ import annotations

from collections.abc import Callable

from endolock.capture.base import FrameSource
from endolock.drivers.base import Driver
from endolock.safety import SafetyFilter
from endolock.telemetry.spans import Spans
from endolock.types import Frame, MotorSetpoints, MotorState, TargetObservation, TrackStatus

TargetPick = Callable[[Frame], tuple[float, float, float] | None]


class LockSystem:
    def __init__(self, source: FrameSource, tracker, chain, driver: Driver, safety: SafetyFilter,
                 spans: Spans, pick_target: TargetPick | None = None) -> None:
        self.source = source
        self.tracker = tracker
        self.chain = chain
        self.driver = driver
        self.safety = safety
        self.spans = spans
        self.pick_target = pick_target
        self.locked = False
        self.frame: Frame | None = None
        self.state: MotorState | None = None
        self.observation: TargetObservation | None = None
        self.setpoints: MotorSetpoints | None = None
        self.frames_processed = 0
        self.holding_reason = ""
        self._last_obs_ns: int | None = None
        self._started = False

    def start(self, t_ns: int) -> None:
        self.driver.enable()
        state = self.driver.read()
        self.chain.reset(state)
        self.safety.reset(state, t_ns)
        self._started = True

    def lock_on(self, frame: Frame, x_px: float, y_px: float, radius_px: float) -> None:
        """The operator's pick: lock the target circle (x, y, r) seen in ``frame``."""
        self.tracker.init(frame, x_px, y_px, radius_px)
        obs = TargetObservation(x_px, y_px, radius_px, t_capture_ns=frame.t_capture_ns)
        self.chain.lock(obs)
        self.observation = obs
        self.locked = True

    # -- ControlSystem --------------------------------------------------------------
    def read(self, t_ns: int) -> None:
        if not self._started:
            self.start(t_ns)
        with self.spans.span("capture"):
            self.frame = self.source.read()
        with self.spans.span("drive_read"):
            self.state = self.driver.read()

    def update(self, t_ns: int, dt_s: float) -> None:
        fresh: TargetObservation | None = None
        frame = self.frame
        if frame is not None:
            if not self.locked and self.pick_target is not None:
                pick = self.pick_target(frame)
                if pick is not None:
                    self.lock_on(frame, *pick)
            elif self.locked:
                with self.spans.span("measure"):
                    fresh = self.tracker.update(frame)
                self.observation = fresh
                self.frames_processed += 1
        lost = self.observation is not None and self.observation.status is TrackStatus.LOST
        self.safety.measurement(fresh is not None and fresh.usable, t_ns)
        with self.spans.span("control"):
            if fresh is not None:
                obs_dt = dt_s if self._last_obs_ns is None else max(1e-6, (t_ns - self._last_obs_ns) / 1e9)
                self._last_obs_ns = t_ns
                demand = self.chain.control(fresh, obs_dt, t_ns)
                wanted = self.chain.kinematics(demand, obs_dt)
            else:
                wanted = None
        with self.spans.span("safety"):
            verdict = self.safety.filter(wanted, self.state, t_ns, dt_s, target_lost=lost)
        self.holding_reason = verdict.reason if verdict.holding else ""
        self.setpoints = verdict.setpoints
        if verdict.setpoints is None:
            self.driver.disable()
        elif verdict.holding:
            self.chain.reset(self.state)  # resume bumpless from where the motors are
        elif wanted is not None and hasattr(self.chain, "applied"):
            self.chain.applied(verdict.setpoints)  # a limit may have clipped the goals

    def write(self, t_ns: int) -> None:
        if self.setpoints is not None:
            with self.spans.span("drive_write"):
                self.driver.write(MotorSetpoints(self.setpoints.positions_rad, t_ns))

    def safe_stop(self, reason: str) -> None:
        self.holding_reason = reason
        try:
            self.driver.hold()
        except Exception:  # noqa: BLE001 - a failing hold must still end in disable
            self.driver.disable()
