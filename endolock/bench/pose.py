"""Bench section ``pose``: every frame-to-frame pose estimator on the same rendered frames.

Sequences (rendered in memory by ``endolock.hil.colon``, texture seed ``--seed`` + 2, so
not the tube the seed models were trained on): source A's random test set (Z ±5 mm, X/Y
±3 mm, rotations ±2° per step), a continuous insertion through bends, and an out-and-back
path whose chained estimate should end where it started (drift). The seed-000 baselines
use the packaged models (trained on ``synth colon --trajectory train --seed 0``, see
endolock/data/pose_model.md). Times are per ``estimate`` call on a stream (each frame is
prepared once), one thread.
"""

from __future__ import annotations

import math
import time

import numpy as np

SECTION = "pose"
HELP = "frame-to-frame pose change: default, geometric and the seed-000 MLPs"
METHODS = ("default", "geometric", "seed000-grid", "seed000-lumen")
DOF = ("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")


def _render(name: str, n: int, seed: int):
    from endolock.hil.colon import ColonRenderer, ColonTube, default_camera
    from endolock.hil.trajectories import make, relative
    from endolock.types import Frame

    traj = make(name, n, seed)
    cal = default_camera()
    renderer = ColonRenderer(ColonTube(traj.geometry, seed + 2), cal, seed=seed + 2)
    frames = [Frame(renderer.render(T), round(k * 40e6), k, name) for k, T in enumerate(traj.poses)]
    return frames, relative(traj.poses), cal


def _run(est, frames):
    """Deltas, wall times and this thread's CPU times per call (the CPU time is what the
    call costs on an idle core: it does not count waiting for a busy machine)."""
    out, times, cpu = [], [], []
    for k in range(1, len(frames)):
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        d = est.estimate(frames[k - 1], frames[k])
        times.append(time.perf_counter_ns() - t0)
        cpu.append(time.thread_time_ns() - c0)
        out.append(np.r_[d.t_mm, d.r_rad])
    return np.asarray(out), times, cpu


def _errors(est_deltas: np.ndarray, truth: np.ndarray, prefix: str = "") -> dict[str, float]:
    e = est_deltas - truth
    m = {f"{prefix}rmse_mm": float(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1)))),
         f"{prefix}rmse_deg": float(np.degrees(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1)))))}
    per = np.sqrt(np.mean(e**2, axis=0))
    for k, name in enumerate(DOF):
        m[f"{prefix}rmse_{name}"] = float(per[k] if k < 3 else math.degrees(per[k]))
    return m


def _drift(est_deltas: np.ndarray) -> tuple[float, float]:
    from endolock.tum import compose

    end = compose(np.eye(4), [(d[:3], d[3:]) for d in est_deltas])[-1]
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(end[:3, :3]) - 1) / 2))))
    return float(np.linalg.norm(end[:3, 3])), angle


def run(args) -> dict[str, dict[str, float]]:
    from endolock.bench._stats import percentiles_ms
    from endolock.vision.pose import make_pose_estimator

    quick = bool(getattr(args, "quick", False))
    seed = int(getattr(args, "seed", 0))
    n_test, n_ins, n_ob = (16, 10, 10) if quick else (200, 150, 120)
    test, test_truth, cal = _render("test", n_test, seed)
    ins, ins_truth, _ = _render("insertion", n_ins, seed)
    ob, ob_truth, _ = _render("outback", n_ob, seed)
    results: dict[str, dict[str, float]] = {}
    for name in METHODS:
        est = make_pose_estimator(name, cal)
        deltas, times, cpu = _run(est, test)
        cpu_ms = percentiles_ms(cpu)
        metrics = {**percentiles_ms(times), "cpu_ms_p50": cpu_ms["ms_p50"], "cpu_ms_p99": cpu_ms["ms_p99"],
                   **_errors(deltas, test_truth)}
        est = make_pose_estimator(name, cal)
        deltas, times, _ = _run(est, ins)
        metrics.update({"insertion_ms_p50": percentiles_ms(times)["ms_p50"],
                        **_errors(deltas, ins_truth, "insertion_")})
        est = make_pose_estimator(name, cal)
        deltas, _, _ = _run(est, ob)
        drift_mm, drift_deg = _drift(deltas)
        path = float(np.sum(np.linalg.norm(ob_truth[:, :3], axis=1)))
        metrics.update({"outback_drift_mm": drift_mm, "outback_drift_deg": drift_deg,
                        "outback_path_mm": path})
        results[name] = metrics
    return results
