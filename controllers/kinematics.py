"""Constant-curvature kinematics of a tendon-driven bending section.

Frames: the base frame is the straight tip's camera frame (x right, y down, z forward).
A section bends in one plane with constant curvature; its configuration is the *bend
vector* ``v = (a, b)``: the rotation vector of the tip, which lies in the base x-y plane
(``a`` about x = up/down, ``b`` about y = left/right), ``θ = |v|`` the bending angle.

Tendons: two antagonistic pairs at offset ``d`` from the backbone, the up/down pair on the
±y side and the left/right pair on the ±x side, each pair wound on one knob pulley of
radius ``r``. Turning a knob by ``q`` shortens one tendon by ``r·q`` and lengthens its
antagonist by the same, which bends the section by ``θ = r·q / d`` in that pair's plane;
for two pairs at 90° the bend vector is therefore linear in the knob angles,
``v = (r/d)·(q0, q1)``. Motors 2 and 3 insert (mm per rad) and roll the whole scope.

Forward kinematics: ``R = Rz(roll)·exp([v]×)``, tip position
``p = Rz(roll)·L·[(1−cosθ)/θ²·(b, −a, 0) + (sinθ/θ − 1)·e_z] + insertion·e_z``.
Every θ-dependent coefficient is evaluated by its Taylor series near θ = 0, so the
straight section (where the bending plane is undefined) is an ordinary point, not a
singularity: nothing here divides by θ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_SMALL = 1e-4  # below this bending angle the series are used (error < 1e-17 relative)


# -- θ-dependent coefficients, exact and by series ----------------------------------------
def _c1(t: float) -> float:
    """(1 − cos t) / t²"""
    return (1 - math.cos(t)) / (t * t) if t > _SMALL else 0.5 - t * t / 24


def _c2(t: float) -> float:
    """sin t / t"""
    return math.sin(t) / t if t > _SMALL else 1 - t * t / 6


def _c3(t: float) -> float:
    """(t − sin t) / t³"""
    return (t - math.sin(t)) / t**3 if t > _SMALL else 1 / 6 - t * t / 120


def _g1(t: float) -> float:
    """(d/dt c1) / t = (t·sin t − 2(1 − cos t)) / t⁴"""
    return (t * math.sin(t) - 2 * (1 - math.cos(t))) / t**4 if t > 1e-2 else -1 / 12 + t * t / 180


def _g2(t: float) -> float:
    """(d/dt (c2 − 1)) / t = (t·cos t − sin t) / t³"""
    return (t * math.cos(t) - math.sin(t)) / t**3 if t > 1e-2 else -1 / 3 + t * t / 30


def _skew(w) -> np.ndarray:
    x, y, z = w
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def exp_so3(w) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (Rodrigues, series near zero)."""
    w = np.asarray(w, dtype=float)
    t = float(np.linalg.norm(w))
    k = _skew(w)
    return np.eye(3) + _c2(t) * k + _c1(t) * (k @ k)


def right_jacobian_so3(w) -> np.ndarray:
    """Maps the rate of a rotation vector to the body angular velocity: ω_b = J_r(w)·ẇ."""
    w = np.asarray(w, dtype=float)
    t = float(np.linalg.norm(w))
    k = _skew(w)
    return np.eye(3) - _c1(t) * k + _c3(t) * (k @ k)


