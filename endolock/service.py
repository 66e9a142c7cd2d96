"""Assembles a running system from a configuration: clock, source, tracker, controller,
safety, driver and loop. `endolock demo` and `endolock run` both build through here."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

from endolock.clock import Clock, MonotonicClock, SimClock
from endolock.config import Config
from endolock.controllers.chain import make_controller
from endolock.drivers.base import Driver, driver_from_config, open_driver
from endolock.loop import Loop
from endolock.pipeline import LockSystem, TargetPick
from endolock.safety import SafetyFilter
from endolock.telemetry.spans import Spans
from endolock.vision.trackers import make_tracker


@dataclass
class Assembly:
    cfg: Config
    clock: Clock
    loop: Loop
    system: LockSystem
    scope: object | None = None  # the VirtualEndoscope when the camera is virtual
    stack: contextlib.ExitStack = field(default_factory=contextlib.ExitStack)

    def close(self) -> None:
        self.stack.close()


def build(cfg: Config, *, realtime: bool | None = None, drives: str | None = None,
          pick_target: TargetPick | None = None) -> Assembly:
    use_real = (cfg.loop.clock == "real") if realtime is None else realtime
    clock: Clock = MonotonicClock() if use_real else SimClock()
    stack = contextlib.ExitStack()
    try:
        scope = None
        cal = _calibration(cfg)  # read once: intrinsics, tracker and pose check share it
        if cfg.camera.source == "virtual":
            from endolock.hil.endoscope import VirtualEndoscope

            scope = VirtualEndoscope(cfg.hil, clock)
            source = scope.camera()
            focal, width, height = cfg.hil.camera.focal_px, cfg.hil.camera.width, cfg.hil.camera.height
            if pick_target is None:
                pick_target = _ground_truth_pick(scope)
        else:
            from endolock.capture.base import open_source

            cam = cfg.camera
            source = open_source(cam.source, width=cam.width, height=cam.height, fps=cam.fps,
                                 fourcc=cam.fourcc, stall_s=cam.stall_s)
            focal, width, height = _intrinsics(cfg, source, cal)
        stack.callback(source.close)
        source.open()
        driver = _driver(cfg, clock, scope, drives, stack)
        spans = Spans()
        chain = make_controller(cfg.controller, focal, (width / 2, height / 2))
        safety = SafetyFilter(cfg.safety.position_limit_rad, cfg.safety.rate_limit_rad_s,
                              cfg.safety.stale_frame_s, cfg.safety.lost_target_action)
        tracker = make_tracker(cfg.vision.tracker, **cfg.vision.tracker_options(), calibration=cal)
        system = LockSystem(source, tracker, chain, driver, safety, spans, pick_target)
        if cfg.pose.estimator != "off":
            system.pose_monitor = _pose_monitor(cfg, cal, focal, width, height)
            system.hold_on_disagreement = cfg.pose.on_disagreement == "hold"
        loop = Loop(clock, cfg.loop.rate_hz, system, spans)
        return Assembly(cfg, clock, loop, system, scope, stack)
    except BaseException:
        stack.close()
        raise


def _driver(cfg: Config, clock: Clock, scope, drives: str | None, stack: contextlib.ExitStack) -> Driver:
    backend = drives or cfg.drivers.backend
    n = cfg.drivers.n_motors
    if scope is not None and backend != "sim":
        # The simulated drive behind a real link (pty / virtual CAN), moving the virtual scope.
        from endolock.hil.drives import start_simulated_drives

        return stack.enter_context(start_simulated_drives(backend, n_motors=n, world=scope))
    if backend == "sim":
        driver = open_driver("sim", n_motors=n, world=scope, clock=clock)
    else:
        driver = driver_from_config(cfg.drivers, clock=clock)
    stack.enter_context(driver)
    return driver


def _pose_monitor(cfg: Config, cal, focal: float, width: int, height: int):
    from endolock.calibration import pinhole
    from endolock.motion_check import MotionCheck
    from endolock.pose_monitor import PoseMonitor
    from endolock.vision.pose import make_pose_estimator

    estimator = make_pose_estimator(cfg.pose.estimator, cal or pinhole(width, height, focal), lumen_radius_mm=cfg.pose.lumen_radius_mm or None,
                                    scale=cfg.pose.scale)
    return PoseMonitor(estimator, cfg.controller.geometry.kinematics(), MotionCheck(cfg.pose.check))


def _intrinsics(cfg: Config, source, cal) -> tuple[float, int, int]:
    if cal is not None:
        return cal.fx, cal.width, cal.height
    # Without a calibration, a typical scope's ~100° field of view.
    width, height = source.width or cfg.camera.width, source.height or cfg.camera.height
    return width / 2 / 1.19, width, height


def _calibration(cfg: Config):
    if not cfg.vision.calibration:
        return None
    from endolock.calibration import load_calibration

    return load_calibration(cfg.vision.calibration)


def _ground_truth_pick(scope) -> TargetPick:
    """In the virtual endoscope the operator's click is exact: the target's true circle."""

    def pick(frame):
        x, y = scope.target_px(frame.t_capture_ns)
        return x, y, scope.target_radius_px(frame.t_capture_ns)

    return pick
