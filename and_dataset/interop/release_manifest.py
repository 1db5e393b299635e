"""What ``import-release`` writes about a session besides its frames: ``camera.json`` and
the ingested ``manifest.json`` (inputs with their hashes, counts, trajectory)."""

from __future__ import annotations

import time
from datetime import UTC, datetime

import numpy as np

from and_dataset.core.provenance import describe_file, sha256_bytes, tool_versions
from and_dataset.core.version import __version__
from and_dataset.geometry.camera import TURN_NAMES, Pinhole
from and_dataset.geometry.se3 import inverse
from and_dataset.ingest.ingested import FORMAT, FORMAT_VERSION
from and_dataset.interop.release_depth import depth_notes

UPSTREAM = "lookout-release"


def camera_json(session, pinhole: Pinhole, device_T_camera: np.ndarray, turn: int) -> dict:
    """camera.json of an imported session: its stored pinhole, upright turn and source."""
    camera_T_cpf = inverse(device_T_camera) @ session.device_T_cpf
    return {
        **pinhole.to_dict(),
        "K": pinhole.K.tolist(),
        "device_T_camera": device_T_camera.tolist(),
        "device_T_cpf": session.device_T_cpf.tolist(),
        "camera_T_cpf": camera_T_cpf.tolist(),
        "device_T_cpf_source": session.cpf_source,
        "upright_turn_cw_deg": turn,
        "orientation": "upright (as released)"
        if turn == 0
        else f"upright (released frames turned {TURN_NAMES[turn]} by --turn)",
        "valid_fraction": None,  # the release's frames are stored pinholes: not known here
        "source": {
            "format": UPSTREAM,
            "session": str(session.path.resolve()),
            "K": session.K.tolist(),
            "width": session.width,
            "height": session.height,
            "device_T_camera": session.device_T_camera.tolist(),
        },
    }


def session_manifest(session, location, split, params, poses, gaze, written, start) -> dict:
    """manifest.json of an imported session, as ingest writes one (docs/ingested.md)."""
    traj = session.trajectory
    inputs = {role: describe_file(p) for role, p in session.input_files.items()}
    listing = "".join(
        f"{f.png.name} {s}\n" for f, s in zip(session.frames, written.source_sha, strict=True)
    )
    inputs["frames"] = {
        "path": str((session.path / "rgb_data" / "undistorted_aa").resolve()),
        "files": len(session.frames),
        "sha256": sha256_bytes(listing.encode()),  # of "<png name> <sha256>" lines, in order
        "per_frame": "frames.parquet column source_sha256",
        "depth_files": sum(r is not None for r in written.depth_reads),  # _depth_metric.npy
    }
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": session.name,
        "location": location,
        "split": split,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "tool": {"and_toolkit": __version__, "versions": tool_versions()},
        "source": {"format": UPSTREAM, "blurred": f"blurred upstream: {UPSTREAM}"},
        "parameters": params,
        "inputs": inputs,
        "notes": [*session.notes, *depth_notes(written.depth_reads)],
        "counts": {
            "frames_in_stream": int(session.frame_index.max()) + 1,
            "frames_stored": len(session.frames),
            "pose_valid": int(poses.pose_valid.sum()),
            "gaze_valid": int(gaze["gaze_valid"].sum()) if gaze is not None else 0,
            "depth": sum(d is not None for d in written.depth_files),
            "trajectory_rows": int(traj.rows_total),
            "trajectory_rows_used": int(len(traj.t_ns)),
            "trajectory_rows_other_graphs": int(traj.rows_other_graphs),
            "points": {"xyz_world.npy": int(len(session.xyz_world))},
        },
        "trajectory": {
            "source": "lookout-release (mps closed loop)",
            "graph_uid": traj.graph_uid,
            "t0_ns": int(traj.t_ns[0]),
            "t1_ns": int(traj.t_ns[-1]),
        },
        "seconds_frames": round(time.perf_counter() - start, 3),
        "complete": True,
    }
