"""TUM trajectory files (``timestamp tx ty tz qx qy qz qw``, metres, unit quaternion) and
the pose algebra around them.

Poses in memory are 4×4 camera-to-world matrices in **mm** (the package's unit); the file
is in metres, as `evo` and the TUM RGB-D tools expect.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from endolock.errors import UserError


def write_tum(path: str | Path, stamps_s, poses_mm) -> None:
    lines = []
    for t, T in zip(stamps_s, poses_mm):
        q = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()  # x y z w
        p = np.asarray(T)[:3, 3] / 1000.0
        lines.append(f"{float(t):.9f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}")
    Path(path).write_text("\n".join(lines) + ("\n" if lines else ""))


def read_tum(path: str | Path) -> tuple[np.ndarray, list[np.ndarray]]:
    """(timestamps in s, poses as 4×4 mm). Comment lines (#) and blank lines are skipped."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: no such TUM trajectory file")
    stamps, poses = [], []
    for n, line in enumerate(p.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        try:
            values = [float(f) for f in fields]
        except ValueError:
            raise UserError(f"{p}:{n}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw'") from None
        if len(values) != 8:
            raise UserError(f"{p}:{n}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got {len(values)}")
        q = np.array(values[4:8])
        if not 0.9 < np.linalg.norm(q) < 1.1:
            raise UserError(f"{p}:{n}: quaternion norm {np.linalg.norm(q):.3f}: expected a unit quaternion")
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
        T[:3, 3] = np.array(values[1:4]) * 1000.0
        stamps.append(values[0])
        poses.append(T)
    return np.asarray(stamps), poses


def delta_matrix(t_mm, r_rad) -> np.ndarray:
    """4×4 of a pose change given in the earlier camera frame (translation, rotation vector)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(r_rad, float)).as_matrix()
    T[:3, 3] = np.asarray(t_mm, float)
    return T


def relative(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose change from ``a`` to ``b`` in a's frame: (t_mm, rotation vector)."""
    rel = np.linalg.inv(a) @ b
    return rel[:3, 3].copy(), Rotation.from_matrix(rel[:3, :3]).as_rotvec()


def compose(start: np.ndarray, deltas) -> list[np.ndarray]:
    """Cumulative poses: ``start`` then ``start @ d1 @ d2 ...``; each delta is (t_mm, r_rad)
    or anything with ``t_mm`` / ``r_rad`` attributes (a PoseDelta)."""
    poses = [np.asarray(start, float)]
    for d in deltas:
        t, r = (d.t_mm, d.r_rad) if hasattr(d, "t_mm") else d
        poses.append(poses[-1] @ delta_matrix(t, r))
    return poses