# -- one section ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Section:
    """One constant-curvature section. Lengths in mm, angles in rad."""

    length_mm: float = 30.0
    bend_limit_rad: float = 1.4  # largest bending angle |v| (workspace limit)

    def rotation(self, v) -> np.ndarray:
        a, b = v
        return exp_so3((a, b, 0.0))

    def position(self, v) -> np.ndarray:
        a, b = v
        t = math.hypot(a, b)
        c1 = _c1(t)
        return self.length_mm * np.array([c1 * b, -c1 * a, _c2(t) - 1.0])

    def position_jacobian(self, v) -> np.ndarray:
        """∂p/∂(a, b), 3×2, analytic."""
        a, b = v
        t = math.hypot(a, b)
        c1, g1, g2 = _c1(t), _g1(t), _g2(t)
        L = self.length_mm
        return L * np.array([
            [g1 * a * b, c1 + g1 * b * b],
            [-(c1 + g1 * a * a), -g1 * a * b],
            [g2 * a, g2 * b],
        ])

    def angular_jacobian(self, v) -> np.ndarray:
        """Body angular velocity per bend-vector rate, 3×2 (the first two columns of J_r)."""
        a, b = v
        return right_jacobian_so3((a, b, 0.0))[:, :2]

    def body_jacobian(self, v) -> np.ndarray:
        """Tip twist (v_tip, ω_tip) in the tip's own frame per bend-vector rate, 6×2."""
        R = self.rotation(v)
        return np.vstack([R.T @ self.position_jacobian(v), self.angular_jacobian(v)])

    def transform(self, v) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.rotation(v)
        T[:3, 3] = self.position(v)
        return T


def bend_from_direction(d) -> tuple[float, float]:
    """Closed-form IK of one section: the bend vector whose tip points along ``d``.

    The tip's z axis is ``exp([v]×)·e_z``; for v in the x-y plane that is
    ``(sinθ·n_y, −sinθ·n_x, cosθ)`` with n = v/θ, so θ = atan2(|d_xy|, d_z) and
    v = θ/sinθ · (−d_y, d_x) (θ/sinθ → 1 on the straight section).
    """
    d = np.asarray(d, dtype=float)
    d = d / np.linalg.norm(d)
    s = math.hypot(d[0], d[1])  # = sin θ
    t = math.atan2(s, d[2])
    scale = t / s if s > 1e-12 else 1.0
    return (-d[1] * scale, d[0] * scale)


