import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from endolock.errors import UserError
from endolock.tum import compose, delta_matrix, read_tum, relative, write_tum


def random_pose(rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
    T[:3, 3] = rng.normal(0, 50, 3)
    return T


def test_write_read_round_trip_in_metres(tmp_path):
    rng = np.random.default_rng(1)
    poses = [random_pose(rng) for _ in range(5)]
    write_tum(tmp_path / "p.tum", [0.0, 0.04, 0.08, 0.12, 0.16], poses)
    lines = (tmp_path / "p.tum").read_text().splitlines()
    assert len(lines) == 5 and all(len(line.split()) == 8 for line in lines)
    first = [float(v) for v in lines[0].split()]
    assert np.allclose(first[1:4], poses[0][:3, 3] / 1000.0)  # metres in the file
    assert abs(np.linalg.norm(first[4:]) - 1.0) < 1e-6  # unit quaternion
    stamps, back = read_tum(tmp_path / "p.tum")
    assert np.allclose(stamps, [0.0, 0.04, 0.08, 0.12, 0.16])
    for a, b in zip(poses, back):
        assert np.allclose(a, b, atol=1e-5)


def test_relative_then_compose_rebuilds_the_trajectory():
    rng = np.random.default_rng(2)
    poses = [random_pose(rng) for _ in range(6)]
    deltas = [relative(a, b) for a, b in zip(poses[:-1], poses[1:])]
    rebuilt = compose(poses[0], deltas)
    for a, b in zip(poses, rebuilt):
        assert np.allclose(a, b, atol=1e-9)


def test_delta_is_in_the_earlier_camera_frame():
    start = np.eye(4)
    start[:3, :3] = Rotation.from_euler("y", 90, degrees=True).as_matrix()  # looking along world +x
    end = compose(start, [((0.0, 0.0, 10.0), (0.0, 0.0, 0.0))])[-1]  # 10 mm forward
    assert np.allclose(end[:3, 3], [10.0, 0.0, 0.0])
    assert np.allclose(delta_matrix((1, 2, 3), (0, 0, 0))[:3, 3], [1, 2, 3])


@pytest.mark.parametrize("text, what", [("0 1 2 3\n", "expected 8 numbers"),
                                        ("0 0 0 0 0 0 0 5\n", "unit quaternion"),
                                        ("0 a 0 0 0 0 0 1\n", "expected 8 numbers")])
def test_bad_lines_name_the_line(tmp_path, text, what):
    (tmp_path / "bad.tum").write_text("# header\n" + text)
    with pytest.raises(UserError, match=what) as exc:
        read_tum(tmp_path / "bad.tum")
    assert "bad.tum:2" in str(exc.value)
