"""Pre-processing shared by every estimator: grayscale, contrast equalisation, the octagon
mask of the scope's effective image area, and undistortion.

The mask is built exactly as source C builds it and cached: the first frame is thresholded
(the black surround of the octagonal image is what lies below ``mask_threshold``), that dark
surround is dilated with a disc of radius 10 px and then eroded with a 15×15 diamond
(MATLAB ``strel('disk', 10)`` / ``strel('diamond', 7)``): a closing that fills gaps in the
surround and moves its edge 3 px inwards, so corners on the rim of the image are not taken
as features. The mask is the complement of that surround.

Undistortion maps are built once from a calibration file (pinhole or fisheye) and applied
either to the whole frame or to a window of it (``roi``): a window of the undistorted image
is a ``cv2.remap`` with the maps sliced to that window, so a tracker that only looks around
its target pays only for the pixels it looks at.
"""

from __future__ import annotations

import cv2
import numpy as np

from endolock.calibration import CameraCalibration
from endolock.errors import ConfigError

EQUALIZE = ("none", "hist", "clahe")
DILATE_DISC_RADIUS_PX = 10
ERODE_DIAMOND_SIZE_PX = 15


def disc(radius: int) -> np.ndarray:
    """A filled disc structuring element of the given radius (2r+1 square)."""
    yy, xx = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    return ((xx * xx + yy * yy) <= radius * radius).astype(np.uint8)


def diamond(size: int) -> np.ndarray:
    """A filled diamond (L1 ball) structuring element, ``size`` × ``size`` (size odd)."""
    r = size // 2
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return ((np.abs(xx) + np.abs(yy)) <= r).astype(np.uint8)


def to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return image
    if image.shape[2] == 1:
        return image[..., 0]
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def build_mask(gray: np.ndarray, threshold: int = 20) -> np.ndarray:
    """The source's octagon mask from one grayscale frame: 255 = effective image area."""
    surround = (gray < threshold).astype(np.uint8)
    surround = cv2.dilate(surround, disc(DILATE_DISC_RADIUS_PX))
    surround = cv2.erode(surround, diamond(ERODE_DIAMOND_SIZE_PX))
    return np.where(surround > 0, 0, 255).astype(np.uint8)


class Preprocessor:
    """Grayscale → equalise → mask → undistort, with the mask and the maps built once.

    ``full(image)`` returns the whole pre-processed frame; ``roi(image, x0, y0, x1, y1)``
    returns the same steps for a window in undistorted coordinates (clipped to the frame)
    plus the window actually used. ``mask`` is in undistorted coordinates.
    """

    def __init__(self, equalize: str = "clahe", calibration: CameraCalibration | None = None,
                 use_mask: bool = True, mask_threshold: int = 20, clahe_clip: float = 2.0,
                 clahe_tiles: int = 8) -> None:
        if equalize not in EQUALIZE:
            raise ConfigError(f"equalize = {equalize!r}: expected one of {', '.join(EQUALIZE)}")
        self.equalize = equalize
        self.calibration = calibration
        self.use_mask = use_mask
        self.mask_threshold = mask_threshold
        self._clahe = cv2.createCLAHE(clipLimit=clahe_clip, tileGridSize=(clahe_tiles, clahe_tiles))
        self._clahe_roi = cv2.createCLAHE(clipLimit=clahe_clip, tileGridSize=(4, 4))
        self.mask: np.ndarray | None = None
        self._maps: tuple[np.ndarray, np.ndarray] | None = None
        self.new_camera_matrix: np.ndarray | None = None
        self.size: tuple[int, int] | None = None  # (width, height)

    # -- one-off ------------------------------------------------------------------------
    def _first(self, image: np.ndarray) -> None:
        h, w = image.shape[:2]
        self.size = (w, h)
        if self.calibration is not None:
            self.calibration.check_size(w, h)
            m1, m2, new_k = self.calibration.undistort_maps()
            self._maps = (m1, m2)
            self.new_camera_matrix = new_k
        if self.use_mask:
            mask = build_mask(to_gray(image), self.mask_threshold)
            if self._maps is not None:
                mask = cv2.remap(mask, *self._maps, cv2.INTER_NEAREST, borderValue=0)
            self.mask = mask
        else:
            self.mask = np.full((h, w), 255, np.uint8)

    def ensure(self, image: np.ndarray) -> None:
        if self.size is None:
            self._first(image)
        elif image.shape[1::-1] != self.size:
            w, h = self.size
            raise ConfigError(f"frame is {image.shape[1]}x{image.shape[0]} but the first frame was {w}x{h}")

    def _equalise(self, gray: np.ndarray, small: bool = False) -> np.ndarray:
        if self.equalize == "hist":
            return cv2.equalizeHist(gray)
        if self.equalize == "clahe":
            return (self._clahe_roi if small else self._clahe).apply(gray)
        return gray

    # -- per frame ----------------------------------------------------------------------
    def full(self, image: np.ndarray) -> np.ndarray:
        self.ensure(image)
        gray = self._equalise(to_gray(image))
        if self._maps is not None:
            gray = cv2.remap(gray, *self._maps, cv2.INTER_LINEAR)
        if self.use_mask:
            gray = cv2.bitwise_and(gray, self.mask)
        return gray

    def roi(self, image: np.ndarray, x0: int, y0: int, x1: int, y1: int,
            ) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int, int]]:
        """(gray window, mask window, (x0, y0, x1, y1) clipped). Equalisation acts on the
        window alone (the tracker keeps its window on the target, so tiles follow it)."""
        self.ensure(image)
        w, h = self.size
        x0, y0 = max(0, int(x0)), max(0, int(y0))
        x1, y1 = min(w, int(x1)), min(h, int(y1))
        if x1 - x0 < 8 or y1 - y0 < 8:
            return np.zeros((0, 0), np.uint8), np.zeros((0, 0), np.uint8), (x0, y0, x1, y1)
        if self._maps is not None:
            m1, m2 = self._maps
            src = cv2.remap(image, m1[y0:y1, x0:x1], m2[y0:y1, x0:x1], cv2.INTER_LINEAR)
            gray = to_gray(src)
        else:
            gray = to_gray(image[y0:y1, x0:x1])
        gray = self._equalise(np.ascontiguousarray(gray), small=True)
        return gray, self.mask[y0:y1, x0:x1], (x0, y0, x1, y1)
