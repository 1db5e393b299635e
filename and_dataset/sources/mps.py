"""Read an MPS output folder with projectaria-tools' MPS readers."""

from __future__ import annotations

import gzip
from collections import Counter
from datetime import timedelta
from pathlib import Path

import numpy as np
from projectaria_tools.core import mps

from and_dataset.core.errors import InputError
from and_dataset.core.native_log import capture_native_stderr
from and_dataset.core.untrusted import check_regular
from and_dataset.sources.recording import EyeGaze, PointCloud, Trajectory

TRAJECTORY = "closed_loop_trajectory.csv"
POINTS = ("semidense_points.csv.gz", "global_points.csv.gz")
ONLINE_CALIBRATION = "online_calibration.jsonl"
EYE_GAZE = ("general_eye_gaze.csv", "generalized_eye_gaze.csv")
_US = timedelta(microseconds=1)
# A walk's poses and points stay within 1000 km of its world origin, and gravity is ~9.8
# m/s^2: a row past these is damaged, not a place (the ingested recording's reader holds
# frames.parquet to the same bounds).
MAX_WORLD_M = 1e6
MAX_GRAVITY = 1e3


def _find(root: Path, names: tuple[str, ...], subdirs: tuple[str, ...]) -> Path | None:
    """The first of ``names`` in ``subdirs`` of ``root``; one there that is not a regular
    file (a FIFO, which would block its reader, a folder) is refused by name."""
    for sub in subdirs:
        for name in names:
            path = root / sub / name if sub else root / name
            if path.exists():
                check_regular(path)
                return path
    return None


def find_mps_files(root: Path) -> dict[str, Path | None]:
    """Locate the MPS files under ``root`` (``slam/``, ``trajectory/``, or ``root`` itself)."""
    root = Path(root)
    if root.is_file():
        raise InputError("is a file, not an MPS folder (slam/, eye_gaze/)", root)
    if not root.is_dir():
        raise InputError("MPS folder not found", root)
    slam = ("slam", "trajectory", "")
    found = {
        "trajectory": _find(root, (TRAJECTORY,), slam),
        "points": _find(root, POINTS, slam),
        "online_calibration": _find(root, (ONLINE_CALIBRATION,), slam),
        "eye_gaze": _find(root, EYE_GAZE, ("eye_gaze", "")),
    }
    if found["trajectory"] is None:
        raise InputError(f"no {TRAJECTORY} in slam/, trajectory/ or the folder itself", root)
    if found["points"] is None:
        raise InputError(f"no {' or '.join(POINTS)} in slam/, trajectory/ or the folder", root)
    return found


def count_data_rows(path: Path, header: bool = True) -> int:
    """Lines (after the header of a CSV) of a text file, ``.gz`` too, without parsing them."""
    opener = gzip.open if path.suffix == ".gz" else open
    lines, last = 0, b"\n"
    with opener(path, "rb") as fh:
        while block := fh.read(1 << 22):
            lines += block.count(b"\n")
            last = block[-1:]
    return lines + (last != b"\n") - int(header)


def _check_complete_read(path: Path, rows: int, log, header: bool = True) -> None:
    """projectaria-tools' readers stop at the first bad row and return what came before."""
    expected = count_data_rows(path, header)
    if rows != expected:
        raise InputError(
            f"the MPS reader stopped after {rows} of {expected} rows: {_reader_error(path, log)}",
            path,
        )


def _reader_error(path: Path, log) -> str:
    lines = log.lines("Failed", "ERROR", "Error", "error")
    return lines[-1] if lines else "the projectaria-tools reader returned no rows"


def _read_rows(reader, path: Path, what: str, header: bool = True) -> list:
    """Every row ``reader`` gives for ``path``; refuses an empty or partial read."""
    try:
        with capture_native_stderr() as log:
            rows = reader(str(path))
    except RuntimeError as exc:  # the JSON readers raise (nlohmann's parse / type errors)
        raise InputError(f"cannot read {what}: {exc}", path) from exc
    if not rows:
        raise InputError(f"cannot read {what}: {_reader_error(path, log)}", path)
    _check_complete_read(path, len(rows), log, header)
    return rows


