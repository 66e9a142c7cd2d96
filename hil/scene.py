"""A textured planar board with a polyp-like target, rendered through a pinhole camera
by one homography warp per frame (exact ground truth: the target's pixel is a projection).
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
from endolock.hil.motion import BoardPose

MM_PER_TEXEL = 0.1


def mucosa_texture(size_px: int, rng: np.random.Generator) -> np.ndarray:
    """Pinkish tissue: multi-scale noise plus dark vessel lines, BGR uint8."""
    acc = np.zeros((size_px, size_px), np.float32)
    for cell, weight in ((3, 0.35), (12, 0.35), (48, 0.2), (200, 0.1)):
        n = max(2, size_px // cell)
        coarse = rng.standard_normal((n, n)).astype(np.float32)
        acc += weight * cv2.resize(coarse, (size_px, size_px), interpolation=cv2.INTER_CUBIC)
    acc = (acc - acc.mean()) / (acc.std() + 1e-6)
    base = np.array([110, 120, 190], np.float32)  # BGR
    tex = base[None, None, :] + 28.0 * acc[..., None] * np.array([0.8, 0.9, 1.0], np.float32)
    vessels = np.zeros((size_px, size_px), np.uint8)
    for _ in range(size_px // 40):
        pts = np.cumsum(rng.normal(0, 25, (12, 2)), axis=0) + rng.uniform(0, size_px, 2)
        cv2.polylines(vessels, [pts.astype(np.int32)], False, 255, int(rng.integers(2, 6)), cv2.LINE_AA)
    vessels = cv2.GaussianBlur(vessels, (0, 0), 1.5).astype(np.float32) / 255.0
    tex *= (1.0 - 0.45 * vessels[..., None] * np.array([0.6, 0.8, 0.3], np.float32))
    return np.clip(tex, 0, 255).astype(np.uint8)


def _patch(tex: np.ndarray, centre_px: tuple[float, float], reach_px: float):
    """The square of texels within ``reach_px`` of a centre, clipped to the texture:
    (half side, (x0, x1, y0, y1), xx, yy) with the texel coordinate grids."""
    h, w = tex.shape[:2]
    cx, cy = centre_px
    r = int(math.ceil(reach_px))
    x0, x1 = max(0, int(cx) - r), min(w, int(cx) + r + 1)
    y0, y1 = max(0, int(cy) - r), min(h, int(cy) + r + 1)
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    return r, (x0, x1, y0, y1), xx, yy


def draw_polyp(tex: np.ndarray, centre_px: tuple[float, float], radius_px: float, rng: np.random.Generator) -> None:
    """A raised, redder, textured dome with a darker rim: distinct from the background."""
    cx, cy = centre_px
    r, (x0, x1, y0, y1), xx, yy = _patch(tex, centre_px, radius_px * 1.3)
    d = np.hypot(xx - cx, yy - cy) / radius_px
    inside = np.clip(1.2 - d, 0, 1)
    inside = np.minimum(inside * 5, 1.0)  # soft edge over a fifth of the radius
    dome = np.clip(1 - d**2, 0, 1)
    speckle = cv2.resize(rng.standard_normal((max(2, r // 2), max(2, r // 2))).astype(np.float32),
                         (x1 - x0, y1 - y0), interpolation=cv2.INTER_CUBIC)
    colour = np.array([70, 80, 215], np.float32)[None, None, :] * (0.75 + 0.35 * dome[..., None])
    colour += 22 * speckle[..., None]
    rim = np.exp(-((d - 1.0) ** 2) / 0.01)[..., None] * np.array([-40, -40, -60], np.float32)
    patch = tex[y0:y1, x0:x1].astype(np.float32)
    blended = patch * (1 - inside[..., None]) + (colour * inside[..., None]) + rim
    tex[y0:y1, x0:x1] = np.clip(blended, 0, 255).astype(np.uint8)


TEXTURES = ("mucosa", "vascular", "folds", "pale")
TARGETS = ("polyp", "flat")


def make_texture(kind: str, size_px: int, rng: np.random.Generator) -> np.ndarray:
    """One of several tissue looks (BGR uint8), chosen by name."""
    if kind not in TEXTURES:
        raise ValueError(f"texture {kind!r}: expected one of {', '.join(TEXTURES)}")
    tex = mucosa_texture(size_px, rng)
    if kind == "vascular":  # denser, thinner, darker vessels
        vessels = np.zeros((size_px, size_px), np.uint8)
        for _ in range(size_px // 15):
            pts = np.cumsum(rng.normal(0, 18, (16, 2)), axis=0) + rng.uniform(0, size_px, 2)
            cv2.polylines(vessels, [pts.astype(np.int32)], False, 255, int(rng.integers(1, 3)), cv2.LINE_AA)
        v = cv2.GaussianBlur(vessels, (0, 0), 0.8).astype(np.float32)[..., None] / 255.0
        tex = np.clip(tex * (1.0 - 0.5 * v * np.array([0.5, 0.7, 0.2], np.float32)), 0, 255).astype(np.uint8)
    elif kind == "folds":  # haustral folds: broad bright ridges with dark grooves
        yy, xx = np.mgrid[0:size_px, 0:size_px].astype(np.float32)
        ang = rng.uniform(0, np.pi)
        u = xx * np.cos(ang) + yy * np.sin(ang)
        period = rng.uniform(90, 160)
        shade = 0.75 + 0.25 * np.sin(2 * np.pi * u / period + 0.3 * np.sin(yy / 70.0))
        tex = np.clip(tex.astype(np.float32) * shade[..., None], 0, 255).astype(np.uint8)
    elif kind == "pale":  # low contrast, smoother mucosa
        f = cv2.GaussianBlur(tex, (0, 0), 1.2).astype(np.float32)
        m = f.mean(axis=(0, 1), keepdims=True)
        tex = np.clip(m + 0.6 * (f - m) + 15, 0, 255).astype(np.uint8)
    return tex


def draw_flat_lesion(tex: np.ndarray, centre_px: tuple[float, float], radius_px: float,
                     rng: np.random.Generator) -> None:
    """A flat, irregularly bounded, paler and granular patch (a flat adenoma look)."""
    cx, cy = centre_px
    r, (x0, x1, y0, y1), xx, yy = _patch(tex, centre_px, radius_px * 1.4)
    ang = np.arctan2(yy - cy, xx - cx)
    wobble = 1.0 + sum(rng.uniform(0.04, 0.1) * np.cos(k * ang + rng.uniform(0, 6.3)) for k in (2, 3, 5))
    d = np.hypot(xx - cx, yy - cy) / (radius_px * wobble)
    inside = np.clip((1.05 - d) * 8, 0, 1)[..., None]
    grain = cv2.resize(rng.standard_normal((max(2, r // 3), max(2, r // 3))).astype(np.float32),
                       (x1 - x0, y1 - y0), interpolation=cv2.INTER_CUBIC)[..., None]
    colour = np.array([140, 150, 205], np.float32)[None, None, :] + 30 * grain
    patch = tex[y0:y1, x0:x1].astype(np.float32)
    tex[y0:y1, x0:x1] = np.clip(patch * (1 - 0.8 * inside) + 0.8 * inside * colour, 0, 255).astype(np.uint8)


@functools.lru_cache(maxsize=4)
def _texture_and_state(kind: str, size_px: int, seed: int) -> tuple[np.ndarray, dict]:
    rng = np.random.default_rng(seed)
    tex = make_texture(kind, size_px, rng)
    tex.setflags(write=False)
    return tex, rng.bit_generator.state


def _cached_texture(kind: str, size_px: int, seed: int) -> tuple[np.ndarray, np.random.Generator]:
    """The board texture for (kind, size, seed) and the generator as it stood after making it.

    Making a texture costs ~0.9 s and every scene of the same seed makes the same one, so it is
    made once; a copy is handed out (the target is drawn into it) with the generator restored,
    so the result is exactly what an uncached build would give."""
    tex, state = _texture_and_state(kind, size_px, seed)
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    return tex.copy(), rng


class BoardScene:
    """The board lies in the plane z = distance_mm of the world (= straight-tip camera)
    frame, its centre on the optical axis when the board is at rest."""

    def __init__(
        self,
        distance_mm: float,
        target_mm: tuple[float, float],
        target_radius_mm: float,
        seed: int = 0,
        size_mm: float = 200.0,
        texture: str = "mucosa",
        target: str = "polyp",
    ) -> None:
        self.distance_mm = distance_mm
        self.target_mm = target_mm
        self.target_radius_mm = target_radius_mm
        self.size_px = int(size_mm / MM_PER_TEXEL)
        self.texture, rng = _cached_texture(texture, self.size_px, seed)
        c = self.size_px / 2
        if target not in TARGETS:
            raise ValueError(f"target {target!r}: expected one of {', '.join(TARGETS)}")
        draw = draw_polyp if target == "polyp" else draw_flat_lesion
        draw(self.texture, (c + target_mm[0] / MM_PER_TEXEL, c + target_mm[1] / MM_PER_TEXEL),
             target_radius_mm / MM_PER_TEXEL, rng)
        s = MM_PER_TEXEL
        self._texel_to_board = np.array([[s, 0, -c * s], [0, s, -c * s], [0, 0, 1]], np.float64)

    def board_to_world(self, pose: BoardPose) -> np.ndarray:
        """3×3 matrix taking board (X, Y, 1) in mm to world points."""
        ca, sa = math.cos(pose.angle_rad), math.sin(pose.angle_rad)
        tx, ty = self.target_mm
        rot_t = np.array([ca * tx - sa * ty, sa * tx + ca * ty, 0.0])
        t = np.array([tx + pose.offset_mm[0], ty + pose.offset_mm[1], self.distance_mm + pose.dz_mm]) - rot_t
        return np.array([[ca, -sa, t[0]], [sa, ca, t[1]], [0, 0, t[2]]])

    def target_world(self, pose: BoardPose) -> np.ndarray:
        return self.board_to_world(pose) @ np.array([*self.target_mm, 1.0])

    def homography(self, K: np.ndarray, R_wc: np.ndarray, c_mm: np.ndarray, pose: BoardPose) -> np.ndarray:
        """Texel → image pixel."""
        M = self.board_to_world(pose)
        M = M - np.outer(c_mm, [0, 0, 1])  # subtract the camera centre from the affine column
        return K @ R_wc.T @ M @ self._texel_to_board

    def render(self, K: np.ndarray, R_wc: np.ndarray, c_mm: np.ndarray, pose: BoardPose,
               size: tuple[int, int]) -> np.ndarray:
        H = self.homography(K, R_wc, c_mm, pose)
        return cv2.warpPerspective(self.texture, H, size, flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=(20, 20, 30))


def project(K: np.ndarray, R_wc: np.ndarray, c_mm: np.ndarray, p_world: np.ndarray) -> tuple[float, float]:
    p = K @ (R_wc.T @ (p_world - c_mm))
    return float(p[0] / p[2]), float(p[1] / p[2])


def octagon_mask(width: int, height: int) -> np.ndarray:
    """The effective image area of a clinical scope: an octagon with cut corners."""
    cut = int(0.22 * min(width, height))
    pts = np.array([[cut, 0], [width - cut, 0], [width, cut], [width, height - cut],
                    [width - cut, height], [cut, height], [0, height - cut], [0, cut]], np.int32)
    mask = np.zeros((height, width), np.uint8)
    cv2.fillPoly(mask, [pts], 255)
    return mask


def vignette(width: int, height: int, strength: float = 0.35) -> np.ndarray:
    """Light fall-off away from the centre (the light sits at the lens)."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((xx - width / 2) ** 2 + (yy - height / 2) ** 2) / (0.25 * (width**2 + height**2))
    return (1.0 - strength * r2).astype(np.float32)
