"""Pose change from two views of a tube of known radius (the project's default estimator).

Source A's lumen radius is a ruler: if the wall is a cylinder of radius ρ, a ray from the
earlier camera meets it at a known depth, so a correspondence fixes the *metric* motion,
not only its direction. We solve for the 6-DoF motion and the cylinder's axis in the
earlier camera (offset and tilt, 4 numbers; roll about the axis and position along it do
not matter) together, by Levenberg-Marquardt on the reprojection error of the LK
correspondences with Huber weights (folds and highlights are the outliers). Starting point:
no motion, the axis along the optical axis, the rotation from a rotation-only fit; a second
start from the essential matrix when the two disagree; then LK is run again from where the
fit says each corner went, and the fit is repeated on those tracks.

Right for: a scope inside a lumen of roughly known, roughly constant radius (colon, a
phantom tube). Wrong for: a wall close-up (no lumen in view), a flat target, a collapsed
or strongly haustrated lumen — use ``geometric`` with kinematic scale there.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from endolock.calibration import CameraCalibration
from endolock.types import PoseDelta
from endolock.vision.flow import FlowConfig, SparseFlow, frame_key
from endolock.vision.pose_geometric import (
    GeometricPoseEstimator,
    bearings,
    rotation_only,
    undistort_normalised,
)


def _rotations(rv: np.ndarray) -> np.ndarray:
    """m×3 rotation vectors → m×3×3 matrices (Rodrigues, vectorised)."""
    th = np.linalg.norm(rv, axis=1)
    k = rv / np.maximum(th, 1e-12)[:, None]
    K = np.zeros((len(rv), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    return np.eye(3)[None] + s * K + (1 - c) * (K @ K)


# the synthetic colon's mean wall radius (endolock.hil.colon.STRAIGHT.mean_radius_mm); set
# it from the patient or phantom in use ([vision] lumen_radius_mm, odometry --lumen-radius)
DEFAULT_LUMEN_RADIUS_MM = 29.65
TUBE_FLOW = FlowConfig(max_corners=450, min_distance_px=4.0)  # more, denser corners: 0.28° → 0.16°
AXIS_PRIOR = np.array([1 / 8.0, 1 / 8.0, 1 / 0.15, 1 / 0.15])  # 1/σ: offset mm, tilt (the scope is inside)


def residuals(params: np.ndarray, R_base: np.ndarray, b0: np.ndarray, n1: np.ndarray,
              radius: float) -> np.ndarray:
    """Reprojection residuals (normalised units) for m parameter sets at once: m×2N.

    params: (ω[3], t[3] mm, cx, cy, ax, ay); the motion maps camera-1 coordinates to
    camera 0 as X0 = R X1 + t with R = R_base · exp(ω); the axis is (cx + ax z, cy + ay z, z)."""
    R = R_base[None] @ _rotations(params[:, :3])  # m×3×3
    t = params[:, 3:6]
    c = np.stack([params[:, 6], params[:, 7], np.zeros(len(params))], axis=1)  # m×3
    a = np.stack([params[:, 8], params[:, 9], np.ones(len(params))], axis=1)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    ba = b0 @ a.T  # N×m
    b_perp = b0[None] - ba.T[:, :, None] * a[:, None, :]  # m×N×3
    c_perp = c - np.sum(c * a, axis=1, keepdims=True) * a  # m×3
    A = np.sum(b_perp * b_perp, axis=2) + 1e-12  # m×N
    B = np.einsum("mnk,mk->mn", b_perp, c_perp)
    C = np.sum(c_perp * c_perp, axis=1)[:, None] - radius**2
    lam = (B + np.sqrt(np.maximum(B * B - A * C, 0.0))) / A
    lam = np.minimum(lam, 50.0 * radius)  # rays down the lumen: far, bounded
    P0 = lam[:, :, None] * b0[None]  # m×N×3
    P1 = np.einsum("mji,mnj->mni", R, P0 - t[:, None, :])  # Rᵀ (P0 - t)
    z = np.maximum(P1[:, :, 2], 1e-3)
    pred = P1[:, :, :2] / z[:, :, None]
    return (pred - n1[None]).reshape(len(params), -1)


def _prior(params: np.ndarray, scale: float) -> np.ndarray:
    """Weak Gaussian prior on the axis (m×4), in the residuals' units."""
    return params[:, 6:10] * AXIS_PRIOR * scale


