"""Calibration files: the OpenCV FileStorage layout round-trips; bad files are one line."""

import numpy as np
import pytest

from endolock.calibration import load_calibration, pinhole, save_calibration
from endolock.cli import main
from endolock.errors import CalibrationError


def test_round_trip_keeps_every_field(tmp_path):
    cal = pinhole(768, 576, 410.7, (-0.4739, 0.1440, 0.0049, 0.0015, 0.0))  # source C's colonoscope
    save_calibration(tmp_path / "c.yaml", cal)
    back = load_calibration(tmp_path / "c.yaml")
    assert (back.width, back.height, back.model) == (768, 576, "pinhole")
    assert np.allclose(back.camera_matrix, cal.camera_matrix)
    assert np.allclose(back.distortion, cal.distortion)
    m1, _, new_k = back.undistort_maps()
    assert m1.shape[:2] == (576, 768) and new_k.shape == (3, 3)


@pytest.mark.parametrize("text, fragment", [
    ("x", "not an OpenCV FileStorage"),
    ("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n", "camera_matrix: expected a 3x3 matrix"),
])
def test_bad_files_are_one_line_errors(tmp_path, text, fragment):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(CalibrationError, match=fragment):
        load_calibration(path)
    with pytest.raises(CalibrationError, match="no such calibration file"):
        load_calibration(tmp_path / "missing.yaml")


def test_corrupt_calibration_through_the_cli_is_exit_2(tmp_path, capsys):
    import cv2

    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(3):
        cv2.imwrite(str(frames / f"{i}.png"), np.zeros((48, 64, 3), np.uint8))
    bad = tmp_path / "bad.yaml"
    bad.write_text("x")
    assert main(["odometry", str(frames), "--calib", str(bad), "--out", str(tmp_path / "o.tum")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not an OpenCV FileStorage" in err
