"""The ``Recording`` every source produces and ingest consumes."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    """MPS closed-loop device trajectory (one ``graph_uid``), device time."""

    t_ns: np.ndarray  # (N,) int64, strictly increasing
    world_T_device: np.ndarray  # (N, 4, 4)
    gravity_world: np.ndarray  # (N, 3) m/s^2
    quality: np.ndarray  # (N,) MPS quality_score
    graph_uid: str
    path: Path
    rows_total: int  # rows in the file, all graphs
    rows_other_graphs: int  # rows dropped because they belong to another graph_uid
    graph_count: int = 1  # distinct graph_uid values in the file
    graph_changes: int = 0  # times graph_uid changes from one row to the next


@dataclass(frozen=True)
class PointCloud:
    """MPS semidense points in the world frame, with their uncertainties."""

    xyz_world: np.ndarray  # (M, 3) float64
    inv_dist_std: np.ndarray  # (M,)
    dist_std: np.ndarray  # (M,)
    path: Path


@dataclass(frozen=True)
class EyeGaze:
    """MPS eye gaze (CPF frame angles), device time."""

    t_ns: np.ndarray  # (G,) int64
    yaw: np.ndarray  # (G,) rad
    pitch: np.ndarray  # (G,) rad
    depth_m: np.ndarray  # (G,) NaN where unknown
    path: Path


class FrameSource(Protocol):
    """RGB frames of one recording, in sensor orientation (not upright)."""

    indices: np.ndarray  # (N,) int64 stream index of every frame the source holds
    t_ns: np.ndarray  # (N,) int64 device time of those frames
    stream_length: int  # frames in the stream (a source may hold only every n-th)
    calibration: object  # projectaria-tools CameraCalibration (Fisheye624) of camera-rgb
    device_T_cpf: np.ndarray  # (4, 4) central pupil frame (X left, Y up, Z forward) in device
    path: Path

    def decode(self, index: int, scale: int = 1, decoder: str = "projectaria") -> np.ndarray:
        """Frame ``index`` as (H, W, 3) uint8 RGB; ``decoder="jpeg"`` may decode it at
        1/``scale`` size (sources/jpeg.py), "projectaria" (the reference) at full size."""
        ...


@dataclass
class Recording:
    """One recording: frames, calibration and MPS outputs, before ingest."""

    name: str
    frames: FrameSource
    trajectory: Trajectory
    points: PointCloud
    eye_gaze: EyeGaze | None = None
    # (t_ns, CameraCalibration of camera-rgb at 1408 px) from MPS online calibration.
    online_calibrations: list[tuple[int, object]] | None = None
    location: str = ""
    split: str | None = None
    input_files: dict[str, Path] = field(default_factory=dict)
    # Where the poses come from: MPS's closed-loop trajectory, or the glasses' own VIO
    # (sources/on_device.py: open loop, no point cloud).
    pose_source: str = "mps closed loop"
