"""Estimators on exact correspondences: points on a tube wall projected through two
known camera poses."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from endolock.calibration import pinhole
from endolock.vision.pose_geometric import GeometricPoseEstimator, cylinder_radius
from endolock.vision.pose_tube import TubePoseEstimator

CAL = pinhole(640, 480, 342.0)
RADIUS = 30.0


def wall_points(rng, n=300):
    th = rng.uniform(0, 2 * math.pi, n)
    z = rng.uniform(15, 90, n)
    return np.stack([RADIUS * np.cos(th), RADIUS * np.sin(th), z], axis=1)


def project(P_world, T_cam):
    """Pixels of world points in a camera with camera-to-world pose T_cam."""
    X = (P_world - T_cam[:3, 3]) @ T_cam[:3, :3]
    x = X[:, :2] / X[:, 2:3]
    return x * CAL.fx + CAL.camera_matrix[:2, 2], X[:, 2]


def correspondences(t_mm, r_rad, seed=0):
    rng = np.random.default_rng(seed)
    P = wall_points(rng)
    T0 = np.eye(4)
    T0[:3, 3] = (2.0, -1.0, 0.0)  # the scope a little off the axis
    rel = np.eye(4)
    rel[:3, :3] = Rotation.from_rotvec(r_rad).as_matrix()
    rel[:3, 3] = t_mm
    T1 = T0 @ rel
    p0, z0 = project(P, T0)
    p1, z1 = project(P, T1)
    keep = (z0 > 1) & (z1 > 1) & np.all((p0 > 0) & (p0 < [640, 480]), 1) & np.all((p1 > 0) & (p1 < [640, 480]), 1)
    return p0[keep], p1[keep]


def angle_deg(r_a, r_b):
    Ra, Rb = Rotation.from_rotvec(r_a), Rotation.from_rotvec(r_b)
    return math.degrees((Ra.inv() * Rb).magnitude())


ROT = np.radians([1.0, -1.5, 2.0])


def test_cylinder_fit_recovers_radius_off_axis_and_tilted():
    P = wall_points(np.random.default_rng(4))
    R = Rotation.from_rotvec([0.08, -0.05, 0.4]).as_matrix()
    X = (P - [4.0, -3.0, 0.0]) @ R
    assert abs(cylinder_radius(X) - RADIUS) < 0.2


def test_geometric_recovers_a_known_rotation_and_the_metric_translation():
    t = np.array([1.5, -1.0, 3.0])
    p0, p1 = correspondences(t, ROT)
    d = GeometricPoseEstimator(CAL, lumen_radius_mm=RADIUS).from_correspondences(p0, p1)
    assert angle_deg(d.r_rad, ROT) < 0.05
    assert np.linalg.norm(np.array(d.t_mm) - t) < 0.05 * np.linalg.norm(t)


def test_pure_rotation_gives_zero_translation():
    p0, p1 = correspondences(np.zeros(3), ROT)
    d = GeometricPoseEstimator(CAL, lumen_radius_mm=RADIUS).from_correspondences(p0, p1)
    assert angle_deg(d.r_rad, ROT) < 0.02
    assert np.allclose(d.t_mm, 0.0)


def test_kinematic_scale_uses_the_commanded_length():
    t = np.array([0.0, 2.0, 2.0])
    p0, p1 = correspondences(t, ROT)
    est = GeometricPoseEstimator(CAL, scale="kinematics")
    d = est.from_correspondences(p0, p1, commanded_t_mm=(0.0, 0.0, 5.0))
    assert abs(np.linalg.norm(d.t_mm) - 5.0) < 1e-6  # length from kinematics
    assert np.dot(d.t_mm, t) / (5.0 * np.linalg.norm(t)) > 0.999  # direction from the images


@pytest.mark.parametrize("t", [(1.5, -1.0, 3.0), (-2.5, 2.0, -4.0), (0.5, 0.3, 0.2)])
def test_tube_model_recovers_translation_and_rotation(t):
    p0, p1 = correspondences(np.array(t), ROT, seed=1)
    d = TubePoseEstimator(CAL, lumen_radius_mm=RADIUS).from_correspondences(p0, p1)
    assert np.linalg.norm(np.array(d.t_mm) - t) < 0.02
    assert angle_deg(d.r_rad, ROT) < 0.01
