"""Baselines that need no training (paper section 5.1), in the clip's canonical frame.

Each takes the past poses ``canon_T_camera`` (T1, 4, 4) with their times and returns the
future poses (T2, 4, 4) at the future times. Rotations are extrapolated on SO(3) through
rotation vectors relative to the last past pose, which keeps them far from the rotation
vector's discontinuity at pi (the canonical camera itself is a half turn about Z).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from and_dataset.core.errors import AndError
from and_dataset.geometry.se3 import make_T
from and_dataset.lookout.evaluate.astar import AStarConfig, PathResult, plan, positions_along


def _seconds(t_ns: np.ndarray, t0_ns: int) -> np.ndarray:
    return (np.asarray(t_ns, dtype=np.int64) - int(t0_ns)) * 1e-9


def _check_past(past: np.ndarray, t_past_ns: np.ndarray, need: int) -> None:
    if past.ndim != 3 or past.shape[1:] != (4, 4) or len(past) != len(t_past_ns):
        raise AndError(f"past poses must be (T1, 4, 4) with T1 times, got {past.shape}")
    if len(past) < need:
        raise AndError(f"this baseline needs at least {need} past poses, got {len(past)}")
    if np.any(np.diff(np.asarray(t_past_ns, dtype=np.int64)) <= 0):
        raise AndError("past pose times must increase")


def const_vel(
    past: np.ndarray, t_past_ns: np.ndarray, t_future_ns: np.ndarray, twist: bool = False
) -> np.ndarray:
    """Constant velocity from the last two past steps (T1, 4, 4) -> (T2, 4, 4).

    Linear velocity in the canonical frame and angular velocity (the relative rotation of
    the last step, body frame), both held constant. ``twist=True`` holds the SE(3) body
    twist instead (a walker on a circle keeps turning with its heading).
    """
    _check_past(past, t_past_ns, 2)
    a, b = past[-2], past[-1]
    dt = _seconds(t_past_ns[-1], t_past_ns[-2])
    s = _seconds(t_future_ns, t_past_ns[-1]) / dt  # (T2,) steps of the last interval
    if twist:
        from scipy.linalg import expm, logm

        xi = np.real(logm(np.linalg.inv(a) @ b))  # 4, 4 in se(3)
        return np.stack([b @ np.real(expm(k * xi)) for k in s])
    w = Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).as_rotvec()  # per step, body frame
    R = b[:3, :3] @ Rotation.from_rotvec(s[:, None] * w).as_matrix()
    t = b[:3, 3] + s[:, None] * (b[:3, 3] - a[:3, 3])
    return make_T(R, t)


def _line_fit(x: np.ndarray, y: np.ndarray, x_new: np.ndarray) -> np.ndarray:
    """Least-squares line per column of ``y`` (N, D) over ``x`` (N,), evaluated at ``x_new``."""
    A = np.stack([np.ones_like(x), x], axis=1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)  # 2, D
    return np.stack([np.ones_like(x_new), x_new], axis=1) @ coef


def lin_ext(past: np.ndarray, t_past_ns: np.ndarray, t_future_ns: np.ndarray) -> np.ndarray:
    """Least-squares lines over the past translations and rotation vectors, extrapolated.

    Rotation vectors are of ``R_last^T R_k`` (relative to the last past pose); the future
    rotation is ``R_last exp(r(t))``.
    """
    _check_past(past, t_past_ns, 2)
    x = _seconds(t_past_ns, t_past_ns[-1])
    x_new = _seconds(t_future_ns, t_past_ns[-1])
    t = _line_fit(x, past[:, :3, 3], x_new)
    R_last = past[-1, :3, :3]
    r = Rotation.from_matrix(R_last.T[None] @ past[:, :3, :3]).as_rotvec()  # T1, 3
    R = R_last[None] @ Rotation.from_rotvec(_line_fit(x, r, x_new)).as_matrix()
    return make_T(R, t)


def gt_future(future: np.ndarray) -> np.ndarray:
    """The ground truth itself (the paper's GT row)."""
    return np.array(future, dtype=np.float64, copy=True)


def line_to_goal(
    past: np.ndarray, t_past_ns: np.ndarray, t_future_ns: np.ndarray, goal: np.ndarray
) -> np.ndarray:
    """Translations on the straight line from the head to the goal at a steady pace (the
    goal at the last future time), rotations by ``lin_ext``: (T2, 4, 4). What
    ``model.goal_prior = line`` starts from."""
    _check_past(past, t_past_ns, 2)
    start = past[-1, :3, 3]
    t = _seconds(t_future_ns, t_past_ns[-1])
    if t[-1] <= 0:
        raise AndError("future times must come after the last past time")
    poses = lin_ext(past, t_past_ns, t_future_ns)
    poses[:, :3, 3] = start + (t / t[-1])[:, None] * (np.asarray(goal, np.float64) - start)
    return poses


def astar_lin_ext(
    past: np.ndarray,
    t_past_ns: np.ndarray,
    t_future_ns: np.ndarray,
    goal: np.ndarray,
    xyz_canon: np.ndarray,
    cfg: AStarConfig | None = None,
    views: list | None = None,
) -> tuple[np.ndarray, PathResult]:
    """Translations by A* to the goal around the point cloud, rotations by ``lin_ext``.

    Returns ``(poses (T2, 4, 4), the plan)``; the past positions are where the body stood
    (``astar.plan``), and ``views`` (``free_space.View``) its past frames with depth.
    Positions are spaced evenly in time along the path (capped at
    ``cfg.max_speed_mps``); the height goes linearly from the head's to the goal's along the
    path. When the goal cannot be reached the straight line to it is used instead and the
    plan's ``reachable`` is False (the evaluator counts these clips).
    """
    cfg = cfg or AStarConfig()
    start = past[-1, :3, 3]
    horizon_s = _seconds(t_future_ns[-1], t_past_ns[-1])
    reach = None if cfg.max_speed_mps is None else cfg.max_speed_mps * horizon_s
    past_xz = past[:, :3, 3][:, [0, 2]]
    result = plan(xyz_canon, start[[0, 2]], goal[[0, 2]], cfg, past_xz, reach, views)
    path = result.xz if result.reachable else np.stack([start[[0, 2]], goal[[0, 2]]])
    xz, s = positions_along(path, _seconds(t_future_ns, t_past_ns[-1]), cfg.max_speed_mps)
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    frac = s / length if length > 0 else np.ones(len(xz))
    y = start[1] + frac * (goal[1] - start[1])
    poses = lin_ext(past, t_past_ns, t_future_ns)
    poses[:, :3, 3] = np.stack([xz[:, 0], y, xz[:, 1]], axis=1)
    return poses, result
