import math

import cv2
import numpy as np
import pytest
from endolock.hil.colon import BENT, STRAIGHT, ColonRenderer, ColonTube, default_camera
from endolock.hil.trajectories import make, relative, table1_steps

from endolock.calibration import pinhole


@pytest.fixture(scope="module")
def tube():
    return ColonTube(STRAIGHT, seed=3)


def small_renderer(tube, noise=0.0):
    return ColonRenderer(tube, pinhole(160, 120, 0.535 * 160), noise_sigma=noise)


def test_same_pose_same_image_and_a_move_changes_it(tube):
    r = small_renderer(tube)
    T = tube.centre_pose(40.0)
    a, b = r.render(T), r.render(T)
    assert np.array_equal(a, b)
    moved = T.copy()
    moved[0, 3] += 2.0
    assert np.abs(r.render(moved).astype(int) - a.astype(int)).mean() > 2.0


def test_octagon_border_black_and_lumen_darkest_at_centre(tube):
    img = cv2.cvtColor(small_renderer(tube).render(tube.centre_pose(40.0)), cv2.COLOR_BGR2GRAY)
    assert img[0, 0] == 0 and img[-1, -1] == 0  # cut corners of the octagon
    h, w = img.shape
    centre = img[h // 2 - 5:h // 2 + 5, w // 2 - 5:w // 2 + 5].mean()
    ring = img[h // 2 - 5:h // 2 + 5, 5:20].mean()  # wall near the left edge
    assert centre < 0.3 * ring  # inverse-square fall-off: the far lumen is dark


def test_frame_has_trackable_texture(tube):
    r = ColonRenderer(tube, default_camera(), noise_sigma=1.5)
    gray = cv2.cvtColor(r.render(tube.centre_pose(40.0)), cv2.COLOR_BGR2GRAY)
    corners = cv2.goodFeaturesToTrack(gray, 500, 0.005, 8)
    assert corners is not None and len(corners) > 200


def test_fisheye_camera_renders_and_bent_tube_curves():
    tube = ColonTube(BENT, seed=1)
    cal = default_camera(fisheye=True, width=160, height=120)
    img = ColonRenderer(tube, cal, noise_sigma=0).render(tube.centre_pose(60.0))
    assert img.shape == (120, 160, 3) and img.max() > 100
    a, b = tube.centre_pose(0.0), tube.centre_pose(60.0)
    assert abs(b[0, 3] - a[0, 3]) > 5.0  # the centre line has moved sideways
    assert b[0, 2] > 0.05  # and the camera on it looks along the bend


def test_training_trajectory_is_source_a_table1():
    steps = table1_steps(np.random.default_rng(0))
    assert len(steps) == 1180
    S = np.abs(np.asarray(steps))
    x_only = S[:180]
    assert np.all(x_only[:, 1:] == 0) and x_only[:, 0].min() >= 0.5 and x_only[:, 0].max() <= 5.0
    assert np.all(S[180:300, [0, 2, 3, 4, 5]] == 0) and S[180:300, 1].max() <= 3.0
    rot = S[420:500]  # the roll-only block (after X 180, Y 120, Z 120)
    assert np.all(rot[:, :5] == 0) and rot[:, 5].max() <= math.radians(2) + 1e-12
    assert np.all(S[-320:, :].max(axis=0) > 0)  # the all-DoF block moves every DoF


def test_test_set_ranges_and_outback_returns_home():
    d = relative(make("test", 100, seed=2).poses)
    assert len(d) == 100
    assert np.abs(d[:, 0]).max() <= 3.0 + 1e-9 and np.abs(d[:, 2]).max() <= 5.0 + 1e-9
    assert np.abs(d[:, 2]).max() > 3.0  # Z really spans more than X/Y
    ob = make("outback", 20).poses
    assert np.allclose(ob[0], ob[-1]) and not np.allclose(ob[0], ob[10])
