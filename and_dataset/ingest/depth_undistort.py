"""Fisheye ray depth to the stored pinhole's z-depth, for ingest of frame folders that carry
depth (``and-build synth``: ``rgb/depth/NNNNNN.png``, the exact hit distance of each
fisheye pixel centre's ray).

Each stored pixel takes the fisheye pixel nearest to where its own ray lands (the grid the
RGB is resampled from), and that pixel's distance becomes z in the stored camera:
``z = distance * ray_z`` with ``ray`` the unit ray of that fisheye pixel centre, expressed
in the stored camera (the fisheye and the pinhole share the optical centre, so this is a
rotation). Every value is thus the exact z of a surface point the source saw, never a
blend across an edge; the point is the one seen at most half a fisheye pixel from the
stored pixel's centre. Pixels outside the fisheye's valid area get 0 (no depth).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from and_dataset.core.depth_png import DEPTH_DIR, encode_depth_png
from and_dataset.geometry.camera import Fisheye624, Pinhole, turn_image


class RayDepthToPinhole:
    """The nearest-pixel map from a full-size Fisheye624 to ``target`` (the pinhole in the
    sensor's orientation), then turned ``turn_cw_deg`` as ingest turns the frames."""

    def __init__(self, source: Fisheye624, target: Pinhole, turn_cw_deg: int = 0):
        rays = target.rays().reshape(-1, 3)
        uv = source.project(rays)
        valid = source.visible(rays, uv)
        iuv = np.floor(uv + 0.5)
        valid &= (iuv[:, 0] >= 0) & (iuv[:, 0] <= source.width - 1)
        valid &= (iuv[:, 1] >= 0) & (iuv[:, 1] <= source.height - 1)
        iuv = np.where(valid[:, None], iuv, 0).astype(np.int64)
        flat = iuv[:, 1] * source.width + iuv[:, 0]
        # Each source pixel once (many output pixels share one when the source is coarser);
        # Newton has converged to 1e-15 by 6 iterations on the Gen1 and Gen2 calibrations.
        pixels, which = np.unique(flat, return_inverse=True)
        uv_src = np.stack([pixels % source.width, pixels // source.width], 1)
        src_rays = source.unproject(uv_src.astype(np.float64), iterations=8)
        cos_z = (src_rays[:, 2] / np.linalg.norm(src_rays, axis=1))[which.ravel()]
        shape = (target.height, target.width)
        self.source_size = (source.width, source.height)
        flat = flat.reshape(shape)
        self.flat = np.ascontiguousarray(turn_image(flat, turn_cw_deg))
        z_per_m = np.where(valid, cos_z, 0.0).reshape(shape)
        self.z_per_m = np.ascontiguousarray(turn_image(z_per_m, turn_cw_deg))

    def apply(self, ray_depth_m: np.ndarray) -> np.ndarray:
        """(H_src, W_src) ray distance (0 = nothing) to (H, W) z-depth of the stored frame."""
        w, h = self.source_size
        if ray_depth_m.shape != (h, w):
            raise ValueError(f"ray depth is {ray_depth_m.shape}, the source is {(h, w)}")
        return ray_depth_m.ravel()[self.flat] * self.z_per_m


def write_ray_depth(frames, keep: np.ndarray, plan, tmp: Path) -> list[str] | None:
    """Write ``depth/NNNNNN.png`` (z-depth in the stored camera) for every kept frame of a
    frame source with ray depth (``frames.has_ray_depth``); the ``depth_file`` column, or
    None when the source has no depth."""
    if not getattr(frames, "has_ray_depth", False):
        return None
    to_pinhole = RayDepthToPinhole(
        plan.fisheye, plan.upright.sensor_target, plan.upright.turn_cw_deg
    )
    (tmp / DEPTH_DIR).mkdir(exist_ok=True)
    files = []
    for index in np.asarray(keep).tolist():
        rel = f"{DEPTH_DIR}/{int(index):06d}.png"
        (tmp / rel).write_bytes(encode_depth_png(to_pinhole.apply(frames.ray_depth(index))))
        files.append(rel)
    return files
