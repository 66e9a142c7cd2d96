import math

import numpy as np

from endolock.vision.descriptors import grid_descriptor, lumen_descriptor, lumen_regions


def test_uniform_flow_fills_every_cell_with_the_same_mean():
    xs, ys = np.meshgrid(np.arange(5, 640, 20.0), np.arange(5, 480, 20.0))
    p0 = np.stack([xs.ravel(), ys.ravel()], 1)
    d = grid_descriptor(p0, p0 + [2.0, -1.0], 640, 480)
    assert d.shape == (50,)
    assert np.allclose(d[0::2], 2.0) and np.allclose(d[1::2], -1.0)


def test_grid_cells_are_row_major_and_empty_cells_are_zero():
    # two vectors in cell (row 0, col 1), one in cell (row 4, col 4)
    p0 = np.array([[130.0, 10.0], [140.0, 20.0], [630.0, 470.0]])
    p1 = p0 + np.array([[1.0, 0.0], [3.0, 2.0], [-4.0, 5.0]])
    d = grid_descriptor(p0, p1, 640, 480)
    expected = np.zeros(50)
    expected[2:4] = [2.0, 1.0]  # cell 1: mean of (1,0) and (3,2)
    expected[48:50] = [-4.0, 5.0]  # cell 24
    assert np.allclose(d, expected)


def test_lumen_regions_disc_then_quadrants():
    p0 = np.array([[100.0, 100.0], [10.0, 10.0], [190.0, 10.0], [10.0, 190.0], [190.0, 190.0]])
    assert lumen_regions(p0, 100, 100, 30).tolist() == [0, 1, 2, 3, 4]


def test_lumen_descriptor_lengths_and_angles():
    xc, yc, r = 100.0, 100.0, 20.0
    p0 = np.array([[100.0, 105.0], [95.0, 100.0],  # disc: flows (3,0) and (0,3)
                   [20.0, 20.0],  # top-left: flow (0,-2) → angle -90°
                   [180.0, 20.0], [170.0, 30.0],  # top-right: (1,1) and (2,2)
                   [180.0, 180.0]])  # bottom-right: (-1, 0) → 180°
    d = np.array([[3, 0], [0, 3], [0, -2], [1, 1], [2, 2], [-1, 0]], float)
    v = lumen_descriptor(p0, p0 + d, xc, yc, r)
    assert v.shape == (10,)
    assert math.isclose(v[0], 3.0) and math.isclose(v[1], math.pi / 4)  # circular mean of 0 and 90°
    assert math.isclose(v[2], 2.0) and math.isclose(v[3], -math.pi / 2)
    assert math.isclose(v[4], (math.sqrt(2) + math.sqrt(8)) / 2) and math.isclose(v[5], math.pi / 4)
    assert v[6] == 0 and v[7] == 0  # bottom-left: empty
    assert math.isclose(v[8], 1.0) and math.isclose(abs(v[9]), math.pi)


def test_mean_angle_does_not_jump_across_pi():
    p0 = np.array([[10.0, 10.0], [12.0, 12.0]])
    d = np.array([[-1.0, 0.01], [-1.0, -0.01]])  # both point left: +179.4° and -179.4°
    v = lumen_descriptor(p0, p0 + d, 100, 100, 5)
    assert abs(abs(v[3]) - math.pi) < 1e-3  # not the arithmetic mean, 0
