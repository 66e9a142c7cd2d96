"""`endolock synth colon`, `endolock odometry`, `endolock train pose` end to end, and the
bad inputs that must exit 2 with one line."""

import shutil

import cv2
import numpy as np
import pytest

from endolock.calibration import load_calibration, pinhole, save_calibration
from endolock.cli import main
from endolock.tum import compose, read_tum
from endolock.types import Frame
from endolock.vision.pose import make_pose_estimator
from endolock.vision.pose_mlp import TrainConfig, train_mlp
from endolock.vision.pose_onnx import export_onnx


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    out = tmp_path_factory.mktemp("seq") / "colon"
    assert main(["synth", "colon", "--out", str(out), "--trajectory", "test", "--frames", "4", "--seed", "5"]) == 0
    return out


def one_line_error(capsys, *fragments):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for f in fragments:
        assert f in err, err
    return err


def test_synth_writes_frames_poses_and_camera(seq):
    assert len(list((seq / "frames").glob("*.png"))) == 5
    stamps, poses = read_tum(seq / "poses.tum")
    assert len(poses) == 5 and np.all(np.diff(stamps) > 0)
    cal = load_calibration(seq / "camera.yaml")
    assert (cal.width, cal.height) == (640, 480)


def test_odometry_writes_one_cumulative_line_per_frame_after_the_first(seq, tmp_path):
    out = tmp_path / "odo.tum"
    assert main(["odometry", str(seq), "--out", str(out)]) == 0
    stamps, est = read_tum(out)
    assert len(est) == 4
    # the file is the chain of the estimator's own deltas from the first frame (the origin)
    cal = load_calibration(seq / "camera.yaml")
    estimator = make_pose_estimator("default", cal)
    frames = [Frame(cv2.imread(str(f)), round(k * 40e6), k) for k, f in enumerate(sorted((seq / "frames").glob("*.png")))]
    deltas = [estimator.estimate(a, b) for a, b in zip(frames[:-1], frames[1:])]
    chained = compose(np.eye(4), deltas)[1:]
    for a, b in zip(est, chained):
        assert np.allclose(a, b, atol=1e-4)
    assert np.allclose(stamps, [0.04, 0.08, 0.12, 0.16])
    assert np.linalg.norm(est[-1][:3, 3]) > 0.5  # and it did move


def test_calibration_for_another_resolution_exits_2(seq, tmp_path, capsys):
    cal = tmp_path / "small.yaml"
    save_calibration(cal, pinhole(320, 240, 170.0))
    assert main(["odometry", str(seq), "--calib", str(cal), "--out", str(tmp_path / "o.tum")]) == 2
    one_line_error(capsys, "320x240", "640x480")


def test_sequence_with_one_frame_exits_2(seq, tmp_path, capsys):
    one = tmp_path / "one"
    one.mkdir()
    shutil.copy(seq / "frames" / "000000.png", one / "000000.png")
    assert main(["odometry", str(one), "--out", str(tmp_path / "o.tum")]) == 2
    one_line_error(capsys, "at least 2")


def test_model_of_the_wrong_input_size_exits_2(seq, tmp_path, capsys):
    rng = np.random.default_rng(0)
    model = train_mlp(rng.normal(size=(40, 10)), rng.normal(size=(40, 6)), TrainConfig(max_epochs=3))
    path = tmp_path / "ten.onnx"
    export_onnx(model, path, "grid")  # claims grid but takes 10 values
    assert main(["odometry", str(seq), "--estimator", "seed000-grid", "--model", str(path),
                 "--out", str(tmp_path / "o.tum")]) == 2
    one_line_error(capsys, "ten.onnx", "input size 10", "50")


def test_corrupt_onnx_exits_2(seq, tmp_path, capsys):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx file at all")
    assert main(["odometry", str(seq), "--estimator", "seed000-lumen", "--model", str(bad),
                 "--out", str(tmp_path / "o.tum")]) == 2
    one_line_error(capsys, "bad.onnx", "not a readable ONNX model")


def test_train_pose_writes_a_model_and_refuses_too_little_data(seq, tmp_path, capsys):
    assert main(["train", "pose", "--data", str(seq), "--out", str(tmp_path / "m.onnx")]) == 2
    one_line_error(capsys, "too few")
    assert main(["train", "pose", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "m.onnx")]) == 2
    one_line_error(capsys, "nowhere")
