"""`endolock track`: the CSV contract, the overlay, and one-line errors for bad input."""

import csv
import json

import cv2
import numpy as np
import pytest

from endolock.calibration import pinhole, save_calibration
from endolock.cli import main


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    out = tmp_path_factory.mktemp("seq")
    assert main(["synth", "target", "--out", str(out), "--profile", "circle", "--seed", "1", "--frames", "12"]) == 0
    meta = json.loads((out / "sequence.json").read_text())
    return out, meta["target_arg"]


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


def test_csv_layout_one_row_per_frame(seq, tmp_path, capsys):
    out, target = seq
    csv_path = tmp_path / "track.csv"
    assert main(["track", str(out / "frames"), "--target", target, "--out", str(csv_path)]) == 0
    rows = _rows(csv_path)
    assert rows[0] == ["frame", "t_s", "x_px", "y_px", "radius_px", "status"]
    assert len(rows) == 13
    assert [int(r[0]) for r in rows[1:]] == list(range(12))
    assert float(rows[2][1]) == pytest.approx(0.04)
    assert {r[5] for r in rows[1:]} <= {"tracking", "rejected", "lost"}
    truth = _rows(out / "groundtruth.csv")
    for r, g in zip(rows[1:], truth[1:]):
        assert abs(float(r[2]) - float(g[2])) < 1.5 and abs(float(r[3]) - float(g[3])) < 1.5
    assert "12 frames" in capsys.readouterr().err


@pytest.mark.parametrize("tracker", ["seed002", "mil"])
def test_other_trackers_and_overlay(seq, tmp_path, tracker):
    out, target = seq
    video = tmp_path / "overlay.avi"
    assert main(["track", str(out / "frames"), "--target", target, "--tracker", tracker,
                 "--out", str(tmp_path / "t.csv"), "--overlay", str(video)]) == 0
    assert len(_rows(tmp_path / "t.csv")) == 13
    cap = cv2.VideoCapture(str(video))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 12


def test_stdout_when_no_out_and_calibration_accepted(seq, tmp_path, capsys):
    out, target = seq
    assert main(["track", str(out / "frames"), "--target", target, "--calib", str(out / "camera.yaml"),
                 "--frames", "4"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == "frame,t_s,x_px,y_px,radius_px,status" and len(lines) == 5


def _error(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1, err
    return err


def test_bad_input_exits_2_with_one_line(seq, tmp_path, capsys):
    out, target = seq
    frames = str(out / "frames")
    assert "no such file" in _error(capsys, ["track", str(tmp_path / "nope.avi"), "--target", "1,1,1"])
    bad_video = tmp_path / "garbage.avi"
    bad_video.write_bytes(b"not a video at all")
    assert "garbage.avi" in _error(capsys, ["track", str(bad_video), "--target", "1,1,1"])
    assert "outside" in _error(capsys, ["track", frames, "--target", "700,100,10"])
    assert "outside" in _error(capsys, ["track", frames, "--target=-1,100,10"])
    assert "radius" in _error(capsys, ["track", frames, "--target", "100,100,0"])
    assert "radius" in _error(capsys, ["track", frames, "--target=100,100,-3"])
    assert "X,Y,R" in _error(capsys, ["track", frames, "--target", "100,100"])
    assert "inside the frame" in _error(capsys, ["track", frames, "--target", "5,5,30", "--tracker", "template"])
    wrong_size = tmp_path / "cal.yaml"
    save_calibration(wrong_size, pinhole(768, 576, 600.0))
    assert "768x576" in _error(capsys, ["track", frames, "--target", target, "--calib", str(wrong_size)])
    layout = tmp_path / "layout.yaml"
    fs = cv2.FileStorage(str(layout), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.eye(2))
    fs.release()
    assert "camera_matrix" in _error(capsys, ["track", frames, "--target", target, "--calib", str(layout)])
    assert "no such calibration" in _error(capsys, ["track", frames, "--target", target, "--calib",
                                                      str(tmp_path / "missing.yaml")])
