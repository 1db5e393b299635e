"""An Aria Gen2 recording without MPS: poses from the glasses' own VIO and gaze from
their own eye tracking, read from the VRS through projectaria-tools (``ingest VRS
--on-device``).

Gen2 VRS files carry on-device perception streams: ``371-3 vio_high_frequency`` (open-
loop odometry poses, ~800 Hz), ``373-1 eyegaze``. The poses are open loop (drift is not
corrected, there is no map and no point cloud: what needs MPS's semidense points, the
static-collision labels and the point-cloud input, is empty for such a recording).

The on-device eye gaze gives a combined gaze ray from an origin near the eyes, not from
the CPF origin; its 3D gaze point (``spatial_gaze_point_in_cpf``) is turned into the
yaw, pitch and depth of the ray from the CPF origin, the convention MPS gaze and
``mps.get_eyegaze_point_at_depth`` use, so it is placed in the camera as MPS gaze is.
"""

from __future__ import annotations

from collections import Counter
from datetime import timedelta
from pathlib import Path

import numpy as np

from and_dataset.core.errors import InputError
from and_dataset.sources.recording import EyeGaze, PointCloud, Recording, Trajectory

VIO_STREAM = "371-3"  # vio_high_frequency
EYEGAZE_STREAM = "373-1"
POSE_SOURCE = "on-device VIO (open loop, no point cloud)"
_US = timedelta(microseconds=1)


def _records(provider, stream: str) -> int:
    from projectaria_tools.core.stream_id import StreamId

    streams = {str(s) for s in provider.get_all_streams()}
    return provider.get_num_data(StreamId(stream)) if stream in streams else 0


def read_vio(frames) -> Trajectory:
    """The on-device VIO poses (odometry frame as the world) of a VRS's ``371-3`` stream."""
    from projectaria_tools.core.stream_id import StreamId

    provider, sid = frames.provider, StreamId(VIO_STREAM)
    n = _records(provider, VIO_STREAM)
    if n == 0:
        raise InputError(
            f"no on-device VIO records (stream {VIO_STREAM} vio_high_frequency): --on-device "
            "needs an Aria Gen2 recording made with on-device VIO",
            frames.path,
        )
    poses = [provider.get_vio_high_freq_data_by_index(sid, i) for i in range(n)]
    t_ns = np.array([p.tracking_timestamp // _US * 1000 for p in poses], dtype=np.int64)
    order = np.argsort(t_ns, kind="stable")
    poses, t_ns = [poses[i] for i in order], t_ns[order]
    keep = np.concatenate([[True], np.diff(t_ns) > 0])  # repeated timestamps: the first
    poses, t_ns = [p for p, k in zip(poses, keep, strict=True) if k], t_ns[keep]
    sessions = Counter(p.session_uid for p in poses)
    session = sessions.most_common(1)[0][0]
    if len(sessions) > 1:
        raise InputError(
            f"on-device VIO restarted ({len(sessions)} sessions): its poses are in disjoint frames",
            frames.path,
        )
    world_T_device = np.stack([p.transform_odometry_device.to_matrix() for p in poses])
    gravity = np.array([p.gravity_odometry for p in poses], dtype=np.float64)
    quality = np.array([p.quality_score for p in poses], dtype=np.float64)
    if not (np.isfinite(world_T_device).all() and np.isfinite(gravity).all()):
        raise InputError("on-device VIO poses hold NaN or inf values", frames.path)
    return Trajectory(
        t_ns=t_ns,
        world_T_device=world_T_device,
        gravity_world=gravity,
        quality=quality,
        graph_uid=str(session),
        path=frames.path,
        rows_total=n,
        rows_other_graphs=0,
    )


def read_on_device_gaze(frames) -> EyeGaze | None:
    """The on-device eye gaze (``373-1``) as CPF-origin yaw, pitch, depth; None when the
    recording has none. Records without a valid 3D gaze point are NaN."""
    from projectaria_tools.core.stream_id import StreamId

    provider, sid = frames.provider, StreamId(EYEGAZE_STREAM)
    n = _records(provider, EYEGAZE_STREAM)
    if n == 0:
        return None
    gazes = [provider.get_eye_gaze_data_by_index(sid, i) for i in range(n)]
    t_ns = np.array([g.tracking_timestamp // _US * 1000 for g in gazes], dtype=np.int64)
    point = np.array([np.asarray(g.spatial_gaze_point_in_cpf, float).ravel() for g in gazes])
    valid = np.array([bool(g.spatial_gaze_point_valid) for g in gazes]) & (point[:, 2] > 0)
    yaw = np.where(valid, np.arctan2(point[:, 0], point[:, 2]), np.nan)
    pitch = np.where(valid, np.arctan2(point[:, 1], point[:, 2]), np.nan)
    depth = np.where(valid, np.linalg.norm(point, axis=1), np.nan)
    order = np.argsort(t_ns, kind="stable")
    return EyeGaze(t_ns[order], yaw[order], pitch[order], depth[order], frames.path)


def open_on_device_recording(
    vrs: Path, name: str | None = None, location: str = "", split: str | None = None
) -> Recording:
    """A Gen2 VRS as a Recording with on-device poses and gaze (no MPS, no points)."""
    from and_dataset.sources.vrs_mps import VrsFrames

    vrs = Path(vrs)
    frames = VrsFrames(vrs)
    empty = np.zeros((0, 3))
    return Recording(
        name=name or vrs.stem,
        frames=frames,
        trajectory=read_vio(frames),
        points=PointCloud(empty, np.zeros(0), np.zeros(0), vrs),
        eye_gaze=read_on_device_gaze(frames),
        location=location,
        split=split,
        input_files={"vrs": vrs},
        pose_source=POSE_SOURCE,
    )
