"""SE(3) pose interpolation."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from and_dataset.geometry.se3 import interpolate_poses, inverse, make_T


def _traj():
    t = np.array([0, 1_000_000, 2_000_000, 3_000_000], dtype=np.int64)
    R = Rotation.from_euler("z", np.array([0, 40, 80, 120])[:, None], degrees=True).as_matrix()
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 2, 0], [0, 2, 1]], dtype=float)
    return t, make_T(R, p)


def test_exact_at_samples():
    t, T = _traj()
    out, lo, inside = interpolate_poses(t, T, t)
    assert np.array_equal(out, T)
    assert inside.all()
    assert np.array_equal(lo, np.arange(4))


def test_midway_is_slerp_and_linear():
    t, T = _traj()
    out, _, inside = interpolate_poses(t, T, np.array([500_000, 2_250_000]))
    assert inside.all()
    angle0 = Rotation.from_matrix(out[0, :3, :3]).as_euler("zyx", degrees=True)[0]
    angle1 = Rotation.from_matrix(out[1, :3, :3]).as_euler("zyx", degrees=True)[0]
    assert np.isclose(angle0, 20.0) and np.isclose(angle1, 90.0)
    assert np.allclose(out[0, :3, 3], [0.5, 0, 0])
    assert np.allclose(out[1, :3, 3], [0.75, 2, 0.25])


def test_outside_is_flagged():
    t, T = _traj()
    _, _, inside = interpolate_poses(t, T, np.array([-1, 3_000_001, 1_500_000]))
    assert inside.tolist() == [False, False, True]


def test_inverse():
    _, T = _traj()
    assert np.allclose(inverse(T) @ T, np.eye(4))
