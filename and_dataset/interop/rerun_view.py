"""Rerun views (``.rrd``) of an ingested recording, a dataset's clips, an evaluation's predictions.

Entities, under ``world/<recording>/`` (each recording has its own MPS world, Z up):
``points`` (the filtered point cloud), ``trajectory`` (camera centres), ``camera``
(the pose, a ``Transform3D``) with ``camera/image`` (pinhole frustum + the JPEG as
stored), ``camera/image/blur_boxes`` (the blur log's boxes), ``camera/image/gaze`` and
``gaze`` (eye gaze as a point on the image and an arrow in 3D); for clips ``past``,
``future`` and ``goal``, and ``predicted/<method>`` for predictions. Timelines:
``frame`` (recording frame index) and ``device_time`` (s) for recordings, ``clip``
(clip number) and ``clip_frame`` (0 .. T-1) for clips.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.locks import hold
from and_dataset.core.safe_files import create_exclusive, sync_dir, sync_file
from and_dataset.shards.reader import AndDataset, fixed_to_numpy

RRD_MAGIC = b"RRF2"  # first bytes of every .rrd file rerun-sdk 0.2x/0.3x writes
MAX_POINTS = 200_000
GAZE_DEPTH_M = 1.0  # arrow length when MPS gives no depth
PAST_COLOR, FUTURE_COLOR, PRED_COLOR = (60, 130, 255), (40, 200, 90), (255, 120, 30)


def _rerun():
    try:
        import rerun as rr
    except ImportError as exc:
        raise InputError(
            "viz --rerun needs rerun-sdk: pip install 'and-toolkit[viz]' (rerun-sdk 0.33)"
        ) from exc
    return rr


def check_rrd_output(out: Path, overwrite: bool) -> None:
    """Refuse a folder, and an existing file unless ``overwrite`` and it is an .rrd."""
    out = Path(out)
    if out.is_dir():
        raise OutputError("is a folder; --rerun must name a file", out)
    if out.exists():
        if not overwrite:
            raise OutputError("exists; use --overwrite to replace it", out)
        with out.open("rb") as fh:
            if fh.read(len(RRD_MAGIC)) != RRD_MAGIC:
                raise OutputError("exists and is not a Rerun recording; not replaced", out)


class _Writer:
    """A recording stream saving to ``.<name>.partial`` (a file of our own, made with
    ``O_EXCL``, never through a link), renamed onto ``out`` on close; ``out``'s lock is
    held from start to close."""

    def __init__(self, out: Path, app: str):
        self.rr = _rerun()
        self.out = Path(out)
        self.partial = self.out.with_name(f".{self.out.name}.partial")
        self._lock = contextlib.ExitStack()
        self._lock.enter_context(hold(self.out, "--rerun"))
        try:
            os.close(create_exclusive(self.partial, "the recording's temporary file"))
        except OSError as exc:
            self._lock.close()
            raise OutputError(f"output folder is not writable ({exc.strerror})", out) from exc
        except BaseException:
            self._lock.close()
            raise
        self.rec = self.rr.RecordingStream(app)
        self.rec.save(str(self.partial))

    def close(self) -> None:
        with self._lock:
            self.rec.flush()
            self.rec.disconnect()
            sync_file(self.partial)  # on disk before its rename makes the view complete
            os.replace(self.partial, self.out)
            sync_dir(self.out.parent)

    def abort(self) -> None:
        with self._lock:
            self.rec.disconnect()
            self.partial.unlink(missing_ok=True)


def _camera(w: _Writer, root: str, world_T_camera: np.ndarray, K, size, jpeg: bytes) -> None:
    rr = w.rr
    w.rec.log(
        f"{root}/camera",
        rr.Transform3D(translation=world_T_camera[:3, 3], mat3x3=world_T_camera[:3, :3]),
    )
    w.rec.log(
        f"{root}/camera/image",
        rr.Pinhole(image_from_camera=K, resolution=list(size), camera_xyz=rr.ViewCoordinates.RDF),
    )
    w.rec.log(f"{root}/camera/image", rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))


def _static_scene(w: _Writer, root: str, points: np.ndarray, centres: np.ndarray) -> None:
    rr = w.rr
    w.rec.log(root, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if len(points) > MAX_POINTS:  # evenly thinned for the viewer
        points = points[np.linspace(0, len(points) - 1, MAX_POINTS).astype(int)]
    w.rec.log(f"{root}/points", rr.Points3D(points, radii=0.01), static=True)
    w.rec.log(f"{root}/trajectory", rr.LineStrips3D([centres], radii=0.005), static=True)


def _gaze_columns(rec) -> dict[str, np.ndarray] | None:
    """yaw, pitch, depth (and valid) per frame; None for a recording without MPS eye gaze."""
    names = rec.column_names
    if "gaze_yaw" not in names:
        return None
    cols = {k: rec.column(f"gaze_{k}") for k in ("yaw", "pitch")}
    n = len(cols["yaw"])
    cols["depth_m"] = rec.column("gaze_depth_m") if "gaze_depth_m" in names else np.full(n, np.nan)
    cols["valid"] = rec.column("gaze_valid") if "gaze_valid" in names else np.ones(n, bool)
    return cols


def _gaze(rec, cols: dict | None, i: int) -> np.ndarray | None:
    """Frame ``i``'s gaze point in the stored camera frame (None when not valid)."""
    from projectaria_tools.core import mps

    if cols is None or not cols["valid"][i]:
        return None
    yaw, pitch = cols["yaw"][i], cols["pitch"][i]
    if not (np.isfinite(yaw) and np.isfinite(pitch)):
        return None
    depth = cols["depth_m"][i]
    depth = float(depth) if np.isfinite(depth) and depth > 0 else GAZE_DEPTH_M
    p_cpf = np.asarray(mps.get_eyegaze_point_at_depth(float(yaw), float(pitch), depth)).ravel()
    return (rec.camera_T_cpf @ np.append(p_cpf, 1.0))[:3]


