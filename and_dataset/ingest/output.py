"""The finish phase of ingest: the tables and JSON files written once every frame is on
disk (frames.parquet, blur log, points.parquet, camera.json, manifest.json last)."""

from __future__ import annotations

import json
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from and_dataset.core.depth_png import DEPTH_FILE_COLUMN
from and_dataset.core.provenance import describe_file, tool_versions
from and_dataset.core.version import __version__
from and_dataset.geometry.camera import TURN_NAMES
from and_dataset.ingest.depth_undistort import write_ray_depth
from and_dataset.ingest.ingested import FORMAT, FORMAT_VERSION, MANIFEST


def write_outputs(plan, tmp: Path, jpeg_bytes: list[int], blurred, t_frames: float) -> None:
    """Everything but the frames, into the build folder ``tmp``; ``plan`` an
    ``ingest.IngestPlan``, ``jpeg_bytes`` and ``blurred`` (``BlurredFrame`` or None) per
    kept frame in frame order, ``t_frames`` the seconds the frames took."""
    cfg = plan.cfg
    depth_files = write_ray_depth(plan.rec.frames, plan.keep, plan, tmp)
    write_frames_table(
        tmp, plan.keep, plan.t_ns, plan.files, jpeg_bytes, plan.poses, plan.gaze, depth_files
    )
    if blurred is not None:  # plan.blur: the blur.fused.FusedBlur the frames went through
        plan.blur.write_log(tmp, plan.files, blurred, cfg.jpeg_quality)
    xyz = plan.points.xyz_world
    pq.write_table(
        pa.table({k: xyz[:, j] for j, k in enumerate(("x", "y", "z"))}), tmp / "points.parquet"
    )
    (tmp / "camera.json").write_text(json.dumps(camera_json(plan), indent=2))
    manifest = _manifest(plan, t_frames)
    (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2))


def camera_json(plan) -> dict:
    """camera.json: the stored pinhole, the upright turn, and the source calibration."""
    undistort, upright, calib, fisheye = plan.undistort, plan.upright, plan.calib, plan.fisheye
    return {
        **undistort.pinhole.to_dict(),
        "K": undistort.pinhole.K.tolist(),
        "device_T_camera": upright.device_T_camera.tolist(),
        "device_T_cpf": plan.rec.frames.device_T_cpf.tolist(),
        "camera_T_cpf": upright.camera_T_cpf.tolist(),
        "upright_turn_cw_deg": upright.turn_cw_deg,
        "orientation": _orientation(upright.turn_cw_deg),
        "rounding": plan.cfg.rounding,
        "decode": {
            "decoder": plan.decode.decoder,
            "scale": plan.decode.scale,
            **{k: v for k, v in plan.decode_choice.items() if k != "why"},
        },
        "valid_fraction": float(undistort.valid.mean()),
        "source": {
            **plan.calib_info,
            "label": calib.get_label(),
            "model": "FISHEYE624",
            "params": fisheye.params.tolist(),
            "width": fisheye.width,
            "height": fisheye.height,
            "valid_radius": fisheye.valid_radius,
            "max_solid_angle": fisheye.max_solid_angle,
            "device_T_camera": calib.get_transform_device_camera().to_matrix().tolist(),
        },
    }


def _orientation(turn_cw_deg: int) -> str:
    if turn_cw_deg == 0:
        return "upright (sensor image as recorded)"
    return f"upright (sensor image turned {TURN_NAMES[turn_cw_deg]})"


def write_frames_table(tmp, keep, t_ns, files, jpeg_bytes, poses, gaze, depth_files=None) -> None:
    """frames.parquet: one row per kept frame (``poses`` an ``ingest.FramePoses``;
    ``depth_files`` the ``depth_file`` column where the recording has depth)."""
    n = len(keep)
    cols = {
        "frame_index": pa.array(keep, pa.int64()),
        "t_ns": pa.array(t_ns, pa.int64()),
        "file": pa.array(files, pa.string()),
        "jpeg_bytes": pa.array(jpeg_bytes, pa.int64()),
        "pose_valid": pa.array(poses.pose_valid, pa.bool_()),
        "pose_dt_ns": pa.array(poses.pose_dt_ns, pa.int64()),
        "pose_quality": pa.array(poses.quality, pa.float64()),
        "world_T_camera": pa.FixedSizeListArray.from_arrays(
            pa.array(poses.world_T_camera.reshape(-1), pa.float64()), 16
        ),
        "gravity_world": pa.FixedSizeListArray.from_arrays(
            pa.array(poses.gravity_world.reshape(-1), pa.float64()), 3
        ),
    }
    if gaze is not None:
        for key, values in gaze.items():
            cols[key] = pa.array(values, pa.bool_() if key == "gaze_valid" else pa.float64())
    else:
        cols["gaze_valid"] = pa.array(np.zeros(n, bool), pa.bool_())
    if depth_files is not None:
        cols[DEPTH_FILE_COLUMN] = pa.array(depth_files, pa.string())
    pq.write_table(pa.table(cols), tmp / "frames.parquet")


def jsonable(obj):
    """``obj`` as it reads back from JSON (tuples become lists, ...)."""
    return json.loads(json.dumps(obj))


def _manifest(plan, t_frames: float) -> dict:
    rec, cfg, poses, gaze, keep = plan.rec, plan.cfg, plan.poses, plan.gaze, plan.keep
    traj = rec.trajectory
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": rec.name,
        "location": rec.location,
        "split": rec.split,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "tool": {"and_toolkit": __version__, "versions": tool_versions()},
        "parameters": jsonable(asdict(cfg)),
        "inputs": {role: describe_file(path) for role, path in rec.input_files.items()},
        "counts": {
            "frames_in_stream": int(rec.frames.stream_length),
            "frames_stored": int(len(keep)),
            "pose_valid": int(poses.pose_valid.sum()),
            "gaze_valid": int(gaze["gaze_valid"].sum()) if gaze is not None else 0,
            "trajectory_rows": int(traj.rows_total),
            "trajectory_rows_used": int(len(traj.t_ns)),
            "trajectory_rows_other_graphs": int(traj.rows_other_graphs),
            "points": plan.points.counts,
        },
        "trajectory": {
            "source": rec.pose_source,
            "graph_uid": traj.graph_uid,
            "t0_ns": int(traj.t_ns[0]),
            "t1_ns": int(traj.t_ns[-1]),
        },
        "seconds_frames": round(t_frames, 3),
        "complete": True,
    }
