"""Source A's learned estimator: one hidden layer of 2n+1 tanh nodes, trained by
Levenberg-Marquardt on descriptor → (x, y, z mm, rotation vector rad), with the source's
85 / 10 / 5 % split and early stop after 6 epochs of rising validation error.

Inputs and outputs are standardised for training; the scalings are folded into the weights
at the end, so the model is plain ``y = W2 tanh(W1 x + b1) + b2`` (what the ONNX file holds).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import cho_factor, cho_solve


@dataclass
class MLP:
    W1: np.ndarray  # h×n
    b1: np.ndarray  # h
    W2: np.ndarray  # m×h
    b2: np.ndarray  # m
    history: dict = field(default_factory=dict)

    @property
    def n_inputs(self) -> int:
        return self.W1.shape[1]

    def predict(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, np.float64))
        return np.tanh(X @ self.W1.T + self.b1) @ self.W2.T + self.b2


@dataclass(frozen=True)
class TrainConfig:
    hidden: int | None = None  # None = 2n+1, as the source
    max_epochs: int = 200
    max_fail: int = 6  # epochs of rising validation error before stopping
    mu: float = 1e-3
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    split: tuple[float, float, float] = (0.85, 0.10, 0.05)
    seed: int = 0


def split_indices(n: int, split, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    idx = np.random.default_rng(seed).permutation(n)
    n_tr = int(round(split[0] * n))
    n_va = int(round(split[1] * n))
    return idx[:n_tr], idx[n_tr:n_tr + n_va], idx[n_tr + n_va:]


def _unpack(theta, n, h, m):
    a, b, c = h * n, h * n + h, h * n + h + m * h
    return theta[:a].reshape(h, n), theta[a:b], theta[b:c].reshape(m, h), theta[c:c + m]


def _forward_jacobian(theta, X, n, h, m, need_jac=True):
    W1, b1, W2, b2 = _unpack(theta, n, h, m)
    H = np.tanh(X @ W1.T + b1)  # N×h
    Y = H @ W2.T + b2  # N×m
    if not need_jac:
        return Y, None
    N = len(X)
    dH = 1 - H * H  # N×h
    # rows ordered (sample, output); columns (W1, b1, W2, b2)
    # float32 for big nets: JᵀJ dominates an epoch and runs 3× faster; the solve stays float64
    J = np.zeros((N, m, theta.size), np.float32 if theta.size > 2000 else np.float64)
    G = dH[:, None, :] * W2[None, :, :]  # N×m×h: dY_k/d(pre-activation j)
    J[:, :, : h * n] = (G[:, :, :, None] * X[:, None, None, :]).reshape(N, m, h * n)
    J[:, :, h * n: h * n + h] = G
    o = h * n + h
    for k in range(m):
        J[:, k, o + k * h: o + (k + 1) * h] = H
    J[:, np.arange(m), o + m * h + np.arange(m)] = 1.0
    return Y, J.reshape(N * m, theta.size)


def train_mlp(X: np.ndarray, T: np.ndarray, cfg: TrainConfig = TrainConfig(), log=None) -> MLP:
    """Levenberg-Marquardt (the Marquardt damping of trainlm: μ·I, ×10 on a failed step,
    ×0.1 on a good one) on the sum of squared standardised errors."""
    X = np.asarray(X, np.float64)
    T = np.asarray(T, np.float64)
    n, m = X.shape[1], T.shape[1]
    h = cfg.hidden or 2 * n + 1
    tr, va, te = split_indices(len(X), cfg.split, cfg.seed)
    if len(tr) < 2 or len(va) < 1:
        raise ValueError(f"{len(X)} samples: too few to split 85/10/5")
    xm, xs = X[tr].mean(0), X[tr].std(0) + 1e-9
    tm, ts = T[tr].mean(0), T[tr].std(0) + 1e-12
    Xn, Tn = (X - xm) / xs, (T - tm) / ts
    rng = np.random.default_rng(cfg.seed)
    # Nguyen-Widrow-like start: small weights, tanh in its linear range
    theta = np.concatenate([rng.normal(0, 1 / np.sqrt(n), h * n), rng.uniform(-0.5, 0.5, h),
                            rng.normal(0, 1 / np.sqrt(h), m * h), np.zeros(m)])

    def sse(th, idx):
        Y, _ = _forward_jacobian(th, Xn[idx], n, h, m, need_jac=False)
        return float(np.sum((Y - Tn[idx]) ** 2))

    mu = cfg.mu
    best = (sse(theta, va), theta.copy(), 0)
    fails = 0
    hist = {"train_mse": [], "val_mse": []}
    for epoch in range(1, cfg.max_epochs + 1):
        Y, J = _forward_jacobian(theta, Xn[tr], n, h, m)
        e = (Y - Tn[tr]).ravel()
        cost = float(e @ e)
        JtJ = (J.T @ J).astype(np.float64)
        g = J.T.astype(np.float64) @ e
        diag = np.arange(theta.size)
        while mu <= cfg.mu_max:
            A = JtJ.copy()
            A[diag, diag] += mu
            try:
                step = cho_solve(cho_factor(A, check_finite=False), -g, check_finite=False)
            except np.linalg.LinAlgError:
                mu *= cfg.mu_inc
                continue
            new = theta + step
            if sse(new, tr) < cost:
                theta = new
                mu *= cfg.mu_dec
                break
            mu *= cfg.mu_inc
        else:
            break
        v = sse(theta, va)
        hist["train_mse"].append(sse(theta, tr) / (len(tr) * m))
        hist["val_mse"].append(v / (len(va) * m))
        if log:
            log(f"epoch {epoch}: train {hist['train_mse'][-1]:.4f} val {hist['val_mse'][-1]:.4f}")
        if v < best[0]:
            best, fails = (v, theta.copy(), epoch), 0
        else:
            fails += 1
            if fails >= cfg.max_fail:
                break
    theta = best[1]
    W1, b1, W2, b2 = (a.copy() for a in _unpack(theta, n, h, m))
    # fold the standardisation into the weights
    W1f = W1 / xs
    b1f = b1 - W1f @ xm
    W2f = ts[:, None] * W2
    b2f = ts * b2 + tm
    model = MLP(W1f, b1f, W2f, b2f)
    Yte = model.predict(X[te]) if len(te) else np.zeros((0, m))
    hist.update(best_epoch=best[2], epochs=len(hist["val_mse"]), n_train=len(tr), n_val=len(va),
                n_test=len(te), test_rmse=np.sqrt(np.mean((Yte - T[te]) ** 2, axis=0)).tolist() if len(te) else [])
    model.history = hist
    return model