def read_trajectory(path: Path) -> Trajectory:
    """The closed-loop trajectory; keeps the graph with the most rows (worlds are disjoint)."""
    path = Path(path)
    poses = _read_rows(mps.read_closed_loop_trajectory, path, "closed-loop trajectory")
    uids = [p.graph_uid for p in poses]
    graphs = Counter(uids)
    graph_uid = graphs.most_common(1)[0][0]
    rows = np.flatnonzero([u == graph_uid for u in uids])  # data rows of the kept graph
    kept = [poses[i] for i in rows]
    try:
        t_ns = np.array([p.tracking_timestamp // _US * 1000 for p in kept], dtype=np.int64)
    except OverflowError as exc:
        raise InputError("trajectory timestamps are out of the 64-bit range", path) from exc
    world_T_device = np.stack([p.transform_world_device.to_matrix() for p in kept])
    gravity = np.array([p.gravity_world for p in kept], dtype=np.float64)
    quality = np.array([p.quality_score for p in kept], dtype=np.float64)
    bad = ~(np.isfinite(world_T_device).all(axis=(1, 2)) & np.isfinite(gravity).all(axis=1))
    if bad.any():
        raise InputError(f"{bad.sum()} trajectory rows hold NaN or inf values", path)
    _refuse_rows(
        np.abs(world_T_device[:, :3, 3]).max(axis=1) > MAX_WORLD_M,
        rows,
        f"trajectory rows place the device more than {MAX_WORLD_M:g} m from the world origin",
        path,
    )
    _refuse_rows(
        np.abs(gravity).max(axis=1) >= MAX_GRAVITY,
        rows,
        f"trajectory rows hold a gravity of {MAX_GRAVITY:g} m/s^2 or more",
        path,
    )
    if np.any(np.diff(t_ns) <= 0):
        raise InputError("trajectory timestamps are not strictly increasing", path)
    return Trajectory(
        t_ns=t_ns,
        world_T_device=world_T_device,
        gravity_world=gravity,
        quality=quality,
        graph_uid=str(graph_uid),
        path=path,
        rows_total=len(poses),
        rows_other_graphs=len(poses) - len(kept),
        graph_count=len(graphs),
        graph_changes=sum(a != b for a, b in zip(uids, uids[1:], strict=False)),
    )


def _refuse_rows(bad: np.ndarray, rows: np.ndarray, what: str, path: Path) -> None:
    """Refuse the file where any ``bad`` row is (``rows``: their data row numbers, 0 the
    row after the header), naming how many and the first one's line of the file."""
    if bad.any():
        line = int(rows[np.flatnonzero(bad)[0]]) + 2
        raise InputError(f"{int(bad.sum())} {what} (the first on line {line})", path)


def read_points(path: Path, graph_uid: str | None = None) -> PointCloud:
    """Semidense / global points; only those of ``graph_uid`` when given."""
    path = Path(path)
    points = _read_rows(mps.read_global_point_cloud, path, "point cloud")
    rows = np.arange(len(points))
    if graph_uid is not None:
        rows = np.flatnonzero([p.graph_uid == graph_uid for p in points])
        points = [points[i] for i in rows]
        if not points:
            raise InputError(f"no point belongs to the trajectory's graph {graph_uid}", path)
    xyz = np.array([p.position_world for p in points], dtype=np.float64)
    inv = np.array([p.inverse_distance_std for p in points], dtype=np.float64)
    dist = np.array([p.distance_std for p in points], dtype=np.float64)
    finite = np.isfinite(xyz).all(axis=1) & np.isfinite(inv) & np.isfinite(dist)
    if not finite.all():
        raise InputError(f"{(~finite).sum()} points hold NaN or inf values", path)
    _refuse_rows(
        np.abs(xyz).max(axis=1, initial=0.0) > MAX_WORLD_M,
        rows,
        f"points lie more than {MAX_WORLD_M:g} m from the world origin",
        path,
    )
    return PointCloud(xyz_world=xyz, inv_dist_std=inv, dist_std=dist, path=path)


def read_eye_gaze(path: Path) -> EyeGaze:
    """MPS eye gaze; depth 0 (unknown) becomes NaN."""
    path = Path(path)
    gazes = _read_rows(mps.read_eyegaze, path, "eye gaze")
    depth = np.array([g.depth for g in gazes], dtype=np.float64)
    depth[~(depth > 0)] = np.nan
    return EyeGaze(
        t_ns=np.array([g.tracking_timestamp // _US * 1000 for g in gazes], dtype=np.int64),
        yaw=np.array([g.yaw for g in gazes], dtype=np.float64),
        pitch=np.array([g.pitch for g in gazes], dtype=np.float64),
        depth_m=depth,
        path=path,
    )


def read_online_rgb_calibrations(
    path: Path, size: tuple[int, int] | int = (1408, 1408)
) -> list[tuple[int, object]]:
    """``(t_ns, camera-rgb CameraCalibration)`` per online-calibration row, at the RGB
    stream's ``size`` (W, H).

    MPS stores camera-rgb at the sensor's full size. Gen1: 2880 px, brought to a 1408 px
    stream with projectaria-tools' ``rescale(1408, 0.5, offset 32)``, not a plain scale
    (ARIA_NOTES); Gen2: 4032x3024, brought to a 2016x1512 stream by ``rescale(size,
    W / 4032)`` as projectaria's VRS data provider does with the factory calibration.
    """
    path = Path(path)
    w, h = (size, size) if isinstance(size, int) else size
    rows = _read_rows(mps.read_online_calibration, path, "online calibration", header=False)
    out = []
    for row in rows:
        calib = row.get_camera_calib("camera-rgb")
        if calib is None:
            continue
        cw, ch = (int(x) for x in calib.get_image_size())
        if (cw, ch) == (w, h):
            pass
        elif (cw, ch) == (2880, 2880) and (w, h) == (1408, 1408):
            calib = calib.rescale(np.array([1408, 1408]), 0.5, np.array([32.0, 32.0]))
        elif w < cw and cw * h == ch * w:  # the same sensor read out at a lower resolution
            calib = calib.rescale(np.array([w, h]), w / cw)
        else:
            raise InputError(
                f"online camera-rgb calibration is {cw}x{ch} px, frames {w}x{h}: no known "
                "rescaling between them",
                path,
            )
        out.append((int(row.tracking_timestamp // _US * 1000), calib))
    if not out:
        raise InputError("online calibration has no camera-rgb entry", path)
    return out


def assemble_recording(
    name: str,
    frames,
    mps_root: Path,
    location: str = "",
    split: str | None = None,
    online_calibration: bool = False,
    extra_inputs: dict[str, Path] | None = None,
):
    """A ``Recording`` from any frame source plus the MPS folder ``mps_root``."""
    from and_dataset.sources.recording import Recording

    files = find_mps_files(mps_root)
    trajectory = read_trajectory(files["trajectory"])
    points = read_points(files["points"], trajectory.graph_uid)
    gaze = read_eye_gaze(files["eye_gaze"]) if files["eye_gaze"] is not None else None
    online = None
    if online_calibration:
        if files["online_calibration"] is None:
            raise InputError(
                f"--calibration online asked for, but no {ONLINE_CALIBRATION}", mps_root
            )
        online = read_online_rgb_calibrations(files["online_calibration"], tuple(frames.size))
    inputs = dict(extra_inputs or {})
    inputs.update({k: v for k, v in files.items() if v is not None})
    if not online_calibration:
        inputs.pop("online_calibration", None)
    return Recording(
        name=name,
        frames=frames,
        trajectory=trajectory,
        points=points,
        eye_gaze=gaze,
        online_calibrations=online,
        location=location,
        split=split,
        input_files=inputs,
    )
