"""The virtual endoscope's ground truth is exact: what it renders is where it says."""

import math

import cv2
import numpy as np
import pytest
from endolock.hil.config import HilConfig, PlantConfig
from endolock.hil.endoscope import VirtualEndoscope
from endolock.hil.plant import Plant, backlash

from endolock.clock import SimClock


def _centroid_of_red(image):
    b, g, r = cv2.split(image.astype(np.int16))
    mask = ((r - g) > 90).astype(np.uint8)
    _, _, stats, centres = cv2.connectedComponentsWithStats(mask)
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))  # the polyp, not a stray vessel
    return centres[biggest]


@pytest.mark.parametrize("goal", [(0.0, 0.0), (0.28, 0.43), (0.36, 0.5)])
def test_rendered_target_is_where_the_ground_truth_projects_it(goal):
    clock = SimClock()
    scope = VirtualEndoscope(HilConfig(), clock)
    scope.set_torque(True, 0)
    scope.command((*goal, 0.0, 0.0), 0)
    t = 1_000_000_000
    clock.sleep_until(t)
    image = scope.render(t)
    cx, cy = _centroid_of_red(image)
    tx, ty = scope.target_px(t)
    assert math.hypot(cx - tx, cy - ty) < 1.0


def test_bending_moves_the_view_the_documented_way():
    clock = SimClock()
    scope = VirtualEndoscope(HilConfig(), clock)
    x0, y0 = scope.target_px(0)
    scope.set_torque(True, 0)
    scope.command((0.0, 0.2, 0.0, 0.0), 0)  # left/right knob: bend about +y
    x1, y1 = scope.target_px(500_000_000)
    assert x1 < x0 - 20 and abs(y1 - y0) < 5  # the view turns right: the target moves left
    scope.command((0.2, 0.2, 0.0, 0.0), 500_000_000)  # up/down knob: bend about +x
    x2, y2 = scope.target_px(1_000_000_000)
    assert y2 > y1 + 20


def test_camera_delivers_frames_late_on_its_own_schedule():
    clock = SimClock()
    scope = VirtualEndoscope(HilConfig(), clock)  # 25 fps, 2 frames of latency
    cam = scope.camera()
    assert cam.read() is None  # nothing delivered yet at t = 0
    clock.sleep_until(80_000_000)
    f = cam.read()
    assert (f.seq, f.t_capture_ns) == (0, 0)
    assert cam.read() is None  # the same frame is not delivered twice
    clock.sleep_until(200_000_000)
    f = cam.read()
    assert f.seq == 3 and cam.frames_skipped == 2


def test_plant_motor_lag_speed_limit_and_travel_limit():
    cfg = PlantConfig(motor_tau_s=0.05, motor_max_speed_rad_s=100.0)
    p = Plant(cfg)
    p.torque = True
    p.goal = [1.0, 0.0, 0.0, 0.0]
    p.advance_to(50_000_000)  # one time constant
    assert p.pos[0] == pytest.approx(1 - math.exp(-1), abs=0.02)
    slow = Plant(PlantConfig(motor_max_speed_rad_s=1.0))
    slow.torque = True
    slow.goal = [10.0, 0, 0, 0]
    slow.advance_to(500_000_000)
    assert slow.pos[0] == pytest.approx(0.5, abs=0.01)
    slow.advance_to(5_000_000_000)
    assert slow.pos[0] == pytest.approx(cfg.bend_limit_rad / cfg.bend_per_motor)


def test_backlash_element_has_a_dead_band():
    out = 0.0
    out = backlash(out, 0.05, 0.1)
    assert out == 0.0  # inside the slack
    out = backlash(out, 0.3, 0.1)
    assert out == pytest.approx(0.2)
    out = backlash(out, 0.2, 0.1)
    assert out == pytest.approx(0.2)  # reversing: slack first
    out = backlash(out, 0.0, 0.1)
    assert out == pytest.approx(0.1)
