"""Lumen segmentation as source A does it: histogram-equalise the effective pixels, keep
the darkest ones (the lumen is the region the light at the lens barely reaches), take the
largest dark blob; centroid (xc, yc), radius = edge-pixel count / 2π (a disc's perimeter is
2πr)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from endolock.vision.flow import effective_mask, to_gray


@dataclass(frozen=True, slots=True)
class Lumen:
    x_px: float
    y_px: float
    radius_px: float
    found: bool


def equalise(gray: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """Histogram equalisation over the masked pixels only (the black border would
    otherwise take most of the dark end of the histogram)."""
    if mask is None:
        return cv2.equalizeHist(gray)
    hist = cv2.calcHist([gray], [0], mask, [256], [0, 256]).ravel()
    cdf = np.cumsum(hist)
    if cdf[-1] <= 0:
        return gray.copy()
    lo = cdf[cdf > 0][0]  # as cv2.equalizeHist: the darkest present level maps to 0
    lut = np.clip(np.round(255.0 * (cdf - lo) / max(cdf[-1] - lo, 1.0)), 0, 255).astype(np.uint8)
    return lut[gray]


def find_lumen(image: np.ndarray, mask: np.ndarray | None = None, threshold: int = 16,
               equalise_first: bool = True, min_area_px: int = 30) -> Lumen:
    """``threshold`` is on the equalised image: 16/255 keeps about the darkest 6 %."""
    gray = to_gray(image)
    if mask is None:
        mask = effective_mask(gray, erode_px=0)
    eq = equalise(gray, mask) if equalise_first else gray
    dark = ((eq <= threshold) & (mask > 0)).astype(np.uint8)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(dark, connectivity=8)
    h, w = gray.shape
    if n <= 1:
        return Lumen(w / 2, h / 2, 0.0, False)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[best, cv2.CC_STAT_AREA] < min_area_px:
        return Lumen(w / 2, h / 2, 0.0, False)
    blob = (labels == best).astype(np.uint8)
    blob = cv2.morphologyEx(blob, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))  # fill speckle holes
    edge = blob - cv2.erode(blob, np.ones((3, 3), np.uint8))
    xc, yc = centroids[best]
    return Lumen(float(xc), float(yc), float(edge.sum()) / (2 * math.pi), True)
