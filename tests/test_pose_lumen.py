import numpy as np
import pytest
from endolock.hil.colon import STRAIGHT, ColonRenderer, ColonTube
from scipy.spatial.transform import Rotation

from endolock.calibration import pinhole
from endolock.vision.lumen import equalise, find_lumen

W, H = 320, 240


@pytest.fixture(scope="module")
def renderer():
    return ColonRenderer(ColonTube(STRAIGHT, seed=2), pinhole(W, H, 0.535 * W), noise_sigma=1.0)


def pose(yaw_deg=0.0, pitch_deg=0.0):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("yx", [yaw_deg, pitch_deg], degrees=True).as_matrix()
    T[2, 3] = 40.0
    return T


def test_lumen_found_at_the_centre_when_looking_down_the_tube(renderer):
    lumen = find_lumen(renderer.render(pose()))
    assert lumen.found
    assert abs(lumen.x_px - W / 2) < 8 and abs(lumen.y_px - H / 2) < 8
    assert 5 < lumen.radius_px < 0.4 * H


@pytest.mark.parametrize("yaw, pitch, side", [(12, 0, "left"), (-12, 0, "right"), (0, 12, "down"), (0, -12, "up")])
def test_lumen_moves_opposite_to_where_the_scope_turns(renderer, yaw, pitch, side):
    lumen = find_lumen(renderer.render(pose(yaw, pitch)))
    assert lumen.found
    dx, dy = lumen.x_px - W / 2, lumen.y_px - H / 2
    expected = {"left": dx < -20, "right": dx > 20, "down": dy > 20, "up": dy < -20}
    assert expected[side], (dx, dy)


def test_equalise_ignores_the_black_border():
    gray = np.zeros((10, 10), np.uint8)
    gray[2:8, 2:8] = np.arange(36, dtype=np.uint8).reshape(6, 6) + 100
    mask = (gray > 0).astype(np.uint8) * 255
    eq = equalise(gray, mask)
    assert eq[2, 2] == 0 and eq[7, 7] == 255  # the masked range spreads over 0..255
