"""Image-space disturbances of clinical endoscopy, applied to a rendered frame.

Each effect is a small pure function of (image, time, parameters, rng) so a sequence is
reproducible from its seed. Geometry-changing effects (motion blur, interlacing, zoom,
rotation, target near the edge) live in the renderer and the motion profile instead,
because they need the scene at several instants or a different camera path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Disturbances:
    """What spoils a sequence. Every field off by default (a clean lab sequence)."""

    motion_blur: float = 0.0  # exposure as a fraction of the frame period (0 = instant)
    interlace: bool = False  # odd rows from half a frame period later
    instrument: bool = False  # a metal instrument sweeps across part of the view
    smoke: float = 0.0  # peak haze opacity (0..1)
    specular: int = 0  # number of specular highlights
    dye: float = 0.0  # peak strength of a blue dye spreading over the view (0..1)
    noise_std: float = 1.5  # sensor noise, grey levels
    flicker: float = 0.0  # peak-to-peak relative illumination change between frames
    washout: tuple[float, float] = (0.0, 0.0)  # fraction of the clip (start, end) the view is washed out


def washout_level(t_s: float, duration_s: float, span: tuple[float, float]) -> float:
    """0 = clear view, 1 = fully washed out."""
    a0, a1 = span[0] * duration_s, span[1] * duration_s
    if a1 <= a0:
        return 0.0
    return min(1.0, max(0.0, min(t_s - (a0 - 0.08), (a1 + 0.08) - t_s) / 0.08))


def washout(img: np.ndarray, t_s: float, duration_s: float, span: tuple[float, float]) -> np.ndarray:
    """Lens contact or a water flush: the view turns into a bright, featureless red glow
    for the span, fading in and out over two frames."""
    level = washout_level(t_s, duration_s, span)
    if level <= 0:
        return img
    glow = cv2.GaussianBlur(img, (0, 0), 25) * 0.3 + np.array([120, 130, 235], np.float32) * 0.7
    return img * (1 - level) + glow * level


def instrument_polygon(t_s: float, duration_s: float, width: int, height: int,
                       target_xy: tuple[float, float], seed: int) -> np.ndarray:
    """The instrument's outline: a rod from outside the lower-right of the view whose tip
    sweeps in, passes over part of the target and withdraws."""
    rng = np.random.default_rng(seed + 7)
    side = rng.integers(0, 2)
    ex, ey = (width * 1.05, height * 1.05) if side == 0 else (-0.05 * width, height * 1.05)
    tx, ty = target_xy
    # Tip path: from the entry point to ~0.6 target radii short of the target and back.
    s = math.sin(math.pi * min(1.0, max(0.0, t_s / duration_s))) ** 0.7
    reach = 1.0
    px, py = ex + (tx - ex) * reach * s, ey + (ty - ey) * reach * s
    d = np.array([px - ex, py - ey])
    n = np.linalg.norm(d) + 1e-9
    nrm = np.array([-d[1], d[0]]) / n
    half = 0.035 * width
    pts = np.array([[ex, ey] + nrm * half, [px, py] + nrm * half,
                    [px + d[0] / n * half, py + d[1] / n * half],
                    [px, py] - nrm * half, [ex, ey] - nrm * half])
    return pts.astype(np.float32)


def draw_instrument(img: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """A grey metallic shaft with a bright longitudinal highlight, fully opaque."""
    h, w = img.shape[:2]
    mask = np.zeros((h, w), np.uint8)
    cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 255, cv2.LINE_AA)
    shaft = np.full_like(img, 95.0)
    line = np.zeros((h, w), np.uint8)
    mid0 = (poly[0] + poly[4]) / 2
    mid1 = (poly[1] + poly[3]) / 2
    cv2.line(line, tuple(np.round(mid0).astype(int)), tuple(np.round(mid1).astype(int)), 255,
             max(2, w // 160), cv2.LINE_AA)
    shaft += cv2.GaussianBlur(line, (0, 0), 3).astype(np.float32)[..., None] * 0.6
    a = (mask.astype(np.float32) / 255.0)[..., None]
    return img * (1 - a) + shaft * a


def smoke(img: np.ndarray, t_s: float, duration_s: float, peak: float, rng_seed: int) -> np.ndarray:
    """Haze that builds up and clears: a bright, low-frequency veil blended over the view."""
    h, w = img.shape[:2]
    rng = np.random.default_rng(rng_seed + 11)
    low = cv2.resize(rng.random((4, 5)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    level = peak * math.sin(math.pi * min(1.0, max(0.0, t_s / duration_s))) ** 2
    alpha = np.clip(level * (0.7 + 0.6 * low), 0, 0.95)[..., None]
    veil = np.array([200, 205, 210], np.float32)
    return img * (1 - alpha) + veil * alpha


def specular(img: np.ndarray, t_s: float, n: int, rng_seed: int) -> np.ndarray:
    """Saturated highlights that sit where the light meets wet tissue: they stay nearly
    fixed in the image (the light is at the lens) and jitter with the tissue's wetness."""
    h, w = img.shape[:2]
    rng = np.random.default_rng(rng_seed + 13)
    out = img.copy()
    for _ in range(n):
        cx, cy = rng.uniform(0.2 * w, 0.8 * w), rng.uniform(0.2 * h, 0.8 * h)
        ax, ay = rng.uniform(4, 14), rng.uniform(3, 9)
        ang = rng.uniform(0, 180)
        phase = rng.uniform(0, 6.3)
        jx, jy = 3 * math.sin(2.1 * t_s + phase), 3 * math.cos(1.7 * t_s + phase)
        x0, y0 = int(cx + jx) - 24, int(cy + jy) - 24
        blob = np.zeros((48, 48), np.uint8)
        cv2.ellipse(blob, (24, 24), (int(ax), int(ay)), ang, 0, 360, 255, -1, cv2.LINE_AA)
        b = cv2.GaussianBlur(blob, (0, 0), 2).astype(np.float32)[..., None] / 255.0
        patch = out[y0 : y0 + 48, x0 : x0 + 48]
        out[y0 : y0 + 48, x0 : x0 + 48] = patch * (1 - b) + 255.0 * b
    return out


def dye(img: np.ndarray, t_s: float, duration_s: float, peak: float, origin: tuple[float, float]) -> np.ndarray:
    """Indigo-carmine-like staining spreading from ``origin``: tissue turns blue-grey."""
    h, w = img.shape[:2]
    grow = min(1.0, max(0.0, t_s / (0.6 * duration_s)))
    radius = 40 + grow * 1.2 * max(w, h)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    d = np.hypot(xx - origin[0], yy - origin[1])
    a = (peak * np.clip((radius - d) / 120.0, 0, 1))[..., None]
    lum = img.mean(axis=2, keepdims=True)
    stained = lum * np.array([1.35, 0.8, 0.45], np.float32)  # BGR: blue up, red down
    return img * (1 - a) + stained * a


def interlace(even: np.ndarray, odd: np.ndarray) -> np.ndarray:
    """Rows 0, 2, 4... from ``even`` (first field), rows 1, 3, 5... from ``odd``."""
    out = even.copy()
    out[1::2] = odd[1::2]
    return out


def flicker_gain(frame_index: int, amount: float, seed: int) -> float:
    """Illumination gain of one frame: mains-like ripple plus random dips of the light."""
    if amount <= 0:
        return 1.0
    rng = np.random.default_rng(seed * 100003 + frame_index)
    ripple = 0.5 * amount * math.sin(frame_index * 2.4)
    dip = -amount if rng.random() < 0.08 else 0.0
    return 1.0 + ripple + dip
