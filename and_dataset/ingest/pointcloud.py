"""Point-cloud filtering: MPS confidence thresholds, open3d outlier removal, voxel grid."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from and_dataset.core.errors import AndError, InputError
from and_dataset.core.shared_libs import load_openvino_tbb
from and_dataset.sources.mps import MAX_WORLD_M
from and_dataset.sources.recording import PointCloud


@dataclass(frozen=True)
class PointFilterConfig:
    """Defaults: projectaria-tools' ``filter_points_from_confidence`` and open3d's usual SOR."""

    max_inv_dist_std: float = 0.001
    max_dist_std: float = 0.05
    sor_neighbors: int = 20  # 0 disables statistical outlier removal
    sor_std_ratio: float = 2.0
    voxel_m: float = 0.0  # 0 keeps every point

    def check(self) -> None:
        """Refuse thresholds no filter can use (named by their ingest options)."""
        for option, value in (
            ("--max-inv-dist-std", self.max_inv_dist_std),
            ("--max-dist-std", self.max_dist_std),
            ("--sor-std-ratio", self.sor_std_ratio),
        ):
            if not value > 0:
                raise AndError(f"{option} must be positive, got {value}")
        if self.sor_neighbors < 0 or self.voxel_m < 0:
            bad = ("--sor-neighbors", self.sor_neighbors)
            bad = bad if self.sor_neighbors < 0 else ("--voxel", self.voxel_m)
            raise AndError(f"{bad[0]} must be 0 (off) or positive, got {bad[1]}")


@dataclass(frozen=True)
class FilteredPoints:
    xyz_world: np.ndarray  # (M, 3) float32
    counts: dict[str, int]  # points before and after each filter


def import_open3d():
    """open3d, imported on first use (0.6 s); its one system dependency named if missing.
    OpenVINO's oneTBB is loaded first where it is installed (see core.shared_libs)."""
    load_openvino_tbb()
    try:
        import open3d
    except ImportError as exc:
        if "libusb" in str(exc):
            raise AndError(
                "open3d needs the system library libusb-1.0: apt-get install libusb-1.0-0"
            ) from exc
        raise
    return open3d


def confidence_mask(points: PointCloud, cfg: PointFilterConfig) -> np.ndarray:
    """Same rule as projectaria-tools' ``filter_points_from_confidence`` (both std below)."""
    return (points.inv_dist_std <= cfg.max_inv_dist_std) & (points.dist_std <= cfg.max_dist_std)


def filter_points(points: PointCloud, cfg: PointFilterConfig) -> FilteredPoints:
    """Confidence filter, then statistical outlier removal, then optional voxel down-sampling.
    Points that are not finite or lie past MAX_WORLD_M are refused, naming the points file:
    stored as float32, 1e308 would become inf."""
    with np.errstate(invalid="ignore"):
        far = ~(np.abs(points.xyz_world) <= MAX_WORLD_M).all(axis=1)
    if far.any():
        raise InputError(
            f"{int(far.sum())} points are not finite or lie more than {MAX_WORLD_M:g} m from "
            "the world origin",
            points.path,
        )
    o3d = import_open3d()

    counts = {"input": len(points.xyz_world)}
    xyz = points.xyz_world[confidence_mask(points, cfg)]
    counts["after_confidence"] = len(xyz)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    if cfg.sor_neighbors > 0 and len(xyz) > cfg.sor_neighbors:
        cloud, _ = cloud.remove_statistical_outlier(
            nb_neighbors=cfg.sor_neighbors, std_ratio=cfg.sor_std_ratio
        )
    counts["after_outliers"] = len(cloud.points)
    if cfg.voxel_m > 0:
        cloud = cloud.voxel_down_sample(cfg.voxel_m)
    counts["after_voxel"] = len(cloud.points)
    return FilteredPoints(np.asarray(cloud.points, dtype=np.float32), counts)
