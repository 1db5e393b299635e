"""The paper's evaluation metrics (section 5), on NumPy arrays; definitions in docs/metrics.md.

Poses are ``canon_T_camera`` (..., 4, 4) in the clip's canonical frame. Errors are per
(clip, future step); the reported numbers average them over steps and clips. The
non-collision scores are percentages of predicted positions at least ``k`` cm from the
nearest obstacle point (static: the recording's filtered point cloud; dynamic: people).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from scipy.spatial import cKDTree

from and_dataset.core.errors import AndError

K_CM = (15, 25, 35)  # the paper's thresholds
ROT_FORMS = ("transpose", "paper-literal")
DYN_VARIANTS = ("distance", "depth")
DEFAULT_DYN_VARIANT = "distance"


def trans_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """L1 norm (sum over x, y, z) of the translation error: (..., 4, 4) x 2 -> (...)."""
    return np.abs(pred[..., :3, 3] - gt[..., :3, 3]).sum(axis=-1)


def rot_errors(pred: np.ndarray, gt: np.ndarray, form: str = "transpose") -> np.ndarray:
    """``||R^T R_hat - I||_1`` summed over the 9 entries: (..., 4, 4) x 2 -> (...).

    ``form="paper-literal"`` is the formula as printed in the paper, ``||R R_hat - I||_1``.
    """
    R, R_hat = gt[..., :3, :3], pred[..., :3, :3]
    if form == "transpose":
        M = np.swapaxes(R, -1, -2) @ R_hat
    elif form == "paper-literal":
        M = R @ R_hat
    else:
        raise AndError(f"unknown rotation error form {form!r} (one of {', '.join(ROT_FORMS)})")
    return np.abs(M - np.eye(3)).sum(axis=(-2, -1))


def canon_to_world(world_T_canon: np.ndarray, xyz_canon: np.ndarray) -> np.ndarray:
    """Positions (N, T, 3) of each clip's canonical frame to world, with (N, 4, 4)."""
    R, t = world_T_canon[:, None, :3, :3], world_T_canon[:, None, :3, 3]
    return np.einsum("ntij,ntj->nti", R, xyz_canon) + t


def nearest_distances(tree: cKDTree | None, xyz: np.ndarray) -> np.ndarray:
    """Distance (M,) from each query point (M, 3) to the nearest tree point (inf: none)."""
    if tree is None or tree.n == 0:
        return np.full(len(xyz), np.inf)
    d, _ = tree.query(xyz, k=1)
    return d


def min_depths(xyz_world: np.ndarray, world_T_cameras: np.ndarray, pin=None) -> np.ndarray:
    """Smallest depth (camera Z) of points (P, 3) in front of each camera pose (M, 4, 4) or
    (4, 4) -> (M,) or scalar; inf where none. With ``pin`` (a ``Pinhole``) only points that
    project inside its image count."""
    poses = np.asarray(world_T_cameras, dtype=np.float64)
    single = poses.ndim == 2
    poses = poses[None] if single else poses
    out = np.full(len(poses), np.inf)
    for m, P in enumerate(poses if len(xyz_world) else ()):
        xyz = (xyz_world - P[:3, 3]) @ P[:3, :3]  # camera frame
        xyz = xyz[xyz[:, 2] > 0]
        if pin is not None and len(xyz):
            uv = pin.project(xyz)
            inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= pin.width - 0.5)
            xyz = xyz[inside & (uv[:, 1] >= -0.5) & (uv[:, 1] <= pin.height - 0.5)]
        if len(xyz):
            out[m] = xyz[:, 2].min()
    return float(out[0]) if single else out


def non_collision(distances_m: np.ndarray, k_cm: float) -> float:
    """Percentage of distances at least ``k_cm`` centimetres (NaN: no measurement, skipped)."""
    d = np.asarray(distances_m, dtype=np.float64).ravel()
    d = d[~np.isnan(d)]
    if len(d) == 0:
        return float("nan")
    return float(100.0 * np.mean(d >= k_cm / 100.0))


def collision_scores(
    distances_m: np.ndarray, prefix: str, ks: Iterable[int] = K_CM
) -> dict[str, float]:
    """``{prefix_15: ..., prefix_25: ..., prefix_35: ..., prefix_avg: ...}`` in percent."""
    ks = tuple(ks)
    out = {f"{prefix}_{k}": non_collision(distances_m, k) for k in ks}
    out[f"{prefix}_avg"] = float(np.mean([out[f"{prefix}_{k}"] for k in ks]))
    return out


def summarize(
    trans: np.ndarray,
    rot: np.ndarray,
    static_m: np.ndarray,
    dynamic_m: np.ndarray | None,
    ks: Iterable[int] = K_CM,
) -> dict[str, float | int | None]:
    """One method's metrics from per-(clip, step) values (N, T2); ``dynamic_m`` None: no people."""
    ks = tuple(ks)
    out: dict[str, float | int | None] = {
        "L1_trans": float(np.mean(trans)),
        "L1_rot": float(np.mean(rot)),
    }
    out.update(collision_scores(static_m, "Col_stt", ks))
    if dynamic_m is None:
        out.update({f"Col_dyn_{k}": None for k in ks} | {"Col_dyn_avg": None})
    else:
        out.update(collision_scores(dynamic_m, "Col_dyn", ks))
    out["clips"] = int(trans.shape[0])
    return out
