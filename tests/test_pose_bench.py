import math

import numpy as np
from endolock.hil.colon import STRAIGHT

from endolock.bench.pose import _drift, _errors
from endolock.vision.pose_tube import DEFAULT_LUMEN_RADIUS_MM


def test_errors_per_dof_and_totals():
    truth = np.zeros((4, 6))
    est = np.zeros((4, 6))
    est[:, 0] = 0.3  # x off by 0.3 mm everywhere
    est[:, 4] = math.radians(0.2)  # yaw off by 0.2°
    m = _errors(est, truth, "t_")
    assert math.isclose(m["t_rmse_x_mm"], 0.3) and m["t_rmse_y_mm"] == 0.0
    assert math.isclose(m["t_rmse_ry_deg"], 0.2) and m["t_rmse_rx_deg"] == 0.0
    assert math.isclose(m["t_rmse_mm"], 0.3) and math.isclose(m["t_rmse_deg"], 0.2)


def test_drift_is_where_the_chain_ends():
    out_and_back = np.array([[0, 0, 1.5, 0, 0, 0]] * 3 + [[0, 0, -1.5, 0, 0, 0]] * 3, float)
    assert _drift(out_and_back) == (0.0, 0.0)
    short = out_and_back.copy()
    short[-1, 2] = -1.0  # the last step back measured 0.5 mm short
    mm, deg = _drift(short)
    assert math.isclose(mm, 0.5) and deg == 0.0


def test_default_ruler_is_the_synthetic_tubes_mean_radius():
    assert abs(DEFAULT_LUMEN_RADIUS_MM - STRAIGHT.mean_radius_mm) < 0.01
