"""SE(3) helpers on stacked 4x4 matrices; transforms are named ``a_T_b`` (b to a)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Stack rotations (..., 3, 3) and translations (..., 3) into (..., 4, 4)."""
    T = np.zeros(R.shape[:-2] + (4, 4), dtype=np.float64)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def inverse(a_T_b: np.ndarray) -> np.ndarray:
    """b_T_a for rigid a_T_b (..., 4, 4)."""
    R = a_T_b[..., :3, :3]
    t = a_T_b[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def transform_points(a_T_b: np.ndarray, xyz_b: np.ndarray) -> np.ndarray:
    """Map points (N, 3) in frame b to frame a."""
    return xyz_b @ a_T_b[:3, :3].T + a_T_b[:3, 3]


def interpolate_poses(
    t_ns: np.ndarray, world_T_device: np.ndarray, query_ns: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interpolate poses at ``query_ns`` on SE(3): linear translation, slerp rotation.

    Returns ``(world_T_device (Q,4,4), lo (Q,), inside (Q,))`` where ``lo`` is the index of the
    sample at or before each query and ``inside`` says whether the query lies within
    ``[t_ns[0], t_ns[-1]]``. Queries outside are clamped to the ends (and flagged).
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    query_ns = np.asarray(query_ns, dtype=np.int64)
    inside = (query_ns >= t_ns[0]) & (query_ns <= t_ns[-1])
    hi = np.clip(np.searchsorted(t_ns, query_ns, side="left"), 1, len(t_ns) - 1)
    lo = hi - 1
    exact_hi = t_ns[hi] == query_ns
    span = (t_ns[hi] - t_ns[lo]).astype(np.float64)
    alpha = np.clip((query_ns - t_ns[lo]).astype(np.float64) / span, 0.0, 1.0)
    alpha[exact_hi] = 1.0

    R_lo = Rotation.from_matrix(world_T_device[lo, :3, :3])
    R_hi = Rotation.from_matrix(world_T_device[hi, :3, :3])
    # Slerp per pair: R_lo * exp(alpha * log(R_lo^-1 R_hi)).
    delta = (R_lo.inv() * R_hi).as_rotvec()
    R = R_lo * Rotation.from_rotvec(delta * alpha[:, None])
    t = (1.0 - alpha)[:, None] * world_T_device[lo, :3, 3] + alpha[:, None] * world_T_device[
        hi, :3, 3
    ]
    out = make_T(R.as_matrix(), t)
    # Keep samples bit-exact where a query hits one.
    out[exact_hi] = world_T_device[hi[exact_hi]]
    exact_lo = t_ns[lo] == query_ns
    out[exact_lo] = world_T_device[lo[exact_lo]]
    lo = np.where(exact_hi, hi, lo)
    return out, lo, inside