def view_ingested(path: Path, out: Path, overwrite: bool = False) -> dict:
    """Write ``out`` (.rrd) showing every stored frame of an ingested recording."""
    from and_dataset.blur import read_blur_records
    from and_dataset.ingest.ingested import read_ingested

    check_rrd_output(out, overwrite)
    rec = read_ingested(path)
    records = read_blur_records(rec.path)
    w = _Writer(out, "and-ingested")
    rr, root = w.rr, f"world/{rec.name}"
    counts = {"frames": 0, "blur_boxes": 0, "gaze": 0}
    try:
        valid = rec.pose_valid
        _static_scene(w, root, rec.points, rec.world_T_camera[valid][:, :3, 3])
        size = (rec.camera["width"], rec.camera["height"])
        cpf_origin = rec.camera_T_cpf[:3, 3]
        gaze = _gaze_columns(rec)
        for i, fi in enumerate(rec.frame_index):
            w.rec.set_time("frame", sequence=int(fi))
            w.rec.set_time("device_time", duration=int(rec.t_ns[i]) / 1e9)
            if not valid[i]:
                w.rec.log(f"{root}/camera", rr.Clear(recursive=True))
                continue
            T = rec.world_T_camera[i]
            _camera(w, root, T, rec.K, size, rec.image_path(i).read_bytes())
            counts["frames"] += 1
            boxes = records[int(fi)].boxes if int(fi) in records else []
            w.rec.log(
                f"{root}/camera/image/blur_boxes",
                rr.Boxes2D(
                    array=np.reshape([b["xyxy"] for b in boxes], (-1, 4)),
                    array_format=rr.Box2DFormat.XYXY,
                    labels=[b["label"] for b in boxes],
                ),
            )
            counts["blur_boxes"] += len(boxes)
            g = _gaze(rec, gaze, i)
            if g is None:
                w.rec.log(f"{root}/gaze", rr.Clear(recursive=False))
                continue
            uv = rec.K @ g
            w.rec.log(f"{root}/camera/image/gaze", rr.Points2D([uv[:2] / uv[2]], radii=3))
            start = T[:3, :3] @ cpf_origin + T[:3, 3]
            end = T[:3, :3] @ g + T[:3, 3]
            w.rec.log(f"{root}/gaze", rr.Arrows3D(origins=[start], vectors=[end - start]))
            counts["gaze"] += 1
        w.close()
    except BaseException:
        w.abort()
        raise
    return counts


def _clip_rows(ds: AndDataset, clip_ids: list[str] | None, limit: int) -> list[tuple[int, dict]]:
    """(shard, clip row) of the wanted clips, in dataset order."""
    found = []
    for shard in ds.shards:
        for row in ds.read_table(shard.clips, "clips").to_pylist():
            if clip_ids is None or row["clip_id"] in clip_ids:
                found.append((shard.number, row))
    if clip_ids is not None:
        missing = sorted(set(clip_ids) - {r["clip_id"] for _, r in found})
        if missing:
            raise InputError(f"no clip {missing[0]} in the dataset", ds.root)
    return found[:limit] if clip_ids is None else found


