"""The controller stages as the loop sees them: Control (observation → tip demand) and
Kinematics (tip demand → motor setpoints). ``make_controller`` builds the chain named by
the configuration.
"""

from __future__ import annotations

import math

from endolock.controllers.config import ControllerConfig
from endolock.controllers.pid import PID

from endolock.types import MotorSetpoints, MotorState, TargetObservation, TipDemand


class PixelPIDChain:
    """Per-axis PID on the target's angular error, bend rates integrated into knob goals.

    Sign convention (camera x right, y down, z forward): bending about +y turns the view
    right, so a target right of the goal needs a positive rate about y; bending about +x
    turns the view down, so a target below the goal needs a negative rate about x.
    """

    def __init__(self, cfg: ControllerConfig, focal_px: float, centre_px: tuple[float, float]) -> None:
        self.cfg = cfg
        self.focal_px = focal_px
        self.centre_px = centre_px
        self.goal_px = centre_px
        self.pid_x = PID(cfg.kp, cfg.ki, cfg.kd, cfg.max_rate_rad_s)
        self.pid_y = PID(cfg.kp, cfg.ki, cfg.kd, cfg.max_rate_rad_s)
        self._goals: list[float] = []

    def lock(self, obs: TargetObservation) -> None:
        """Called once when the operator locks a target."""
        self.goal_px = self.centre_px if self.cfg.mode == "centre" else (obs.x_px, obs.y_px)

    def reset(self, state: MotorState) -> None:
        self._goals = list(state.positions_rad)
        self.pid_x.reset()
        self.pid_y.reset()

    def control(self, obs: TargetObservation | None, dt_s: float) -> TipDemand:
        if obs is None or not obs.usable:
            return TipDemand()
        ex = math.atan2(obs.x_px - self.goal_px[0], self.focal_px)
        ey = math.atan2(obs.y_px - self.goal_px[1], self.focal_px)
        return TipDemand(bend_rate_rad_s=(-self.pid_y.update(ey, dt_s), self.pid_x.update(ex, dt_s)))

    def kinematics(self, demand: TipDemand, dt_s: float) -> MotorSetpoints:
        k = self.cfg.bend_per_motor
        for axis in (0, 1):
            self._goals[axis] += demand.bend_rate_rad_s[axis] / k * dt_s
        return MotorSetpoints(tuple(self._goals))


def make_controller(cfg: ControllerConfig, focal_px: float, centre_px: tuple[float, float]) -> PixelPIDChain:
    return PixelPIDChain(cfg, focal_px, centre_px)
