"""Source A's two flow descriptors.

- ``grid_descriptor``: the image split in 5×5 equal cells; per cell (row-major, top-left
  first) the mean dx then the mean dy of the vectors starting in it → 50 values. An empty
  cell gives 0, 0.
- ``lumen_descriptor``: region 1 = the lumen disc (centre, radius); regions 2–5 = the
  quadrants split at the lumen centre, outside the disc, in the order top-left, top-right,
  bottom-left, bottom-right (image y grows downwards); per region the mean flow length then
  the mean flow angle (radians, atan2(dy, dx)) → 10 values. The mean angle is the circular
  mean (the angle of the summed unit vectors), which equals the arithmetic mean when the
  angles do not straddle ±π and does not jump when they do. An empty region gives 0, 0.
"""

from __future__ import annotations

import numpy as np

GRID = 5
GRID_SIZE = 2 * GRID * GRID  # 50
LUMEN_SIZE = 10


def grid_descriptor(p0: np.ndarray, p1: np.ndarray, width: int, height: int) -> np.ndarray:
    p0 = np.asarray(p0, np.float64).reshape(-1, 2)
    d = np.asarray(p1, np.float64).reshape(-1, 2) - p0
    out = np.zeros(GRID_SIZE)
    if len(p0) == 0:
        return out
    col = np.clip((p0[:, 0] * GRID / width).astype(int), 0, GRID - 1)
    row = np.clip((p0[:, 1] * GRID / height).astype(int), 0, GRID - 1)
    cell = row * GRID + col
    count = np.bincount(cell, minlength=GRID * GRID)
    sx = np.bincount(cell, d[:, 0], minlength=GRID * GRID)
    sy = np.bincount(cell, d[:, 1], minlength=GRID * GRID)
    nz = count > 0
    out[0::2][nz] = sx[nz] / count[nz]
    out[1::2][nz] = sy[nz] / count[nz]
    return out


def lumen_regions(p0: np.ndarray, xc: float, yc: float, radius: float) -> np.ndarray:
    """Region index 0..4 (= source regions 1..5) of each start point."""
    p0 = np.asarray(p0, np.float64).reshape(-1, 2)
    inside = np.hypot(p0[:, 0] - xc, p0[:, 1] - yc) <= radius
    quadrant = 1 + (p0[:, 0] >= xc).astype(int) + 2 * (p0[:, 1] >= yc).astype(int)
    return np.where(inside, 0, quadrant)


def lumen_descriptor(p0: np.ndarray, p1: np.ndarray, xc: float, yc: float, radius: float) -> np.ndarray:
    p0 = np.asarray(p0, np.float64).reshape(-1, 2)
    d = np.asarray(p1, np.float64).reshape(-1, 2) - p0
    out = np.zeros(LUMEN_SIZE)
    if len(p0) == 0:
        return out
    region = lumen_regions(p0, xc, yc, radius)
    length = np.hypot(d[:, 0], d[:, 1])
    angle = np.arctan2(d[:, 1], d[:, 0])
    for k in range(5):
        sel = region == k
        if not sel.any():
            continue
        out[2 * k] = length[sel].mean()
        out[2 * k + 1] = np.arctan2(np.sin(angle[sel]).mean(), np.cos(angle[sel]).mean())
    return out