def _line(w: _Writer, path: str, points: np.ndarray, color) -> None:
    w.rec.log(path, w.rr.LineStrips3D([points], colors=[color], radii=0.02))


def view_clips(
    dataset: Path | str,
    out: Path,
    clip_ids: list[str] | None = None,
    limit: int = 20,
    predictions: dict[str, dict[str, np.ndarray]] | None = None,
    overwrite: bool = False,
) -> dict:
    """Write ``out`` (.rrd) showing clips: frames, poses, past / future, goal, predictions.

    ``predictions``: method -> clip_id -> (T2, 4, 4) predicted poses, canonical frame."""
    check_rrd_output(out, overwrite)
    ds = AndDataset(dataset)
    rows = _clip_rows(ds, clip_ids, limit)
    w = _Writer(out, "and-clips")
    rr = w.rr
    counts = {"clips": 0, "frames": 0, "predicted": 0}
    seen: set[str] = set()
    try:
        frames_cache: dict[int, dict] = {}
        for c, (shard, clip) in enumerate(rows):
            rid, root = clip["recording_id"], f"world/{clip['recording_id']}"
            if shard not in frames_cache:
                t = ds.read_table(ds.shards_by_number[shard].frames, "frames", ["jpeg", "K"])
                frames_cache = {shard: {"jpeg": t["jpeg"].to_pylist(),
                                        "K": fixed_to_numpy(t["K"], (3, 3))}}  # fmt: skip
            frames = frames_cache[shard]
            if rid not in seen:
                seen.add(rid)
                w.rec.log(root, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
                pts = ds.points(rid)
                if len(pts) > MAX_POINTS:
                    pts = pts[np.linspace(0, len(pts) - 1, MAX_POINTS).astype(int)]
                w.rec.log(f"{root}/points", rr.Points3D(pts, radii=0.01), static=True)
            world_T_canon = np.reshape(clip["world_T_canon"], (4, 4))
            poses = world_T_canon @ np.reshape(clip["canon_T_camera"], (-1, 4, 4))
            centres = poses[:, :3, 3]
            w.rec.set_time("clip", sequence=c)
            w.rec.set_time("clip_frame", sequence=0)
            _line(w, f"{root}/past", centres[: ds.past], PAST_COLOR)
            _line(w, f"{root}/future", centres[ds.past - 1 :], FUTURE_COLOR)
            goal = world_T_canon[:3, :3] @ np.asarray(clip["goal"]) + world_T_canon[:3, 3]
            w.rec.log(f"{root}/goal", rr.Points3D([goal], colors=[FUTURE_COLOR], radii=0.06))
            for method, by_clip in (predictions or {}).items():
                if clip["clip_id"] in by_clip:
                    pred = world_T_canon @ by_clip[clip["clip_id"]]
                    track = np.vstack([centres[ds.past - 1], pred[:, :3, 3]])
                    _line(w, f"{root}/predicted/{method}", track, PRED_COLOR)
                    counts["predicted"] += 1
            size = (int(ds.info["image"]["width"]), int(ds.info["image"]["height"]))
            for k, r in enumerate(clip["frame_rows"]):
                w.rec.set_time("clip_frame", sequence=k)
                _camera(w, root, poses[k], frames["K"][r], size, frames["jpeg"][r])
                counts["frames"] += 1
            counts["clips"] += 1
        w.close()
    except BaseException:
        w.abort()
        raise
    return counts


def read_predictions(eval_dir: Path) -> tuple[str, dict[str, dict[str, np.ndarray]]]:
    """(dataset path, method -> clip_id -> (T2, 4, 4)) of an ``and-train eval`` output."""
    eval_dir = Path(eval_dir)
    try:
        results = json.loads((eval_dir / "results.json").read_text())
    except (OSError, ValueError) as exc:
        raise InputError("not an evaluation output (no readable results.json)", eval_dir) from exc
    files = sorted((eval_dir / "predictions").glob("*.parquet"))
    if not files:
        raise InputError("evaluation output has no predictions/*.parquet", eval_dir)
    preds = {}
    for f in files:
        t = pq.read_table(f, columns=["clip_id", "poses"])
        T2 = int((t.schema.metadata or {}).get(b"and.T2", b"0"))
        if T2 < 1:
            raise InputError("predictions file has no and.T2 in its metadata", f)
        poses = fixed_to_numpy(t["poses"], (T2, 4, 4))
        preds[f.stem] = dict(zip(t["clip_id"].to_pylist(), poses, strict=True))
    return str(results.get("dataset", "")), preds
