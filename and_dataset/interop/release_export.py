"""Export an AND dataset in the released dataset's layout (``--format lookout-release``)
or the GNM / ViNT / NoMaD training layout (``--format vint``); docs/release.md.

The shards keep each stored frame's ``world_T_camera`` but not the device frame of the
VRS, so a lookout-release export takes the stored camera as the device:
``device_T_rgbcam.npy`` is the identity and the closed-loop trajectory holds
``world_T_camera`` at the frame times (``rgb_data/device_T_cpf.npy``, our addition, keeps
the central pupil frame). ``import-release`` of the export gives back the same poses.
"""

from __future__ import annotations

import csv
import gzip
import json
import pickle
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from and_dataset.core.atomic import EXPORT, building, check_output
from and_dataset.core.depth_png import decode_depth_png
from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.jpeg import decode_rgb
from and_dataset.core.native_log import capture_native_stderr
from and_dataset.core.own_files import literal
from and_dataset.interop.release import (
    CPF_FILE,
    DEPTH_SUFFIX,
    EXTRINSIC_FILE,
    FRAMES_DIR,
    INFO_FILE,
    K_FILE,
    POINTS_FILE,
    TRAJECTORY_FILE,
    UNBLURRED_FILE,
)
from and_dataset.shards.export import check_frame, check_source, privacy, source_name
from and_dataset.shards.reader import AndDataset, fixed_to_numpy, row_group_starts, shard_reads
from and_dataset.synthetic.mps import POINT_COLUMNS, TRAJECTORY_COLUMNS

SESSIONS_CSV = "sessions.csv"  # session,location,split: `import-release --manifest` reads it
GRAPH_UID = "and-export"
_FRAME_COLUMNS = [
    "frame_index", "t_ns", "jpeg", "blur_record", "K", "world_T_camera", "gravity_world"
]  # fmt: skip
_GAZE_COLUMNS = ["gaze_yaw", "gaze_pitch", "gaze_depth_m"]
GAZE_FILE = "eye_gaze/general_eye_gaze.csv"
SEMIDENSE_FILE = "slam/semidense_points.csv.gz"
# What each export holds besides export.json, listed there (core.atomic.EXPORT) under the
# name of each folder it wrote: a release export's session folders, and ViNT's
# <recording>_<k> trajectory folders (a folder of the user's beside them is not its own).
RELEASE_FILES = (
    f"{FRAMES_DIR}/<n>_undistorted_<n>_*.png",
    f"{FRAMES_DIR}/<n>_undistorted_<n>_*{DEPTH_SUFFIX}",
    K_FILE, EXTRINSIC_FILE, CPF_FILE, INFO_FILE, TRAJECTORY_FILE,
    GAZE_FILE, POINTS_FILE, SEMIDENSE_FILE, UNBLURRED_FILE,
)  # fmt: skip
VINT_FILES = ("<n>.jpg", "traj_data.pkl")


def _in_folders(folders: list[str], files: tuple[str, ...]) -> list[str]:
    """``file_patterns`` of ``files`` inside each of ``folders`` (names as they are)."""
    return [f"{literal(folder)}/{f}" for folder in folders for f in files]


GAZE_HEADER = (
    "tracking_timestamp_us,yaw_rads_cpf,pitch_rads_cpf,yaw_low_rads_cpf,pitch_low_rads_cpf,"
    "yaw_high_rads_cpf,pitch_high_rads_cpf,depth_m,session_uid"
)


def _shard_rows(ds: AndDataset, shard, rid: str, optional) -> pa.Table | None:
    """The frames of ``rid`` in one frames shard (its heavy columns read only from the row
    groups holding them), without ``recording_id`` and with a ``shard`` column; or None."""
    pf = ds.open_parquet(shard.frames, "frames")
    cols = _FRAME_COLUMNS + [c for c in optional if c in set(pf.schema_arrow.names)]
    with shard_reads(shard.frames):
        mine = pc.equal(pf.read(columns=["recording_id"])["recording_id"], rid)
        rows = np.flatnonzero(mine.to_numpy(zero_copy_only=False))
        if not len(rows):
            return None
        groups = np.unique(np.searchsorted(row_group_starts(pf), rows, side="right") - 1)
        t = pf.read_row_groups(groups.tolist(), columns=["recording_id", *cols])
    t = t.filter(pc.equal(t["recording_id"], rid))
    number = pa.array(np.full(t.num_rows, shard.number, np.int64))
    return t.drop_columns(["recording_id"]).append_column("shard", number)


