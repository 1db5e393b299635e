"""The 6D continuous rotation representation (Zhou et al. 2019), written once.

``r = [R[:, 0], R[:, 1]]``: the first two columns of R, concatenated; back by
Gram-Schmidt (third column = cross product). Works on NumPy arrays of shape (..., 3, 3)
and (..., 6); ``torch`` tensors use the same formulas in ``and_dataset.lookout``.
"""

from __future__ import annotations

import numpy as np


def matrix_to_6d(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6): first column, then second column."""
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def rotation_6d_to_matrix(r: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt; exact inverse of ``matrix_to_6d`` on rotations."""
    a1, a2 = r[..., 0:3], r[..., 3:6]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2 / np.linalg.norm(a2, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def poses_to_9d(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) -> (..., 9): ``[t | r6]`` as in the paper's ``h = [t | r]``."""
    return np.concatenate([T[..., :3, 3], matrix_to_6d(T[..., :3, :3])], axis=-1)


def geodesic_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of (..., 3, 3) matrices."""
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))
