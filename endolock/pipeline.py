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
from endolock.operator import ClearEStop, EStop, Lock, OperatorMailbox, Release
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
        self.mailbox: OperatorMailbox | None = None  # commands from the operator's threads
        self._pending_lock: Lock | None = None
        self.notice = ""  # the last operator command's outcome, for the status
        self.pose_monitor = None  # optional PoseMonitor: did the motors' motion reach the tip?
        self.hold_on_disagreement = False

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

    def release(self) -> None:
        """Stop servoing on the target; the motors hold where they are."""
        self.locked = False
        self.observation = None
        self._pending_lock = None

    def _apply(self, command) -> None:
        if isinstance(command, Lock):
            self._pending_lock = command
        elif isinstance(command, Release):
            self.release()
            self.notice = "released"
        elif isinstance(command, EStop):
            self.safety.estop()
            self.driver.disable()
            self.notice = "e-stop"
        elif isinstance(command, ClearEStop) and self.safety.estopped:
            self.safety.estopped = False
            self.release()
            self.driver.enable()
            state = self.driver.read()
            self.chain.reset(state)
            self.safety.reset(state, state.t_ns)
            self.notice = "e-stop cleared"

    def status(self, t_ns: int) -> dict:
        obs = self.observation
        return {
            "t_ns": t_ns,
            "state": "e-stop" if self.safety.estopped else ("locked" if self.locked else "idle"),
            "holding": self.holding_reason,
            "notice": self.notice,
            "frames_processed": self.frames_processed,
            "target": None if obs is None else {"x_px": obs.x_px, "y_px": obs.y_px, "radius_px": obs.radius_px,
                                                "status": obs.status.value},
            "motors_rad": None if self.state is None else list(self.state.positions_rad),
            "drive_fault": None if self.state is None else self.state.fault.value,
            "motion_check": None if self.pose_monitor is None or self.pose_monitor.verdict is None
            else self.pose_monitor.verdict.status.value,
        }

    # -- ControlSystem --------------------------------------------------------------
    def read(self, t_ns: int) -> None:
        if not self._started:
            self.start(t_ns)
        if self.mailbox is not None:
            for command in self.mailbox.drain():
                self._apply(command)
        with self.spans.span("capture"):
            self.frame = self.source.read()
        with self.spans.span("drive_read"):
            self.state = self.driver.read()
        if self.pose_monitor is not None:
            self.pose_monitor.motors(self.state)

    def update(self, t_ns: int, dt_s: float) -> None:
        fresh: TargetObservation | None = None
        frame = self.frame
        if frame is not None:
            if self._pending_lock is not None:
                self._lock_from_operator(frame, self._pending_lock)
            elif not self.locked and self.pick_target is not None:
                pick = self.pick_target(frame)
                if pick is not None:
                    self.pick_target = None  # the start-up pick is used once; later locks come from the operator
                    self.lock_on(frame, *pick)
            elif self.locked:
                with self.spans.span("measure"):
                    fresh = self.tracker.update(frame)
                self.observation = fresh
                self.frames_processed += 1
        motion_fault = ""
        if frame is not None and self.pose_monitor is not None:
            with self.spans.span("pose"):
                check = self.pose_monitor.frame(frame)
            if check is not None and check.fault and self.hold_on_disagreement:
                motion_fault = f"motion check: {check.status.value}"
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
            if motion_fault:
                wanted = None  # the drive train is not doing what it is told: do not push on
        with self.spans.span("safety"):
            verdict = self.safety.filter(wanted, self.state, t_ns, dt_s, target_lost=lost)
        self.holding_reason = (motion_fault or verdict.reason) if verdict.holding else ""
        self.setpoints = verdict.setpoints
        if verdict.setpoints is None:
            self.driver.disable()
        elif verdict.holding:
            self.chain.reset(self.state)  # resume bumpless from where the motors are
        elif wanted is not None and hasattr(self.chain, "applied"):
            self.chain.applied(verdict.setpoints)  # a limit may have clipped the goals

    def _lock_from_operator(self, frame: Frame, cmd: Lock) -> None:
        self._pending_lock = None
        h, w = frame.image.shape[:2]
        if not (0 <= cmd.x_px < w and 0 <= cmd.y_px < h):
            self.notice = f"lock refused: ({cmd.x_px:.0f}, {cmd.y_px:.0f}) is outside the {w}x{h} frame"
            return
        try:
            self.lock_on(frame, cmd.x_px, cmd.y_px, cmd.radius_px)
        except ValueError as exc:  # the tracker refuses a circle it cannot use
            self.notice = f"lock refused: {exc}"
            return
        self.chain.reset(self.state)  # start servoing from where the motors are
        self.notice = "locked"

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
