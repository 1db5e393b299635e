"""MPS eye gaze (yaw, pitch, depth in the CPF) as a ray and a pixel of a camera.

projectaria-tools' convention (``mps.get_unit_vector_from_yaw_pitch``,
``mps.get_eyegaze_point_at_depth``): the gaze direction in the CPF is
``normalise(tan yaw, tan pitch, 1)`` and the gaze point at depth d is d times it.
"""

from __future__ import annotations

import numpy as np

DEFAULT_DEPTH_M = 1.0  # where MPS has no depth, as projectaria's get_gaze_vector_reprojection


def gaze_dir_cpf(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(N,) yaw, pitch (rad) -> (N, 3) unit gaze directions in the CPF."""
    v = np.stack([np.tan(yaw), np.tan(pitch), np.ones_like(yaw)], axis=-1)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def gaze_in_camera(
    yaw: np.ndarray,
    pitch: np.ndarray,
    depth_m: np.ndarray,
    camera_T_cpf: np.ndarray,
    K: np.ndarray,
    default_depth_m: float = DEFAULT_DEPTH_M,
) -> tuple[np.ndarray, np.ndarray]:
    """Unit direction (N, 3) from the camera centre to the gaze point, and its pixel (N, 2)
    through ``K`` (N, 3, 3); NaN where the gaze is unknown or the point is behind the camera.

    The gaze point is at its MPS depth, ``default_depth_m`` where that is unknown;
    ``camera_T_cpf`` is (N, 4, 4) or (4, 4)."""
    depth = np.where(np.isfinite(depth_m), depth_m, default_depth_m)
    xyz_cpf = gaze_dir_cpf(yaw, pitch) * depth[:, None]  # N, 3
    C = np.broadcast_to(camera_T_cpf, (len(xyz_cpf), 4, 4))
    xyz_cam = np.einsum("nij,nj->ni", C[:, :3, :3], xyz_cpf) + C[:, :3, 3]
    norm = np.linalg.norm(xyz_cam, axis=-1, keepdims=True)
    dir_cam = xyz_cam / np.where(norm > 0, norm, np.nan)
    uvw = np.einsum("nij,nj->ni", K, xyz_cam)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:3]
    uv[~(xyz_cam[:, 2] > 0)] = np.nan
    return dir_cam, uv
