"""The fast path of the tube estimator: analytic Jacobian, robustness to bad tracks,
the uint8 normalisation, the corner subset and the fallback to every corner."""

import math

import numpy as np
from endolock.hil.colon import ColonRenderer, ColonTube, default_camera
from endolock.hil.trajectories import make, relative
from scipy.spatial.transform import Rotation
from test_pose_geometric import CAL, RADIUS, ROT, angle_deg, correspondences

from endolock.types import Frame
from endolock.vision.flow import SparseFlow, normalise, normalise_fast
from endolock.vision.pose_tube import TUBE_FLOW, TubePoseEstimator, residuals


def test_analytic_jacobian_matches_the_residuals():
    est = TubePoseEstimator(CAL, lumen_radius_mm=RADIUS)
    rng = np.random.default_rng(0)
    n = rng.normal(size=(60, 2)) * 0.5
    b0 = np.c_[n, np.ones(60)]
    b0 /= np.linalg.norm(b0, axis=1, keepdims=True)
    n1 = n + 0.01
    R = Rotation.from_rotvec([0.02, -0.01, 0.03]).as_matrix()
    t, axis = np.array([1.0, -2.0, 3.0]), np.array([2.0, -1.0, 0.05, 0.02])
    r, J = est._evaluate(R, t, axis, b0, n1, True)
    p = np.r_[0, 0, 0, t, axis]
    r_ref = residuals(p[None], R, b0, n1, RADIUS)[0]
    assert np.allclose(r, r_ref, atol=1e-12)
    eps = 1e-7
    J_num = np.stack([(residuals((p + eps * np.eye(10)[k])[None], R, b0, n1, RADIUS)[0] - r_ref) / eps
                      for k in range(10)], axis=1)
    assert np.abs(J - J_num).max() < 1e-5 * np.abs(J_num).max()


def test_injected_bad_tracks_are_rejected():
    t = np.array([1.5, -1.0, 3.0])
    p0, p1 = correspondences(t, ROT, seed=1)
    rng = np.random.default_rng(3)
    bad = rng.choice(len(p1), len(p1) // 6, replace=False)  # 1 in 6 tracks wrong by 4-30 px
    p1 = p1.copy()
    p1[bad] += rng.uniform(4, 30, (len(bad), 1)) * np.exp(1j * rng.uniform(0, 2 * math.pi, len(bad))).view(
        np.float64).reshape(-1, 2)
    est = TubePoseEstimator(CAL, lumen_radius_mm=RADIUS)
    d = est.from_correspondences(p0, p1)
    assert np.linalg.norm(np.array(d.t_mm) - t) < 0.05
    assert angle_deg(d.r_rad, ROT) < 0.03
    assert est.last_inliers <= len(p0) - len(bad) + 2  # the bad ones are not counted as inliers


def test_fast_normalisation_is_close_to_the_float_one():
    rng = np.random.default_rng(1)
    img = np.clip(rng.normal(60, 25, (240, 320)) * np.linspace(0.3, 1.5, 320)[None], 0, 255).astype(np.uint8)
    ref = normalise(img, 40).astype(int)
    diff = np.abs(ref - normalise_fast(img, 40).astype(int))
    assert np.all(diff <= 1 + 0.04 * ref)  # the box mean is rounded to a grey level
    assert diff.mean() < 1.0


def _frames(n=3):
    traj = make("test", n, 0)
    cal = default_camera()
    renderer = ColonRenderer(ColonTube(traj.geometry, 2), cal, seed=2)
    return [Frame(renderer.render(T), k * 40_000_000, k, "t") for k, T in enumerate(traj.poses)], \
        relative(traj.poses), cal


def test_tracking_a_subset_gives_the_same_tracks():
    frames, _, _ = _frames(2)
    flow = SparseFlow(TUBE_FLOW)
    a, b = flow.prepare(frames[0].image), flow.prepare(frames[1].image)
    assert len(a.corners) > 300
    idx = np.arange(0, len(a.corners), 3)
    p0, p1, ok = flow.track(a, b)
    q0, q1, qok = flow.track(a, b, index=idx)
    assert np.array_equal(q0, p0[idx]) and np.array_equal(qok, ok[idx])
    assert np.allclose(q1, p1[idx])


def test_fallback_to_every_corner_when_the_quick_start_is_thin():
    frames, truth, cal = _frames(3)
    quick = TubePoseEstimator(cal)
    forced = TubePoseEstimator(cal, min_first_tracks=10_000)  # never trust the quick start
    for k in (1, 2):
        dq = quick.estimate(frames[k - 1], frames[k])
        df = forced.estimate(frames[k - 1], frames[k])
        assert not quick.last_fallback and forced.last_fallback
        for d in (dq, df):
            assert np.linalg.norm(np.array(d.t_mm) - truth[k - 1, :3]) < 0.3
            assert angle_deg(d.r_rad, truth[k - 1, 3:]) < 0.3
