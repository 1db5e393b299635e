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

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from and_dataset.core.atomic import refuse_overlap
from and_dataset.core.errors import InputError
from and_dataset.core.file_outputs import check_file_output, writing_file
from and_dataset.core.provenance import sha256_bytes
from and_dataset.core.safe_files import held_name, open_temp
from and_dataset.shards.export import ALLOW_UNBLURRED, check_frame
from and_dataset.shards.privacy import check_blurred
from and_dataset.shards.reader import AndDataset, fixed_to_numpy
from and_dataset.storage.remote import is_remote

MAX_POINTS = 200_000
GAZE_DEPTH_M = 1.0  # arrow length when MPS gives no depth
MAX_T2 = 4096  # future poses per predicted clip (and.T2)
PAST_COLOR, FUTURE_COLOR, PRED_COLOR = (60, 130, 255), (40, 200, 90), (255, 120, 30)


def _rerun():
    try:
        import rerun as rr
    except ImportError as exc:
        raise InputError(
            "viz --rerun needs rerun-sdk: pip install 'and-toolkit[viz]' (rerun-sdk 0.33)"
        ) from exc
    return rr


def check_rrd_output(out: Path, overwrite: bool, inputs=()) -> None:
    """Refuse an ``out`` inside an input (a recording, a dataset, an evaluation: a later
    rebuild would find a file it did not write), a folder, a link, and an existing file
    unless ``overwrite`` and it is a view this command wrote (its record
    ``.<name>.and-output.json`` beside it, unchanged)."""
    refuse_overlap(Path(out), [p for p in inputs if not is_remote(p)], "--rerun")
    check_file_output(Path(out), overwrite, option="--rerun")


class _Writer:
    """A recording stream saving to a temporary file of our own beside ``out`` (made with
    ``O_EXCL``, never through a link), which takes ``out``'s place on close with its
    record beside it (``core.file_outputs``); ``out``'s lock is held from start to close."""

    def __init__(self, out: Path, app: str, overwrite: bool = False):
        self.rr = _rerun()
        self.out = Path(out)
        self._output = writing_file(self.out, overwrite, option="--rerun")
        self.partial = self._output.__enter__()
        try:
            self._held = open_temp(self.partial)  # rerun opens by name: it gets the file itself
            self.rec = self.rr.RecordingStream(app)
            self.rec.save(str(held_name(self._held, self.partial)))
        except BaseException as exc:
            if getattr(self, "_held", None) is not None:
                self._held.close()
            self._output.__exit__(type(exc), exc, exc.__traceback__)
            raise

    def close(self) -> None:
        try:
            self.rec.flush()
            self.rec.disconnect()
            self._held.close()
        except BaseException as exc:
            self._output.__exit__(type(exc), exc, exc.__traceback__)
            raise
        self._output.__exit__(None, None, None)  # synced, renamed onto out, recorded

    def abort(self) -> None:
        self.rec.disconnect()
        self._held.close()
        stop = RuntimeError("view not written")
        self._output.__exit__(RuntimeError, stop, None)  # the temporary file is removed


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


def _unrecorded(rec, records: dict, i: int) -> bool:
    """Whether stored frame ``i`` of ``rec`` has no blur record of its file."""
    record = records.get(int(rec.frame_index[i]))
    return record is None or rec.path / record.file != rec.image_path(i)


def view_ingested(
    path: Path, out: Path, overwrite: bool = False, allow_unblurred: bool = False
) -> dict:
    """Write ``out`` (.rrd) showing every stored frame of an ingested recording, each one
    blurred (a blur record matching the file) unless ``allow_unblurred``."""
    from and_dataset.blur import read_blur_records, unblurred_frames
    from and_dataset.ingest.ingested import read_ingested

    def refuse(missing: list[int]) -> None:
        if missing:
            raise InputError(
                f"{len(missing)} frames have no blur record matching the file (first: frame "
                f"{missing[0]}); run `and-build blur` first, or for your own data pass "
                f"{ALLOW_UNBLURRED}",
                rec.path,
            )

    check_rrd_output(out, overwrite, [path])
    rec = read_ingested(path)
    records = read_blur_records(rec.path)
    if not allow_unblurred:  # a record for every frame's file before anything is written;
        refuse([fi for i, fi in enumerate(rec.frame_index) if _unrecorded(rec, records, i)])
    w = _Writer(out, "and-ingested", overwrite)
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
            jpeg = rec.image_path(i).read_bytes()
            # its bytes, the ones its record names, checked as they are read
            if not allow_unblurred and sha256_bytes(jpeg) != records[int(fi)].sha256_after:
                refuse(unblurred_frames(rec))  # (the .rrd written so far is removed)
            _camera(w, root, T, rec.K, size, jpeg)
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


def _clip_rows(
    ds: AndDataset, clip_ids: list[str] | None, limit: int, split: str | None = None
) -> list[tuple[int, dict]]:
    """(shard, clip row) of the wanted clips (else the first ``limit`` of ``split``'s, all
    splits when None), in dataset order."""
    found = []
    for shard in ds.shards:
        for row in ds.read_table(shard.clips, "clips").to_pylist():
            if clip_ids is None and split is not None and row["split"] != split:
                continue
            if clip_ids is None or row["clip_id"] in clip_ids:
                found.append((shard.number, row))
    if clip_ids is not None:
        missing = sorted(set(clip_ids) - {r["clip_id"] for _, r in found})
        if missing:
            raise InputError(f"no clip {missing[0]} in the dataset", ds.root)
        other = [r for _, r in found if split is not None and r["split"] != split]
        if other:  # an evaluation's view: its clips have predictions, the others none
            raise InputError(
                f"clip {other[0]['clip_id']} is in split {other[0]['split']!r}, but the "
                f"evaluation is of split {split!r}: it has no predictions to show",
                ds.root,
            )
    elif not found:
        raise InputError(f"has no clip of split {split!r}", ds.root)
    return found[:limit] if clip_ids is None else found