# -- the scope: one section on knobs plus insertion and roll ---------------------------------
@dataclass(frozen=True)
class ScopeKinematics:
    """Knob angles, insertion and roll motors ↔ the camera's pose, for one section."""

    bending_length_mm: float = 30.0
    tendon_offset_mm: float = 4.0
    pulley_radius_mm: float = 2.0
    bend_limit_rad: float = 1.4
    insertion_mm_per_rad: float = 5.0

    @property
    def bend_per_motor(self) -> float:
        """Tip bending angle per knob angle, r / d."""
        return self.pulley_radius_mm / self.tendon_offset_mm

    @property
    def knob_limit_rad(self) -> float:
        """The joint limit of each knob: the knob angle that reaches the bend limit."""
        return self.bend_limit_rad / self.bend_per_motor

    @property
    def section(self) -> Section:
        return Section(self.bending_length_mm, self.bend_limit_rad)

    def tendon_lengths(self, q) -> np.ndarray:
        """Length change (mm, + = longer) of the four tendons on the +y, −y, +x, −x side.

        A tendon at (x, y) in the cross-section changes length by −(x·b − y·a): the
        section curves towards (b, −a), and the tendons on that side shorten."""
        a, b = self.bend(q)
        d = self.tendon_offset_mm
        return np.array([d * a, -d * a, -d * b, d * b])

    def bend(self, q) -> tuple[float, float]:
        k = self.bend_per_motor
        return (k * q[0], k * q[1])

    def knobs(self, v) -> tuple[float, float]:
        k = self.bend_per_motor
        return (v[0] / k, v[1] / k)

    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Motor positions (knob0, knob1[, insertion, roll]) → (R camera-to-base, p mm)."""
        sec = self.section
        v = self.bend(q)
        ins = q[2] * self.insertion_mm_per_rad if len(q) > 2 else 0.0
        roll = q[3] if len(q) > 3 else 0.0
        Rr = rot_z(roll)
        return Rr @ sec.rotation(v), Rr @ sec.position(v) + np.array([0.0, 0.0, ins])

    def ik_direction(self, d, roll_rad: float = 0.0) -> tuple[float, float]:
        """Closed-form IK: knob angles that point the camera along ``d`` (base frame),
        with the scope rolled by ``roll_rad``; clipped to the workspace."""
        d_local = rot_z(-roll_rad) @ np.asarray(d, dtype=float)
        v = self.clip_bend(bend_from_direction(d_local))
        return self.knobs(v)

    def clip_bend(self, v) -> tuple[float, float]:
        """Joint limits (each knob) and the workspace limit (|v| ≤ bend limit)."""
        lim = self.bend_limit_rad
        a = min(max(v[0], -lim), lim)
        b = min(max(v[1], -lim), lim)
        t = math.hypot(a, b)
        if t > lim:
            a, b = a * lim / t, b * lim / t
        return (a, b)

    def jacobian(self, q) -> np.ndarray:
        """Camera twist in the camera frame (vx, vy, vz, ωx, ωy, ωz) per motor rate, 6×n.

        Columns: knob0, knob1 (through r/d), insertion, roll — analytic."""
        n = len(q)
        k = self.bend_per_motor
        sec = self.section
        v = self.bend(q)
        roll = q[3] if n > 3 else 0.0
        Rb = sec.rotation(v)
        Rr = rot_z(roll)
        R = Rr @ Rb
        J = np.zeros((6, n))
        J[:, :2] = sec.body_jacobian(v) * k
        ez = np.array([0.0, 0.0, 1.0])
        if n > 2:
            J[:3, 2] = R.T @ ez * self.insertion_mm_per_rad
        if n > 3:
            p_rolled = Rr @ sec.position(v)
            J[:3, 3] = R.T @ np.cross(ez, p_rolled)
            J[3:, 3] = R.T @ ez
        return J


def image_jacobian_2x2(x: float, y: float, a: float, b: float, length_mm: float,
                       depth_mm: float) -> tuple[float, float, float, float]:
    """``L(x, y, Z) · body_jacobian(a, b)`` in plain floats (the servo's hot path, ~5 µs):
    normalised image velocity of the point (x, y) per bend-vector rate, row-major 2×2.
    Equal to ``interaction_matrix(x, y, Z) @ Section(L).body_jacobian((a, b))``."""
    t2 = a * a + b * b
    t = math.sqrt(t2)
    c1, c2, c3, g1, g2 = _c1(t), _c2(t), _c3(t), _g1(t), _g2(t)
    # R = I + c2·K + c1·K², K = [w]× for w = (a, b, 0)
    r00, r01, r02 = 1 + c1 * (a * a - t2), c1 * a * b, c2 * b
    r10, r11, r12 = r01, 1 + c1 * (b * b - t2), -c2 * a
    r20, r21, r22 = -c2 * b, c2 * a, 1 - c1 * t2
    # ∂p/∂(a, b)
    L = length_mm
    p00, p01 = L * g1 * a * b, L * (c1 + g1 * b * b)
    p10, p11 = -L * (c1 + g1 * a * a), -L * g1 * a * b
    p20, p21 = L * g2 * a, L * g2 * b
    # body linear velocity Rᵀ·∂p
    v00 = r00 * p00 + r10 * p10 + r20 * p20
    v01 = r00 * p01 + r10 * p11 + r20 * p21
    v10 = r01 * p00 + r11 * p10 + r21 * p20
    v11 = r01 * p01 + r11 * p11 + r21 * p21
    v20 = r02 * p00 + r12 * p10 + r22 * p20
    v21 = r02 * p01 + r12 * p11 + r22 * p21
    # body angular velocity: the first two columns of J_r = I − c1·K + c3·K²
    w00, w01 = 1 + c3 * (a * a - t2), c3 * a * b
    w10, w11 = w01, 1 + c3 * (b * b - t2)
    w20, w21 = c1 * b, -c1 * a
    iz = 1.0 / depth_mm
    l0 = (-iz, 0.0, x * iz, x * y, -(1 + x * x), y)
    l1 = (0.0, -iz, y * iz, 1 + y * y, -x * y, -x)
    col0 = (v00, v10, v20, w00, w10, w20)
    col1 = (v01, v11, v21, w01, w11, w21)
    return (sum(p * q for p, q in zip(l0, col0)), sum(p * q for p, q in zip(l0, col1)),
            sum(p * q for p, q in zip(l1, col0)), sum(p * q for p, q in zip(l1, col1)))


def interaction_matrix(x: float, y: float, depth_mm: float) -> np.ndarray:
    """ViSP's interaction matrix of an image point (normalised coordinates) for the
    camera twist (v, ω) in the camera frame: ṡ = L·(v, ω)."""
    iz = 1.0 / depth_mm
    return np.array([
        [-iz, 0.0, x * iz, x * y, -(1 + x * x), y],
        [0.0, -iz, y * iz, 1 + y * y, -x * y, -x],
    ])


# -- several sections: damped least squares ---------------------------------------------------
class MultiSection:
    """A chain of constant-curvature sections, each with its own bend vector, and
    damped-least-squares IK for the tip position and direction."""

    def __init__(self, sections: list[Section]) -> None:
        self.sections = list(sections)

    @property
    def n_dof(self) -> int:
        return 2 * len(self.sections)

    def fk(self, v) -> np.ndarray:
        T = np.eye(4)
        for i, sec in enumerate(self.sections):
            T = T @ sec.transform(v[2 * i : 2 * i + 2])
        return T

    def jacobian(self, v) -> np.ndarray:
        """Tip twist in the tip frame per bend-vector rate, 6×2n (analytic per section,
        carried to the tip by the adjoint of the sections beyond)."""
        Ts = [sec.transform(v[2 * i : 2 * i + 2]) for i, sec in enumerate(self.sections)]
        J = np.zeros((6, self.n_dof))
        beyond = np.eye(4)  # from the end of section i to the tip
        for i in reversed(range(len(self.sections))):
            Ji = self.sections[i].body_jacobian(v[2 * i : 2 * i + 2])
            R, p = beyond[:3, :3], beyond[:3, 3]
            # twist of frame i → twist of the tip: ω' = Rᵀω, v' = Rᵀ(v + ω × p)
            w = Ji[3:]
            lin = Ji[:3] + np.cross(w.T, p).T
            J[:3, 2 * i : 2 * i + 2] = R.T @ lin
            J[3:, 2 * i : 2 * i + 2] = R.T @ w
            beyond = Ts[i] @ beyond
        return J

    def ik_dls(self, target_pos, target_dir, v0=None, *, damping: float = 0.05,
               dir_weight_mm: float = 20.0, iterations: int = 100, tol: float = 1e-6) -> np.ndarray:
        """Bend vectors that put the tip at ``target_pos`` (mm, base frame) pointing along
        ``target_dir``. Damped least squares Δv = Jᵀ(JJᵀ + μ²I)⁻¹e on the 5 task
        coordinates (position, and the direction error as a rotation about the tip's x, y),
        with each section kept inside its workspace."""
        v = np.zeros(self.n_dof) if v0 is None else np.array(v0, dtype=float)
        target_pos = np.asarray(target_pos, dtype=float)
        dz = np.asarray(target_dir, dtype=float)
        dz = dz / np.linalg.norm(dz)
        W = np.diag([1, 1, 1, dir_weight_mm, dir_weight_mm])
        mu2 = damping * damping
        for _ in range(iterations):
            T = self.fk(v)
            R, p = T[:3, :3], T[:3, 3]
            e_pos = R.T @ (target_pos - p)  # in the tip frame
            d_local = R.T @ dz
            # the rotation (about tip x, y) that takes the tip's z onto the target direction
            e_rot = np.cross([0.0, 0.0, 1.0], d_local)
            s = float(np.linalg.norm(e_rot))
            if s > 1e-12:
                e_rot = e_rot / s * math.atan2(s, d_local[2])
            e = W @ np.concatenate([e_pos, e_rot[:2]])
            if float(np.linalg.norm(e)) < tol:
                break
            J = self.jacobian(v)
            Jt = W @ np.vstack([J[:3], J[3:5]])
            dv = Jt.T @ np.linalg.solve(Jt @ Jt.T + mu2 * np.eye(5), e)
            v = v + dv
            for i, sec in enumerate(self.sections):
                a, b = v[2 * i : 2 * i + 2]
                t = math.hypot(a, b)
                if t > sec.bend_limit_rad:
                    v[2 * i : 2 * i + 2] *= sec.bend_limit_rad / t
        return v
