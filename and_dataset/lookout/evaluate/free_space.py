"""Free space the walker saw: points of the cloud that its past cameras looked through.

A past frame with a depth map says that along each pixel's ray the space is empty up to the
depth stored there. A point of the cloud that projects into the frame well in front of that
depth lies in space the walker saw empty: it is noise of the reconstruction (a point
floating in front of its surface), unless another past frame sees it on a surface (its depth
there matches the map). ``A*`` leaves such points out of its grid (``astar.obstacles``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from and_dataset.geometry.camera import Pinhole
from and_dataset.geometry.se3 import inverse, transform_points

MIN_DEPTH_M = 0.05  # points nearer the camera than this are not judged by that view


@dataclass(frozen=True)
class View:
    """One past frame: its pinhole, ``canon_T_camera`` (4, 4) and depth (H, W) metres (0 =
    no depth at that pixel)."""

    pin: Pinhole
    canon_T_camera: np.ndarray
    depth_m: np.ndarray


def seen_through(
    xyz_canon: np.ndarray, views: list[View], tol_m: float = 0.15, rel_tol: float = 0.1
) -> np.ndarray:
    """(N,) bool: points (N, 3) that some view sees through (in front of its depth by more
    than ``max(tol_m, rel_tol x depth)``) and no view sees on a surface (depth within it)."""
    xyz_canon = np.asarray(xyz_canon, dtype=np.float64).reshape(-1, 3)
    through = np.zeros(len(xyz_canon), bool)
    on_surface = np.zeros(len(xyz_canon), bool)
    for view in views:
        cam = transform_points(inverse(view.canon_T_camera), xyz_canon)
        z = cam[:, 2]
        front = np.flatnonzero(z > MIN_DEPTH_M)
        if not len(front):
            continue
        uv = np.round(view.pin.project(cam[front])).astype(np.int64)
        h, w = view.depth_m.shape
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        idx, uv = front[inside], uv[inside]
        d = view.depth_m[uv[:, 1], uv[:, 0]].astype(np.float64)
        valid = d > 0
        idx, d = idx[valid], d[valid]
        tol = np.maximum(tol_m, rel_tol * d)
        through[idx[z[idx] < d - tol]] = True
        on_surface[idx[np.abs(z[idx] - d) <= tol]] = True
    return through & ~on_surface


class PastViews:
    """The views of a clip's past frames from a dataset's stored frames and depth maps
    (none where the dataset stores no depth: ``has_depth`` False)."""

    def __init__(self, ds):
        from and_dataset.lookout.evaluate.people import frame_cameras
        from and_dataset.lookout.evaluate.stored_depth import StoredDepth

        self.depth = StoredDepth(ds)
        self.has_depth = self.depth.frames > 0
        self.cameras = frame_cameras(ds) if self.has_depth else {}

    def of(self, recording_id: str, frame_indices, canon_T_cameras: np.ndarray) -> list[View]:
        """Views of the frames (T1,) with their poses (T1, 4, 4) that have a depth map."""
        out = []
        for fi, pose in zip(frame_indices, canon_T_cameras, strict=True):
            if self.has_depth and self.depth.has(recording_id, int(fi)):
                pin = self.cameras[(recording_id, int(fi))][0]
                out.append(View(pin, pose, self.depth.read(recording_id, int(fi))))
        return out
