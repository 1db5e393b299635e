"""6D rotations and the canonical frame."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from and_dataset.geometry.canonical import to_canonical, world_T_canon
from and_dataset.geometry.rotations import matrix_to_6d, poses_to_9d, rotation_6d_to_matrix
from and_dataset.geometry.se3 import make_T


def test_6d_round_trip():
    R = Rotation.random(500, random_state=0).as_matrix()
    r6 = matrix_to_6d(R)
    assert r6.shape == (500, 6)
    assert np.allclose(r6[:, :3], R[:, :, 0]) and np.allclose(r6[:, 3:], R[:, :, 1])
    assert np.allclose(rotation_6d_to_matrix(r6), R, atol=1e-12)
    # Gram-Schmidt repairs a perturbed 6D vector to a rotation.
    noisy = rotation_6d_to_matrix(r6 + 0.05 * np.random.default_rng(1).normal(size=r6.shape))
    assert np.allclose(noisy @ np.swapaxes(noisy, 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(noisy), 1.0)


def test_canonical_frame_properties():
    rng = np.random.default_rng(0)
    gravity = np.array([0.0, 0.0, -9.81])  # MPS world: Z up
    # A camera looking forward and 20 degrees down, yawed 70 degrees, 1.6 m up.
    # Camera axes in the world: X right = -world Y, Y down = -world Z, Z forward = world X.
    level = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    cam_R = Rotation.from_euler("Z", 70, degrees=True).as_matrix() @ level
    cam_R = cam_R @ Rotation.from_euler("x", -20, degrees=True).as_matrix()
    poses = make_T(np.repeat(cam_R[None], 5, 0), rng.normal(size=(5, 3)) + [0, 0, 1.6])
    canon_T_cam, w_T_c = to_canonical(poses, anchor=3, gravity_world=gravity)
    R = w_T_c[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    # Y against gravity, so gravity is perpendicular to the ground plane (X, Z).
    assert np.allclose(R[:, 1], [0, 0, 1])
    assert abs(R[:, 0] @ gravity) < 1e-12 and abs(R[:, 2] @ gravity) < 1e-12
    # The anchor pose has zero translation and zero heading in the canonical frame.
    anchor = canon_T_cam[3]
    assert np.allclose(anchor[:3, 3], 0)
    view = anchor[:3, 2]
    assert abs(view[0]) < 1e-12 and view[2] > 0  # looking along +Z, no X component
    # X = Y x Z points left of the viewing direction.
    cam_right_world = poses[3, :3, 0]
    assert R[:, 0] @ cam_right_world < 0
    h = poses_to_9d(canon_T_cam)
    assert h.shape == (5, 9) and np.allclose(h[3, :3], 0)


def test_heading_undefined_raises():
    T = np.eye(4)  # camera Z along world Z: looking straight up
    with pytest.raises(ValueError, match="heading"):
        world_T_canon(T, np.array([0, 0, -9.81]))