class TubePoseEstimator:
    """Options (all measured in docs/pose.md): ``iterations`` of LM per fit; ``huber_px``
    where the Huber weight starts to fall; ``loose_fb_px`` forward-backward limit of the
    first LK pass; ``refine_passes`` / ``refine_levels`` LK restarts from the fit and the
    pyramid levels they use; ``first_fit_points`` cap on the first fit's tracks;
    ``check_essential`` / ``essential_gate_deg`` the essential-matrix second opinion."""

    name = "default"

    def __init__(self, calibration: CameraCalibration, lumen_radius_mm: float = DEFAULT_LUMEN_RADIUS_MM,
                 flow: FlowConfig | None = None, iterations: int = 6, huber_px: float = 1.0,
                 loose_fb_px: float = 0.5, refine_passes: int = 1, refine_levels: int = 1,
                 first_fit_points: int = 150, check_essential: bool = True,
                 essential_gate_deg: float = 1.0, essential_points: int = 60) -> None:
        self.cal = calibration
        self.radius = lumen_radius_mm
        self.flow = SparseFlow(flow or TUBE_FLOW)
        self.iterations = iterations
        self.huber = huber_px / calibration.fx
        self.loose_fb_px = loose_fb_px
        self.refine_passes = refine_passes
        self.first_fit_points = first_fit_points
        self.check_essential = check_essential
        self.essential_gate_deg = essential_gate_deg
        self.essential_points = essential_points
        self._essential = GeometricPoseEstimator(calibration, lumen_radius_mm=lumen_radius_mm)
        self.refine_levels = refine_levels
        self.last_inliers = 0
        self.last_axis = np.zeros(4)

    def estimate(self, prev, frame) -> PoseDelta:
        """LK from no motion (loose check) gives a first fit; the fit predicts where every
        corner went (depth from the tube), and LK started there (strict check) gives the
        final fit. Large steps and zoom, where plain LK loses many corners, keep them so."""
        a = self.flow.prepare(prev.image, frame_key(prev))
        b = self.flow.prepare(frame.image, frame_key(frame))
        t_ns = frame.t_capture_ns
        c0, c1, cok = self.flow.track(a, b, fb_max_px=self.loose_fb_px)
        if cok.sum() < 12:
            return self._none(t_ns)
        b0_all = bearings(undistort_normalised(c0, self.cal))
        first = np.flatnonzero(cok)
        first = first[:: max(1, len(first) // self.first_fit_points)]  # the first fit only starts LK
        n1 = undistort_normalised(c1[first], self.cal)
        R_base = rotation_only(b0_all[first], bearings(n1)).T
        p, r, cost = self._solve(np.zeros(10), R_base, b0_all[first], n1)
        if self.check_essential:
            p, R_base = self._second_opinion(p, R_base, c0[first], c1[first], b0_all[first], n1)
        ok = cok
        for _ in range(self.refine_passes):
            guess = self._project(p, R_base, b0_all)
            _, p1b, okb = self.flow.track(a, b, guess=guess, levels=self.refine_levels)
            if okb.sum() < max(12, ok.sum() // 2):
                break
            n1 = undistort_normalised(p1b[okb], self.cal)
            p, r, cost = self._solve(p, R_base, b0_all[okb], n1)
            ok = okb
        return self._delta(p, R_base, r, cost, t_ns)

    def _second_opinion(self, p, R_base, q0, q1, b0, n1):
        """Lateral translation and pitch / yaw look alike in a narrow view, and the fit can
        settle on the wrong mix. The essential matrix has no such local minimum: if its
        rotation disagrees with the fit by more than ``essential_gate_deg``, fit again from
        it and keep whichever explains the correspondences better (robust cost)."""
        step = max(1, len(q0) // self.essential_points)  # a rotation needs few points
        d = self._essential.from_correspondences(q0[::step], q1[::step])
        if d.quality <= 0:
            return p, R_base
        R_fit = R_base @ Rotation.from_rotvec(p[:3]).as_matrix()
        R_e = Rotation.from_rotvec(d.r_rad).as_matrix()
        if math.degrees(Rotation.from_matrix(R_fit.T @ R_e).magnitude()) < self.essential_gate_deg:
            return p, R_base
        p_e = np.zeros(10)
        length = np.linalg.norm(d.t_mm)
        t_dir = np.asarray(d.t_mm) / length if length > 0 else np.zeros(3)
        p_e[3:6] = t_dir * (length if 0 < length < 20 else np.linalg.norm(p[3:6]))
        p_e, _, _ = self._solve(p_e, R_e, b0, n1)
        if self._robust_cost(p_e, R_e, b0, n1) < self._robust_cost(p, R_base, b0, n1):
            return p_e, R_e
        return p, R_base

    def _robust_cost(self, p, R_base, b0, n1) -> float:
        r = residuals(p[None], R_base, b0, n1, self.radius)[0]
        a = np.abs(r)
        h = self.huber
        return float(np.sum(np.where(a <= h, 0.5 * a * a, h * (a - 0.5 * h))))

    def from_correspondences(self, p0, p1, t_ns: int = 0) -> PoseDelta:
        if len(p0) < 12:
            return self._none(t_ns)
        n0, n1 = undistort_normalised(p0, self.cal), undistort_normalised(p1, self.cal)
        b0 = bearings(n0)
        R_base = rotation_only(b0, bearings(n1)).T  # X0 = R X1
        p, r, cost = self._solve(np.zeros(10), R_base, b0, n1)
        return self._delta(p, R_base, r, cost, t_ns)

    @staticmethod
    def _none(t_ns: int) -> PoseDelta:
        return PoseDelta((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, t_ns)

    def _delta(self, p, R_base, r, cost, t_ns) -> PoseDelta:
        R = R_base @ Rotation.from_rotvec(p[:3]).as_matrix()
        inl = np.linalg.norm(r.reshape(-1, 2), axis=1) < 2 * self.huber
        self.last_inliers = int(inl.sum())
        self.last_axis = p[6:10].copy()
        quality = min(1.0, self.last_inliers / 80) if math.isfinite(cost) else 0.0
        return PoseDelta(tuple(float(v) for v in p[3:6]),
                         tuple(float(v) for v in Rotation.from_matrix(R).as_rotvec()), quality, t_ns)

    def _project(self, p, R_base, b0) -> np.ndarray:
        """Where the fitted motion sends each bearing of the earlier camera, in pixels."""
        n = residuals(p[None], R_base, b0, np.zeros((len(b0), 2)), self.radius)[0].reshape(-1, 2)
        pts = np.concatenate([n, np.ones((len(n), 1))], axis=1).reshape(-1, 1, 3)
        K, D = self.cal.camera_matrix, self.cal.distortion
        if self.cal.model == "fisheye":
            img, _ = cv2.fisheye.projectPoints(pts, np.zeros(3), np.zeros(3), K, D.reshape(-1)[:4])
        else:
            img, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, D)
        return img.reshape(-1, 2)

    def _solve(self, p: np.ndarray, R_base: np.ndarray, b0: np.ndarray, n1: np.ndarray):
        """Levenberg-Marquardt with Huber weights (IRLS) and the axis prior; numerical
        Jacobian from 10 probes evaluated in one vectorised call."""
        p = p.copy()
        prior_scale = 3 * self.huber
        mu, eps = 1e-3, 1e-6

        def full(ps):
            return np.concatenate([residuals(ps, R_base, b0, n1, self.radius), _prior(ps, prior_scale)], axis=1)

        n_data = 2 * len(b0)
        r = full(p[None])[0]
        cost = float("inf")
        self._last_cost = float("inf")
        for _ in range(self.iterations):
            probes = np.repeat(p[None], 11, axis=0)
            probes[1:] += np.eye(10) * eps
            rs = full(probes)
            r = rs[0]
            J = ((rs[1:] - r) / eps).T
            w = np.ones_like(r)
            w[:n_data] = np.minimum(1.0, self.huber / np.maximum(np.abs(r[:n_data]), 1e-12))
            cost = float(np.sum(w * r * r))
            Jw = J * w[:, None]
            H = J.T @ Jw
            g = Jw.T @ r
            step = np.zeros(10)
            improved = False
            for _ in range(6):
                step = np.linalg.solve(H + mu * np.diag(np.diag(H) + 1e-12), -g)
                r_new = full((p + step)[None])[0]
                if np.sum(w * r_new * r_new) < cost:
                    p += step
                    mu = max(mu / 3, 1e-7)
                    improved = True
                    break
                mu *= 4
            if not improved or np.abs(step).max() < 1e-7:
                break
            if self._last_cost - cost < 1e-4 * cost:
                break  # converged: the cost no longer moves
            self._last_cost = cost
        return p, r[:n_data], cost
