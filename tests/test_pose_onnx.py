import numpy as np
import pytest

from endolock.errors import ModelError
from endolock.vision.pose_mlp import TrainConfig, split_indices, train_mlp
from endolock.vision.pose_onnx import OnnxPoseModel, export_onnx


@pytest.fixture(scope="module")
def tiny():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 10))
    T = np.stack([np.tanh(X[:, 0]) + 0.5 * X[:, 1], 0.3 * X[:, 2] * X[:, 3], X[:, 4],
                  0.01 * X[:, 5], -0.02 * X[:, 6], 0.01 * np.sin(X[:, 7])], axis=1)
    return X, T, train_mlp(X, T, TrainConfig(max_epochs=40))


def test_hidden_layer_is_2n_plus_1_and_training_fits(tiny):
    X, T, model = tiny
    assert model.W1.shape == (21, 10) and model.W2.shape == (6, 21)
    base = np.sqrt(np.mean((T - T.mean(0)) ** 2, axis=0))
    assert np.all(np.asarray(model.history["test_rmse"]) < 0.5 * base)  # beats predicting the mean


def test_split_is_85_10_5_and_disjoint():
    tr, va, te = split_indices(1000, (0.85, 0.10, 0.05), seed=1)
    assert (len(tr), len(va), len(te)) == (850, 100, 50)
    assert len(set(tr) | set(va) | set(te)) == 1000


def test_early_stop_after_six_rising_validation_epochs():
    rng = np.random.default_rng(3)
    X, T = rng.normal(size=(60, 8)), rng.normal(size=(60, 6))  # pure noise: validation rises soon
    m = train_mlp(X, T, TrainConfig(max_epochs=200))
    h = m.history
    assert h["epochs"] < 200
    assert h["epochs"] - h["best_epoch"] == 6
    assert min(h["val_mse"]) == h["val_mse"][h["best_epoch"] - 1]


def test_onnx_round_trip_matches_numpy(tiny, tmp_path):
    X, _, model = tiny
    path = tmp_path / "m.onnx"
    export_onnx(model, path, "lumen")
    ort_model = OnnxPoseModel(path, "lumen", 10)
    assert ort_model.descriptor == "lumen"
    for x in X[:20]:
        assert np.allclose(ort_model.predict(x), model.predict(x)[0], atol=1e-4)
    opts = ort_model.session.get_session_options()
    assert opts.intra_op_num_threads == 1
    assert opts.get_session_config_entry("session.intra_op.allow_spinning") == "0"


def test_bad_model_files_raise_one_line_model_errors(tiny, tmp_path):
    _, _, model = tiny
    path = tmp_path / "m.onnx"
    export_onnx(model, path, "lumen")
    with pytest.raises(ModelError, match="input size 10 does not match"):
        OnnxPoseModel(path, None, 50)
    with pytest.raises(ModelError, match="trained on the lumen descriptor"):
        OnnxPoseModel(path, "grid", 50)
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x08\x01garbage that is not a protobuf model")
    with pytest.raises(ModelError, match="not a readable ONNX model") as exc:
        OnnxPoseModel(bad)
    assert "\n" not in str(exc.value)
    with pytest.raises(ModelError, match="no such model file"):
        OnnxPoseModel(tmp_path / "missing.onnx")
