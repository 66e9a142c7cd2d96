"""Shared helpers for the tracking tests: a textured scene warped by exact transforms."""

from __future__ import annotations

import cv2
import numpy as np
from endolock.hil.scene import draw_polyp, mucosa_texture

from endolock.types import Frame

W, H = 640, 480
CENTRE = (300.0, 240.0)
RADIUS = 30.0


def board(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tex = mucosa_texture(800, rng)
    draw_polyp(tex, (400.0, 400.0), RADIUS, rng)
    return tex


def view(tex: np.ndarray, dx: float = 0.0, dy: float = 0.0, angle_deg: float = 0.0, scale: float = 1.0,
         centre=CENTRE) -> tuple[np.ndarray, tuple[float, float]]:
    """The board seen with the polyp (texel 400, 400) moved to centre + (dx, dy), rotated by
    angle and scaled about itself. Returns (BGR image, true target position)."""
    cx, cy = centre[0] + dx, centre[1] + dy
    M = cv2.getRotationMatrix2D((400.0, 400.0), angle_deg, scale)
    M[:, 2] += np.array([cx - 400.0, cy - 400.0])
    img = cv2.warpAffine(tex, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return img, (cx, cy)


def frame(img: np.ndarray, k: int) -> Frame:
    return Frame(img, k * 40_000_000, k, "test")


def blank(k: int) -> Frame:
    return frame(np.full((H, W, 3), 120, np.uint8), k)
