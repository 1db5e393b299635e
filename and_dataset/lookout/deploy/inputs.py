"""Checks of what a caller hands the deployment API (``LookOutPredictor``, ``and-train
predict``): each value finite and in its range, or an ``AndError`` naming the argument."""

from __future__ import annotations

import math

import numpy as np

from and_dataset.core.errors import AndError
from and_dataset.sources.mps import MAX_GRAVITY, MAX_WORLD_M  # the bounds MPS is read with

MAX_STEP_S = 3600  # the largest clip step: T1 frames an hour apart are no clip
MAX_T_NS = 2**62  # frame times (ns): future times t + T2 * step stay inside int64
FOCAL_RANGE = 1000.0  # focal lengths within side/1000..side*1000, as and-build validate
RIGID_TOL = 1e-4  # |R^T R - I| of a rotation stored as float64


def _number(value, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        raise AndError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise AndError(f"{name} must be finite, got {value!r}")
    return x


def check_step_s(step_s) -> float:
    x = _number(step_s, "step_s")
    if not 0 < x <= MAX_STEP_S:
        raise AndError(f"step_s must be in (0, {MAX_STEP_S}] s, got {step_s!r}")
    return x


def check_tolerance_s(tolerance_s, step_s: float) -> float:
    """A clip frame may be this far from its slot: 0 up to half the step (beyond it two
    slots would share a frame)."""
    x = _number(tolerance_s, "tolerance_s")
    if not 0 <= x <= step_s / 2:
        raise AndError(f"tolerance_s must be in [0, step_s / 2 = {step_s / 2:g}] s, got {x!r}")
    return x


def check_command_steps(steps, T2: int) -> int:
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or not 1 <= steps <= T2:
        raise AndError(f"command_steps must be a whole number in 1..{T2}, got {steps!r}")
    return int(steps)


def check_vector(value, name: str, bound: float, nonzero: bool = False) -> np.ndarray:
    """A finite (3,) vector with every coordinate within ``bound`` (not all zero when
    ``nonzero``)."""
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        v = None
    if v is None or v.shape != (3,) or not np.isfinite(v).all() or np.abs(v).max() > bound:
        shape = None if v is None else v.shape
        raise AndError(
            f"{name} must be 3 finite numbers within {bound:g} of 0, got {value!r} (shape {shape})"
        )
    if nonzero and not np.abs(v).max() > 0:
        raise AndError(f"{name} must not be zero (it gives the world's down direction)")
    return v


def check_gravity(value, name: str = "gravity_world") -> np.ndarray:
    return check_vector(value, name, MAX_GRAVITY, nonzero=True)


def check_goal(value, name: str = "goal_world") -> np.ndarray:
    return check_vector(value, f"{name} (metres)", MAX_WORLD_M)


def check_t_ns(t_ns, source) -> int:
    if isinstance(t_ns, bool) or not isinstance(t_ns, int | np.integer) or abs(t_ns) > MAX_T_NS:
        raise AndError(f"t_ns must be a whole number of ns within +-2**62, got {t_ns!r}", source)
    return int(t_ns)


def check_pose(world_T_camera, source) -> np.ndarray:
    """A finite rigid (4, 4) pose within MAX_WORLD_M of the origin."""
    try:
        P = np.asarray(world_T_camera, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        P = np.zeros(0)
    ok = P.shape == (4, 4) and bool(np.isfinite(P).all())
    if ok:
        R = P[:3, :3]
        ok = (
            np.abs(P[:3, 3]).max() <= MAX_WORLD_M
            and np.abs(R.T @ R - np.eye(3)).max() < RIGID_TOL
            and np.abs(P[3] - [0.0, 0.0, 0.0, 1.0]).max() < 1e-9
        )
    if not ok:
        raise AndError(
            f"world_T_camera must be a finite rigid (4, 4) pose within {MAX_WORLD_M:g} m of "
            f"the origin, got shape {P.shape}",
            source,
        )
    return P


def check_K(K, width: int, height: int, source) -> np.ndarray:
    """A pinhole a width x height frame can have (focal lengths within side/FOCAL_RANGE ..
    side * FOCAL_RANGE, principal point inside the frame, no skew)."""
    try:
        M = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        M = np.zeros(0)
    side = max(width, height)
    ok = M.shape == (3, 3) and bool(np.isfinite(M).all())
    if ok:
        fx, fy, cx, cy = M[0, 0], M[1, 1], M[0, 2], M[1, 2]
        ok = (
            side / FOCAL_RANGE <= min(fx, fy)
            and max(fx, fy) <= side * FOCAL_RANGE
            and -0.5 <= cx <= width - 0.5
            and -0.5 <= cy <= height - 0.5
            and max(abs(M[0, 1]), abs(M[1, 0])) < 1e-9
            and list(M[2]) == [0.0, 0.0, 1.0]
        )
    if not ok:
        raise AndError(
            f"K must be the (3, 3) pinhole of the {width}x{height} frame (focal lengths "
            f"within side/{FOCAL_RANGE:g}..side*{FOCAL_RANGE:g}, principal point inside, "
            f"no skew), got {np.array2string(M.ravel(), precision=3)}",
            source,
        )
    return M


def check_device(device):
    """``device`` as a torch device this machine has (cpu, cuda[:N] with CUDA, mps)."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError) as exc:
        raise AndError(f"device {device!r} is not a torch device (cpu, cuda, cuda:N, mps)") from exc
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise AndError(f"device {device!r}: CUDA is not available on this machine")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            n = torch.cuda.device_count()
            raise AndError(f"device {device!r}: this machine has {n} CUDA devices")
    elif dev.type == "mps":
        if not torch.backends.mps.is_available():
            raise AndError(f"device {device!r}: MPS is not available on this machine")
    elif dev.type != "cpu":
        raise AndError(f"device {device!r}: use cpu, cuda, cuda:N or mps")
    return dev
