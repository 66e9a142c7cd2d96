import cv2
import numpy as np
import pytest
from endolock.hil.scene import octagon_mask

from endolock.calibration import CameraCalibration, pinhole
from endolock.errors import CalibrationError, ConfigError
from endolock.vision.preprocess import Preprocessor, build_mask, diamond, disc


def test_structuring_elements_are_the_sources():
    d = diamond(15)
    assert d.shape == (15, 15)
    assert d[7].sum() == 15 and d[:, 7].sum() == 15  # full middle row and column
    assert d[0, 0] == 0 and d[0, 7] == 1 and d.sum() == 113  # L1 ball of radius 7
    c = disc(10)
    assert c.shape == (21, 21)
    assert c[10, 0] == 1 and c[0, 0] == 0


def _scope_frame(w=320, h=240):
    rng = np.random.default_rng(1)
    img = rng.integers(60, 200, (h, w, 3), dtype=np.uint8)
    img[octagon_mask(w, h) == 0] = 3
    return img


def test_mask_excludes_the_surround_and_a_band_inside_its_rim():
    img = _scope_frame()
    mask = build_mask(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    inside = octagon_mask(320, 240) > 0
    assert mask[120, 160] == 255
    assert not np.any(mask[~inside])  # nothing of the black surround
    # Closing the surround (disc r=10, then diamond r=7) moves a 45-degree rim ~5 px inwards
    # along its normal: on row 20 the rim is at x = 52 - 20 = 32.
    assert inside[20, 33] and inside[20, 37]
    assert mask[20, 33] == 0 and mask[20, 37] == 0
    assert mask[20, 45] == 255
    # The frame's own edge is not surround (as MATLAB/OpenCV morphology pads): kept.
    assert mask[120, 0] == 255


def test_mask_is_built_once_from_the_first_frame():
    pre = Preprocessor(equalize="none")
    pre.full(_scope_frame())
    first = pre.mask.copy()
    pre.full(np.zeros((240, 320, 3), np.uint8))  # an all-dark frame later changes nothing
    assert np.array_equal(pre.mask, first)
    with pytest.raises(ConfigError):
        pre.full(np.zeros((100, 100, 3), np.uint8))


def test_equalisation_choices():
    img = np.random.default_rng(0).integers(100, 130, (240, 320), dtype=np.uint8)
    flat = Preprocessor(equalize="none", use_mask=False).full(img)
    hist = Preprocessor(equalize="hist", use_mask=False).full(img)
    clahe = Preprocessor(equalize="clahe", use_mask=False).full(img)
    assert np.array_equal(flat, img)
    assert hist.max() - hist.min() > 200 > img.max() - img.min()
    assert clahe.std() > img.std()
    with pytest.raises(ConfigError):
        Preprocessor(equalize="gamma")


def _distorted_calibration(model):
    if model == "fisheye":
        K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
        return CameraCalibration(K, np.array([[0.1, -0.05, 0.01, 0.0]]), 320, 240, "fisheye")
    return pinhole(320, 240, 300.0, distortion=(-0.35, 0.12, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("model", ["pinhole", "fisheye"])
def test_undistortion_maps_are_built_once_and_windows_match_the_full_frame(model):
    img = _scope_frame()
    pre = Preprocessor(equalize="none", calibration=_distorted_calibration(model), use_mask=False)
    full = pre.full(img)
    maps = pre._maps
    assert not np.array_equal(full, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))  # it did move pixels
    win, _, box = pre.roi(img, 100, 80, 180, 150)
    assert pre._maps is maps  # not rebuilt
    assert box == (100, 80, 180, 150)
    assert np.abs(win.astype(int) - full[80:150, 100:180].astype(int)).max() <= 1


def test_calibration_of_another_size_is_refused():
    pre = Preprocessor(calibration=pinhole(640, 480, 500.0))
    with pytest.raises(CalibrationError, match="640x480"):
        pre.full(np.zeros((240, 320, 3), np.uint8))
