import math

import numpy as np
import pytest
from endolock.controllers.kinematics import (
    MultiSection,
    ScopeKinematics,
    Section,
    bend_from_direction,
    exp_so3,
    interaction_matrix,
)
from endolock.hil.config import PlantConfig
from endolock.hil.plant import TipState, tip_pose

KIN = ScopeKinematics()
RNG = np.random.default_rng(5)


def _random_q(n=4, scale=1.0):
    q = RNG.uniform(-1, 1, n) * scale
    q[:2] *= KIN.knob_limit_rad * 0.6
    return q


def test_fk_ik_round_trip_direction():
    for _ in range(200):
        q = _random_q()
        R, _ = KIN.fk(q)
        knobs = KIN.ik_direction(R[:, 2], roll_rad=q[3])
        assert knobs == pytest.approx(tuple(q[:2]), abs=1e-9)


def test_ik_fk_round_trip_and_straight_section():
    for d in ([0, 0, 1], [1e-13, -1e-13, 1], [0.3, -0.2, 0.9], [-0.5, 0.1, 0.4]):
        d = np.asarray(d, float) / np.linalg.norm(d)
        q = KIN.ik_direction(d)
        R, _ = KIN.fk(np.array([*q, 0.0, 0.0]))
        assert np.allclose(R[:, 2], d, atol=1e-9)
    assert KIN.ik_direction([0, 0, 1]) == (0.0, 0.0)


def test_ik_clips_to_workspace():
    q = KIN.ik_direction([1.0, 0.0, -0.2])  # beyond the 1.4 rad bend limit
    v = KIN.bend(q)
    assert math.hypot(*v) == pytest.approx(KIN.bend_limit_rad)


def test_fk_agrees_with_the_simulated_plant():
    cfg = PlantConfig()
    for _ in range(50):
        q = _random_q()
        v = KIN.bend(q)
        st = TipState(0, v, q[2] * cfg.insertion_mm_per_rad, q[3])
        R_sim, p_sim = tip_pose(st, cfg)
        R, p = KIN.fk(q)
        assert np.allclose(R, R_sim, atol=1e-12) and np.allclose(p, p_sim, atol=1e-9)


def _twist_fd(q, i, h=1e-6):
    qp, qm = q.copy(), q.copy()
    qp[i] += h
    qm[i] -= h
    Rp, pp = KIN.fk(qp)
    Rm, pm = KIN.fk(qm)
    R, _ = KIN.fk(q)
    v = R.T @ (pp - pm) / (2 * h)
    W = R.T @ (Rp - Rm) / (2 * h)
    return np.concatenate([v, [W[2, 1], W[0, 2], W[1, 0]]])


@pytest.mark.parametrize("straight", [False, True])
def test_jacobian_equals_finite_differences(straight):
    for _ in range(30):
        q = _random_q()
        if straight:
            q[:2] = RNG.uniform(-1, 1, 2) * 1e-7
        J = KIN.jacobian(q)
        fd = np.column_stack([_twist_fd(q, i) for i in range(4)])
        assert np.allclose(J, fd, atol=1e-6), (J - fd)


def test_tendon_pairs_are_antagonistic():
    dl = KIN.tendon_lengths((0.4, -0.2))
    assert dl[0] == -dl[1] and dl[2] == -dl[3]
    assert dl[0] == pytest.approx(KIN.tendon_offset_mm * KIN.bend_per_motor * 0.4)


def test_bend_from_direction_inverts_exp():
    for _ in range(50):
        v = RNG.uniform(-1, 1, 2)
        d = exp_so3((v[0], v[1], 0.0))[:, 2]
        assert bend_from_direction(d) == pytest.approx(tuple(v), abs=1e-10)


def test_interaction_matrix_predicts_rotation():
    # bending about +y turns the view right: a centred target moves left
    L = interaction_matrix(0.0, 0.0, 40.0)
    assert L[0, 4] == -1.0 and L[1, 3] == 1.0


def test_multisection_jacobian_and_dls():
    arm = MultiSection([Section(20.0, 1.2), Section(15.0, 1.2), Section(10.0, 1.2)])
    for _ in range(10):
        v = RNG.uniform(-0.5, 0.5, arm.n_dof)
        J = arm.jacobian(v)
        T = arm.fk(v)
        fd = np.zeros_like(J)
        h = 1e-6
        for i in range(arm.n_dof):
            vp, vm = v.copy(), v.copy()
            vp[i] += h
            vm[i] -= h
            Tp, Tm = arm.fk(vp), arm.fk(vm)
            fd[:3, i] = T[:3, :3].T @ (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            W = T[:3, :3].T @ (Tp[:3, :3] - Tm[:3, :3]) / (2 * h)
            fd[3:, i] = [W[2, 1], W[0, 2], W[1, 0]]
        assert np.allclose(J, fd, atol=1e-6)
        goal = arm.fk(v)
        sol = arm.ik_dls(goal[:3, 3], goal[:3, 2])
        reached = arm.fk(sol)
        assert np.linalg.norm(reached[:3, 3] - goal[:3, 3]) < 1e-3
        assert reached[:3, 2] @ goal[:3, 2] > math.cos(1e-4)