def recording_frames(
    ds: AndDataset,
    rid: str,
    allow_unblurred: bool = False,
    shards: list[int] | None = None,
    optional=("camera_T_cpf", "depth_png", *_GAZE_COLUMNS),
) -> dict:
    """Every stored frame of recording ``rid`` once, sorted by frame index (plus the
    ``camera_T_cpf`` and, where the shards have it, ``depth_png`` columns), each JPEG
    checked against its blur record (``shards.export.check_frame``); ``where`` names each
    frame's shard file and frame for messages. ``shards``: the numbers of the shards whose
    clips hold the recording (the only ones holding its frames); None reads all.
    ``optional``: the columns read where the shards have them."""
    chosen = ds.shards if shards is None else [ds.shards_by_number[n] for n in shards]
    parts = [
        t for t in (_shard_rows(ds, shard, rid, optional) for shard in chosen) if t is not None
    ]
    if not parts:
        raise InputError(f"recording {rid} has no stored frames", ds.root)
    names = set.intersection(*(set(p.column_names) for p in parts))
    table = pa.concat_tables([p.select(sorted(names)) for p in parts])
    _, first = np.unique(table["frame_index"].to_numpy(), return_index=True)
    table = table.take(pa.array(first))  # sorted by frame index, shard duplicates dropped
    out = {
        "frame_index": table["frame_index"].to_numpy(),
        "t_ns": table["t_ns"].to_numpy(),
        "jpeg": table["jpeg"].to_pylist(),
        "blur_record": table["blur_record"].to_pylist(),
        "where": [
            f"{ds.shards_by_number[n].frames}: {rid} frame {i}"
            for n, i in zip(
                table["shard"].to_pylist(), table["frame_index"].to_pylist(), strict=True
            )
        ],
        "K": fixed_to_numpy(table["K"], (3, 3)),
        "world_T_camera": fixed_to_numpy(table["world_T_camera"], (4, 4)),
        "gravity_world": fixed_to_numpy(table["gravity_world"], (3,)),
    }
    if "camera_T_cpf" in names:
        out["camera_T_cpf"] = fixed_to_numpy(table["camera_T_cpf"], (4, 4))
    if "depth_png" in names:
        out["depth_png"] = table["depth_png"].to_pylist()
    for c in _GAZE_COLUMNS:
        if c in names:
            out[c] = table[c].to_numpy(zero_copy_only=False).astype(np.float64)  # null: NaN
    for blob, record, where in zip(out["jpeg"], out["blur_record"], out["where"], strict=True):
        check_frame(blob, record, allow_unblurred, where)
    return out


def write_gaze_csv(path: Path, t_ns, yaw, pitch, depth_m) -> int:
    """MPS ``general_eye_gaze.csv`` with a row per frame whose gaze is known (the CPF
    angles as stored, no confidence interval: low = high = the value); rows written."""
    known = np.isfinite(yaw) & np.isfinite(pitch)
    rows = [GAZE_HEADER]
    for i in np.flatnonzero(known):
        d = "" if not np.isfinite(depth_m[i]) else f"{depth_m[i]:.17g}"
        y, p = f"{yaw[i]:.17g}", f"{pitch[i]:.17g}"
        rows.append(f"{int(t_ns[i]) // 1000},{y},{p},{y},{p},{y},{p},{d},{GRAPH_UID}")
    if known.any():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(rows) + "\n")
    return int(known.sum())


def _recordings(ds: AndDataset) -> dict[str, tuple[str, str, list[int]]]:
    """Per recording: its location, split and the shards holding its clips (and frames)."""
    clips = ds.clips(columns=["recording_id", "location", "split"])
    if clips.num_rows == 0:
        raise InputError("the dataset has no clips to export", ds.root)
    out: dict[str, tuple[str, str, list[int]]] = {}
    for rid, loc, split, shard in zip(
        clips["recording_id"].to_pylist(),
        clips["location"].to_pylist(),
        clips["split"].to_pylist(),
        clips["shard"].to_pylist(),
        strict=True,
    ):
        shards = out.setdefault(rid, (loc, split, []))[2]
        if shard not in shards:
            shards.append(shard)
    return out


def _session_name(rid: str, root) -> str:
    if not rid or "/" in rid or "\\" in rid or rid.startswith(".") or rid in ("..",):
        raise InputError(f"recording id {rid!r} cannot name a session folder", root)
    return rid


def _write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