def _check_predicted(ds: AndDataset, predictions: dict[str, dict]) -> None:
    """Refuse a dataset that lacks clips the evaluation predicted: not the one evaluated."""
    have = {
        c for shard in ds.shards for c in ds.read_table(shard.clips, "clips")["clip_id"].to_pylist()
    }
    for method, by_clip in predictions.items():
        missing = sorted(set(by_clip) - have)
        if missing:
            raise InputError(
                f"is not the evaluated dataset: {len(missing)} clips that {method} predicted "
                f"are not in it (first: {missing[0]}); give the evaluation's --dataset",
                ds.root,
            )


FRAME_COLUMNS = ("jpeg", "blur_record", "frame_index")


def _line(w: _Writer, path: str, points: np.ndarray, color) -> None:
    w.rec.log(path, w.rr.LineStrips3D([points], colors=[color], radii=0.02))


def view_clips(
    dataset: Path | str,
    out: Path,
    clip_ids: list[str] | None = None,
    limit: int = 20,
    predictions: dict[str, dict[str, np.ndarray]] | None = None,
    overwrite: bool = False,
    split: str | None = None,
    allow_unblurred: bool = False,
    inputs: tuple = (),
) -> dict:
    """Write ``out`` (.rrd) showing clips: frames, poses, past / future, goal, predictions.

    ``predictions``: method -> clip_id -> (T2, 4, 4) predicted poses, canonical frame, every
    clip of them in ``dataset``; without ``clip_ids`` the first ``limit`` clips of ``split``
    (an evaluation's: those it predicted) are shown. Each frame is checked as the loader
    checks it (its blur record, unless ``allow_unblurred``); ``out`` may not lie inside
    ``dataset`` or ``inputs``."""
    check_rrd_output(out, overwrite, [dataset, *inputs])
    ds = AndDataset(dataset)
    check_blurred(ds, allow_unblurred, ALLOW_UNBLURRED)
    if predictions:
        _check_predicted(ds, predictions)
    rows = _clip_rows(ds, clip_ids, limit, split)
    w = _Writer(out, "and-clips", overwrite)
    rr = w.rr
    counts = {"clips": 0, "frames": 0, "predicted": 0}
    seen: set[str] = set()
    try:
        frames_cache: dict[int, dict] = {}
        for c, (shard, clip) in enumerate(rows):
            rid, root = clip["recording_id"], f"world/{clip['recording_id']}"
            if shard not in frames_cache:
                path = ds.shards_by_number[shard].frames
                t = ds.read_table(path, "frames", [*FRAME_COLUMNS, "K"])
                frames_cache = {shard: {k: t[k].to_pylist() for k in FRAME_COLUMNS}}
                frames_cache[shard].update(K=fixed_to_numpy(t["K"], (3, 3)), path=path)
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
                jpeg, where = (
                    frames["jpeg"][r],
                    f"{frames['path']}: {rid} frame {frames['frame_index'][r]}",
                )
                check_frame(jpeg, frames["blur_record"][r], allow_unblurred, where)
                _camera(w, root, poses[k], frames["K"][r], size, jpeg)
                counts["frames"] += 1
            counts["clips"] += 1
        w.close()
    except BaseException:
        w.abort()
        raise
    return counts


def read_predictions_file(f: Path) -> dict[str, np.ndarray]:
    """clip_id -> (T2, 4, 4) finite poses of one ``predictions/<method>.parquet``."""
    try:
        t = pq.read_table(f, columns=["clip_id", "poses"])
        T2 = int((t.schema.metadata or {}).get(b"and.T2", b"0"))
    except (OSError, ValueError, TypeError) as exc:  # pyarrow's errors are OSError/ValueError
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"not a readable predictions file of and-train eval ({first})", f) from exc
    if not 1 <= T2 <= MAX_T2:
        raise InputError(f"predictions file's and.T2 is not a future length 1..{MAX_T2}", f)
    try:
        poses = fixed_to_numpy(t["poses"], (T2, 4, 4)).astype(np.float64)
    except (ValueError, TypeError) as exc:
        raise InputError(f"predictions file's poses are not {T2} 4x4 poses per clip", f) from exc
    ok = np.isfinite(poses).all(axis=(1, 2, 3))
    if not ok.all():
        bad = t["clip_id"][int(np.flatnonzero(~ok)[0])].as_py()
        raise InputError(f"predicted poses of clip {bad} are not finite ({(~ok).sum()} clips)", f)
    return dict(zip(t["clip_id"].to_pylist(), poses, strict=True))


def read_predictions(eval_dir: Path) -> tuple[str, str | None, dict[str, dict[str, np.ndarray]]]:
    """(dataset path, evaluated split, method -> clip_id -> (T2, 4, 4)) of an ``and-train
    eval`` output."""
    eval_dir = Path(eval_dir)
    try:
        results = json.loads((eval_dir / "results.json").read_text())
    except (OSError, ValueError) as exc:
        raise InputError("not an evaluation output (no readable results.json)", eval_dir) from exc
    named, split = (
        (results.get("dataset"), results.get("split")) if isinstance(results, dict) else (0, 0)
    )
    if not isinstance(named, str | None) or not isinstance(split, str | None):
        raise InputError(
            "not an evaluation's results (its dataset / split are not names)",
            eval_dir / "results.json",
        )
    files = sorted((eval_dir / "predictions").glob("*.parquet"))
    if not files:
        raise InputError("evaluation output has no predictions/*.parquet", eval_dir)
    preds = {f.stem: read_predictions_file(f) for f in files}
    return named or "", split, preds