def _npy(path: Path, arr: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.save(path, np.ascontiguousarray(arr), allow_pickle=False)


def write_trajectory_csv(path: Path, t_ns, world_T_device, gravity_world) -> None:
    """MPS ``closed_loop_trajectory.csv`` with one row per pose (microsecond timestamps,
    17 significant digits so that the poses read back to float64 rounding)."""
    q = Rotation.from_matrix(world_T_device[:, :3, :3]).as_quat()  # x, y, z, w
    t = world_T_device[:, :3, 3]
    rows = [TRAJECTORY_COLUMNS]
    for i in range(len(t_ns)):
        g = gravity_world[i]
        rows.append(
            f"{GRAPH_UID},{int(t_ns[i]) // 1000},{int(t_ns[i])},"
            + ",".join(f"{v:.17g}" for v in (*t[i], *q[i]))
            + ",0,0,0,0,0,0,"
            + ",".join(f"{v:.17g}" for v in g)
            + ",1.0,0,0,0,0,0,0,0,1"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(rows) + "\n")


def write_points_csv(path: Path, xyz_world: np.ndarray) -> None:
    """MPS ``semidense_points.csv.gz`` of the filtered points (no uncertainties kept: 0)."""
    lines = [POINT_COLUMNS]
    lines += [
        f"{i},{GRAPH_UID},{x:.9g},{y:.9g},{z:.9g},0,0" for i, (x, y, z) in enumerate(xyz_world)
    ]
    with open(path, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as fh:
        fh.write(("\n".join(lines) + "\n").encode())


def _frame_name(index: int, width: int, focal: float) -> str:
    return f"{index}_undistorted_{width}_{focal:g}"


def _depth_m(data: bytes, where: str) -> np.ndarray:
    """A stored depth PNG in metres; libpng's own report of a damaged PNG is kept off the
    terminal (the error names the frame)."""
    with capture_native_stderr():
        return decode_depth_png(data, where)


def export_session(
    ds: AndDataset,
    rid: str,
    folder: Path,
    allow_unblurred: bool = False,
    shards: list[int] | None = None,
) -> int:
    """One recording as a release session folder; returns the frames written. Frames
    without a blur record (``allow_unblurred``) are listed in ``UNBLURRED_FILE``."""
    f = recording_frames(ds, rid, allow_unblurred, shards)
    K = f["K"][0]
    if not np.allclose(f["K"], K):
        raise InputError(f"recording {rid} has frames of several cameras", ds.root)
    first = decode_rgb(f["jpeg"][0], where=f["where"][0])
    height, width = first.shape[:2]
    focal = float(K[0, 0])
    for n, index in enumerate(f["frame_index"].tolist()):
        rgb = decode_rgb(f["jpeg"][n], where=f["where"][n])
        ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        if not ok:
            raise OutputError("PNG encoding failed", folder)
        name = _frame_name(index, width, focal)
        _write(folder / FRAMES_DIR / f"{name}.png", png.tobytes())
        depth = f.get("depth_png", [None] * len(f["jpeg"]))[n]
        if depth is not None:
            _npy(folder / FRAMES_DIR / f"{name}{DEPTH_SUFFIX}", _depth_m(depth, f["where"][n]))
    unblurred = [
        int(i) for i, r in zip(f["frame_index"], f["blur_record"], strict=True) if r is None
    ]
    if unblurred:
        _write(folder / UNBLURRED_FILE, json.dumps({"unblurred_frames": unblurred}).encode())
    _npy(folder / K_FILE, K)
    _npy(folder / EXTRINSIC_FILE, np.eye(4))  # the device is the stored camera (see above)
    if "camera_T_cpf" in f:
        _npy(folder / CPF_FILE, f["camera_T_cpf"][0])
    info = [(int(i), int(t)) for i, t in zip(f["frame_index"], f["t_ns"], strict=True)]
    _write(folder / INFO_FILE, pickle.dumps(info, protocol=4))
    write_trajectory_csv(
        folder / TRAJECTORY_FILE, f["t_ns"], f["world_T_camera"], f["gravity_world"]
    )
    if "gaze_yaw" in f:
        gaze = (f["gaze_yaw"], f["gaze_pitch"], f["gaze_depth_m"])
        write_gaze_csv(folder / GAZE_FILE, f["t_ns"], *gaze)
    xyz = ds.points(rid).astype(np.float64)
    _npy(folder / POINTS_FILE, xyz)
    write_points_csv(folder / SEMIDENSE_FILE, xyz)
    return len(info)


def export_release(
    root: Path | str,
    out: Path,
    progress: bool = True,
    overwrite: bool = False,
    allow_unblurred: bool = False,
) -> dict:
    """Write ``out/<recording>/`` per recording in the release layout, ``sessions.csv``
    (location and split of each) and ``export.json`` last; returns the latter. A dataset
    with unblurred frames is refused unless ``allow_unblurred``; export.json then keeps
    its privacy record and each session lists its unblurred frames (``UNBLURRED_FILE``)."""
    out = Path(out)
    check_output(out, EXPORT, overwrite, inputs=[] if isinstance(root, str) else [root])
    ds = AndDataset(root)
    check_source(ds)
    record = privacy(ds, allow_unblurred)
    recordings = _recordings(ds)
    with building(out, EXPORT, overwrite) as tmp:
        frames, sessions = 0, []
        rows = [("session", "location", "split")]
        for rid in tqdm(recordings, desc="export", unit="session", disable=not progress):
            sessions.append(_session_name(rid, ds.root))
            loc, split, shards = recordings[rid]
            frames += export_session(ds, rid, tmp / sessions[-1], allow_unblurred, shards)
            rows.append((rid, loc, split))
        write_sessions_csv(tmp / SESSIONS_CSV, rows)
        marker = {
            "format": "and-export",
            "kind": "lookout-release",
            "sessions": len(recordings),
            "frames": frames,
            "source": source_name(ds),
            "privacy": record,
            "file_patterns": [SESSIONS_CSV, *_in_folders(sessions, RELEASE_FILES)],
        }
        (tmp / "export.json").write_text(json.dumps(marker, indent=2) + "\n")
    return marker


def write_sessions_csv(path: Path, rows) -> None:
    """``sessions.csv`` with the csv module's quoting: a comma, quote or newline in a
    location stays in its field (``import-release --manifest`` reads it with csv too)."""
    with path.open("w", newline="", encoding="utf-8") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)


def ground_pose(world_T_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``position`` (T, 2) and ``yaw`` (T,) on the ground plane of a Z-up world: the
    camera's x, y, and the heading of its viewing direction (+Z) from the world X axis."""
    forward = world_T_camera[:, :3, 2]
    return world_T_camera[:, :2, 3].copy(), np.arctan2(forward[:, 1], forward[:, 0])


def _runs(frame_index: np.ndarray, t_ns: np.ndarray) -> list[tuple[int, int]]:
    """``[(a, b)]`` runs of stored frames at the recording's usual step (gaps cut)."""
    if len(frame_index) < 2:
        return [(0, len(frame_index))]
    step = int(np.median(np.diff(frame_index)))
    dt = float(np.median(np.diff(t_ns)))
    cut = (np.diff(frame_index) != step) | (np.diff(t_ns) > 1.5 * dt)
    bounds = [0, *(np.flatnonzero(cut) + 1).tolist(), len(frame_index)]
    return list(zip(bounds[:-1], bounds[1:], strict=True))


def export_vint(
    root: Path | str,
    out: Path,
    progress: bool = True,
    overwrite: bool = False,
    allow_unblurred: bool = False,
) -> dict:
    """GNM / ViNT / NoMaD layout: ``out/<recording>_<k>/`` per run of consecutive stored
    frames with ``0.jpg`` ... and ``traj_data.pkl`` (``position`` (T, 2), ``yaw`` (T,)).
    A dataset with unblurred frames is refused unless ``allow_unblurred`` (export.json
    then keeps its privacy record)."""
    out = Path(out)
    check_output(out, EXPORT, overwrite, inputs=[] if isinstance(root, str) else [root])
    ds = AndDataset(root)
    check_source(ds)
    record = privacy(ds, allow_unblurred)
    recordings = _recordings(ds)
    folders = []
    with building(out, EXPORT, overwrite) as tmp:
        for rid in tqdm(recordings, desc="export", unit="recording", disable=not progress):
            f = recording_frames(ds, rid, allow_unblurred, recordings[rid][2])
            for k, (a, b) in enumerate(_runs(f["frame_index"], f["t_ns"])):
                if b - a < 2:
                    continue  # a single frame is no trajectory
                name = f"{_session_name(rid, ds.root)}_{k}"
                for n, jpeg in enumerate(f["jpeg"][a:b]):
                    _write(tmp / name / f"{n}.jpg", jpeg)  # the stored JPEG, not re-encoded
                position, yaw = ground_pose(f["world_T_camera"][a:b])
                traj = {"position": position.astype(np.float64), "yaw": yaw.astype(np.float64)}
                _write(tmp / name / "traj_data.pkl", pickle.dumps(traj, protocol=4))
                folders.append(name)
        marker = {
            "format": "and-export",
            "kind": "vint",
            "trajectories": len(folders),
            "source": source_name(ds),
            "privacy": record,
            "file_patterns": _in_folders(folders, VINT_FILES),
        }
        (tmp / "export.json").write_text(json.dumps(marker, indent=2) + "\n")
    return marker
