"""Write an AND dataset: Parquet shards (frames stored once, clips by reference) + meta/.

Layout of the dataset folder (docs/format.md)::

    meta/info.json  meta/shards.json  meta/recordings.json  meta/stats.json
    schemas/and_shard.v1.json
    shards/00000.frames.parquet  shards/00000.clips.parquet  ...
    points/<recording_id>.parquet

The dataset is built as ``.<name>.partial`` beside its final place and renamed when
meta/ is written, so a dataset folder with meta/info.json is always complete.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from and_dataset import __version__
from and_dataset.atomic import DATASET, building, check_output
from and_dataset.checks import check_locations, check_segment
from and_dataset.errors import AndError, InputError
from and_dataset.ingested import IngestedRecording, read_ingested
from and_dataset.provenance import sha256_file, tool_versions
from and_dataset.segment import (
    DROP_REASONS,
    BlurState,
    Clip,
    ClipConfig,
    ClipFrames,
    SplitConfig,
    blur_state,
    clip_rows,
    cut_clips,
    no_clip_message,
    recording_frames,
)
from and_dataset.shards import schema as shard_schema
from and_dataset.shards.stats import add_clip, empty_stats, merge_stats

DATASET_FORMAT = shard_schema.DATASET_FORMAT
STATS_SPLITS = ("train", "val", "test", "all")  # meta/stats.json: normalise with "train"


@dataclass(frozen=True)
class SegmentConfig:
    clip: ClipConfig = field(default_factory=ClipConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    shard_bytes: int = 256 * 1024 * 1024  # target JPEG bytes per shard
    row_group_frames: int = 64  # >= clip length, so a clip spans at most two row groups
    allow_unblurred: bool = False
    compression: str = "zstd"

    def check(self) -> None:
        check_segment(self)


@dataclass
class _Rec:
    ing: IngestedRecording
    frames: ClipFrames
    location: str
    split: str
    clips: list[Clip]
    drops: Counter
    blur: BlurState
    stats: dict
    gaze: dict | None


@dataclass
class BuildSummary:
    path: Path
    clips: dict[str, int]  # per split
    frames_stored: int
    shards: int
    bytes: int
    drops: Counter
    recordings: int
    unreadable: list[str] = field(default_factory=list)  # "<file>: why", one per frame


def _jpeg_size(blur: BlurState, row: int) -> int:
    return len(blur.jpeg[row])


def _plan_shards(recs: list[_Rec], target: int) -> list[list[tuple[int, Clip]]]:
    """Consecutive clips, in recording order, into shards of about ``target`` JPEG bytes."""
    shards, current, seen, size = [], [], set(), 0
    for r, rec in enumerate(recs):
        for clip in rec.clips:
            new = [row for row in clip.rows.tolist() if (r, row) not in seen]
            if current and size + sum(_jpeg_size(rec.blur, w) for w in new) > target:
                shards.append(current)
                current, seen, size = [], set(), 0
                new = clip.rows.tolist()
            current.append((r, clip))
            for row in new:
                seen.add((r, row))
                size += _jpeg_size(rec.blur, row)
    if current:
        shards.append(current)
    return shards


def _fixed(values: np.ndarray, typ: pa.DataType, n: int) -> pa.Array:
    return pa.FixedSizeListArray.from_arrays(pa.array(np.ascontiguousarray(values).ravel(), typ), n)


def _write_shard(out: Path, number: int, shard, recs: list[_Rec], cfg: SegmentConfig) -> list[dict]:
    T = cfg.clip.length
    frame_keys = sorted({(r, int(row)) for r, clip in shard for row in clip.rows})
    key_row = {key: i for i, key in enumerate(frame_keys)}
    cols: dict[str, list] = {
        k: []
        for k in (
            "rid",
            "fi",
            "t",
            "jpeg",
            "w",
            "h",
            "K",
            "T",
            "g",
            "bb",
            "br",
            "bn",
            "gy",
            "gp",
            "gd",
            "C",
        )
    }
    camera_T_cpf = {r: recs[r].ing.camera_T_cpf for r in {r for r, _ in frame_keys}}
    for r, row in frame_keys:
        rec = recs[r]
        ing = rec.ing
        cols["rid"].append(ing.name)
        cols["fi"].append(int(ing.frame_index[row]))
        cols["t"].append(int(ing.t_ns[row]))
        cols["jpeg"].append(rec.blur.jpeg[row])
        cols["w"].append(int(ing.camera["width"]))
        cols["h"].append(int(ing.camera["height"]))
        cols["K"].append(ing.K)
        cols["T"].append(ing.world_T_camera[row])
        cols["g"].append(ing.gravity_world[row])
        cols["bb"].append(rec.blur.backend.get(row))
        cols["br"].append(rec.blur.record.get(row))
        cols["bn"].append(rec.blur.boxes.get(row))
        for key, name in (("gy", "gaze_yaw"), ("gp", "gaze_pitch"), ("gd", "gaze_depth_m")):
            value = rec.gaze[name][row] if rec.gaze is not None else np.nan
            cols[key].append(None if not np.isfinite(value) else float(value))
        cols["C"].append(camera_T_cpf[r])
    frames_schema = shard_schema.arrow_schema("frames", T)
    frames = pa.table(
        [
            pa.array(cols["rid"], pa.string()),
            pa.array(cols["fi"], pa.int64()),
            pa.array(cols["t"], pa.int64()),
            pa.array(cols["jpeg"], pa.binary()),
            pa.array(cols["w"], pa.int32()),
            pa.array(cols["h"], pa.int32()),
            _fixed(np.stack(cols["K"]), pa.float64(), 9),
            _fixed(np.stack(cols["T"]), pa.float64(), 16),
            _fixed(np.stack(cols["g"]), pa.float64(), 3),
            pa.array(cols["bb"], pa.string()),
            pa.array(cols["br"], pa.string()),
            pa.array(cols["bn"], pa.int32()),
            pa.array(cols["gy"], pa.float64()),
            pa.array(cols["gp"], pa.float64()),
            pa.array(cols["gd"], pa.float64()),
            _fixed(np.stack(cols["C"]), pa.float64(), 16),
        ],
        schema=frames_schema,
    )
    clips = [c for _, c in shard]
    owners = [r for r, _ in shard]
    clips_table = pa.table(
        [
            pa.array([c.clip_id for c in clips], pa.string()),
            pa.array([c.recording_id for c in clips], pa.string()),
            pa.array([recs[r].location for r in owners], pa.string()),
            pa.array([recs[r].split for r in owners], pa.string()),
            _fixed(np.stack([c.frame_indices for c in clips]), pa.int64(), T),
            _fixed(
                np.array([[key_row[(r, int(w))] for w in c.rows] for r, c in shard], np.int32),
                pa.int32(),
                T,
            ),
            _fixed(np.stack([c.t_ns for c in clips]), pa.int64(), T),
            _fixed(np.stack([c.canon_T_camera for c in clips]), pa.float64(), T * 16),
            _fixed(np.stack([c.poses_9d for c in clips]).astype(np.float32), pa.float32(), T * 9),
            _fixed(np.stack([c.world_T_canon for c in clips]), pa.float64(), 16),
            _fixed(np.stack([c.goal for c in clips]), pa.float64(), 3),
            pa.array([c.max_pose_dt_ns for c in clips], pa.int64()),
            pa.array([c.max_frame_gap_ns for c in clips], pa.int64()),
        ],
        schema=shard_schema.arrow_schema("clips", T),
    )
    written = []
    for table, kind, group in (
        (frames, "frames", cfg.row_group_frames),
        (clips_table, "clips", None),
    ):
        rel = f"shards/{number:05d}.{kind}.parquet"
        _atomic_parquet(table, out / rel, cfg.compression, group)
        written.append(_file_entry(out, rel, table.num_rows, kind))
    return written


def _atomic_parquet(table: pa.Table, path: Path, compression: str, row_group: int | None) -> None:
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp, compression=compression, row_group_size=row_group)
    os.replace(tmp, path)


def _file_entry(out: Path, rel: str, rows: int, kind: str) -> dict:
    path = out / rel
    return {
        "file": rel,
        "table": kind,
        "rows": rows,
        "bytes": path.stat().st_size,
        "sha256": sha256_file(path),
    }


def _dump(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n")


def _load_recordings(work: list[Path], cfg: SegmentConfig, progress: bool) -> list[_Rec]:
    recs = []
    for path in tqdm(work, desc="segment", unit="rec", disable=not progress):
        ing = read_ingested(path)
        frames = recording_frames(ing, cfg.clip)
        blur = blur_state(ing, clip_rows(ing, frames))
        clips, drops = cut_clips(ing, cfg.clip, frames, blur, cfg.allow_unblurred)
        location = ing.manifest.get("location") or ""
        split = cfg.split.split_of(location, ing.manifest.get("split"))
        stats = empty_stats()
        for clip in clips:
            add_clip(stats, clip.canon_T_camera, clip.t_ns, cfg.clip.past)
        names = ing.column_names
        gaze = (
            {k: ing.column(k) for k in ("gaze_yaw", "gaze_pitch", "gaze_depth_m")}
            if "gaze_yaw" in names
            else None
        )
        recs.append(_Rec(ing, frames, location, split, clips, drops, blur, stats, gaze))
    names = [r.ing.name for r in recs]
    if len(set(names)) != len(names):
        dupes = sorted({n for n in names if names.count(n) > 1})
        raise AndError(f"recording names must be unique across inputs: {', '.join(dupes)}")
    return recs


def build_dataset(
    work: list[Path],
    out: Path,
    cfg: SegmentConfig | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> BuildSummary:
    """Cut clips from ingested recordings ``work`` and write the dataset to ``out``
    (an existing dataset there is replaced only with ``overwrite``)."""
    cfg = cfg or SegmentConfig()
    cfg.check()
    check_output(out, DATASET, overwrite, inputs=work)
    known = [read_ingested(p).manifest.get("location") or "" for p in work]
    check_locations(cfg.split, known, Path(work[0]).parent if work else None)
    if cfg.row_group_frames < cfg.clip.length:
        raise AndError("row_group_frames must be at least the clip length")
    recs = _load_recordings(sorted(work, key=lambda p: Path(p).name), cfg, progress)
    total_clips = sum(len(r.clips) for r in recs)
    drops = sum((r.drops for r in recs), Counter())
    if total_clips == 0:
        raise InputError(
            no_clip_message([(r.ing, r.frames) for r in recs], drops, cfg.clip),
            _common_parent(work),
        )
    out = Path(out)
    with building(out, DATASET, overwrite) as tmp:
        for sub in ("meta", "schemas", "shards", "points"):
            (tmp / sub).mkdir()
        files = []
        plan = _plan_shards(recs, cfg.shard_bytes)
        for number, shard in enumerate(
            tqdm(plan, desc="shards", unit="shard", disable=not progress)
        ):
            files += _write_shard(tmp, number, shard, recs, cfg)
        for rec in recs:
            pts = rec.ing.points
            rel = f"points/{rec.ing.name}.parquet"
            table = pa.table(
                {k: pts[:, j] for j, k in enumerate("xyz")},
                schema=shard_schema.arrow_schema("points", cfg.clip.length),
            )
            _atomic_parquet(table, tmp / rel, cfg.compression, None)
            files.append(_file_entry(tmp, rel, table.num_rows, "points"))
        (tmp / "schemas" / shard_schema.SCHEMA_FILE).write_text(shard_schema.schema_text())
        summary = _write_meta(tmp, recs, files, cfg)
    summary.path = out
    summary.unreadable = [why for r in recs for why in r.blur.unreadable.values()]
    return summary


def _common_parent(work: list[Path]) -> Path | None:
    if not work:
        return None
    parents = {Path(p).parent for p in work}
    return parents.pop() if len(parents) == 1 else None


def _write_meta(tmp: Path, recs: list[_Rec], files: list[dict], cfg: SegmentConfig) -> BuildSummary:
    frames_stored = sum(f["rows"] for f in files if f["table"] == "frames")
    clips_per_split = Counter()
    for r in recs:
        clips_per_split[r.split] += len(r.clips)
    drops = sum((r.drops for r in recs), Counter())
    backends, models, unblurred = Counter(), Counter(), 0
    for r in recs:
        used = {int(w) for c in r.clips for w in c.rows}
        for w in used:
            if r.blur.blurred[w]:
                backends[r.blur.backend[w]] += 1
                models[r.blur.models[w]] += 1
            else:
                unblurred += 1
    first = recs[0].ing.camera
    info = {
        "format": DATASET_FORMAT,
        "schema_version": shard_schema.version(),
        "schema_file": f"schemas/{shard_schema.SCHEMA_FILE}",
        "clip": {
            **asdict(cfg.clip),
            "length": cfg.clip.length,
            "span_s": cfg.clip.span_s,
            "anchor": "last past frame (index past - 1)",
        },
        "image": {
            "width": first["width"],
            "height": first["height"],
            "encoding": "jpeg",
            "orientation": "upright",
        },
        "intrinsics": "K per frame (frames.K): pinhole, pixel centres at integer coordinates; "
        "resize by s: f' = s f, c' = s (c + 0.5) - 0.5",
        "coordinates": {
            "transforms": "a_T_b maps points in frame b to frame a; 4x4 row-major",
            "world": "MPS world of the recording, metric, Z up",
            "camera": "upright pinhole camera: X right, Y down, Z forward",
            "canon": "head-centred canonical frame of the last past frame: origin at the "
            "head, Y up (against gravity), Z the viewing direction projected on "
            "the ground plane, X = Y x Z (left)",
            "poses_9d": "[t | R[:, 0] | R[:, 1]] of canon_T_camera",
            "goal": "translation of the last future pose in canon",
        },
        "privacy": {
            "allow_unblurred": cfg.allow_unblurred,
            "blurred_frames": dict(backends),
            "models": dict(models),
            "unblurred_frames": unblurred,
        },
        "build": {
            "shard_bytes": cfg.shard_bytes,
            "row_group_frames": cfg.row_group_frames,
            "compression": cfg.compression,
            "split": asdict(cfg.split),
        },
        "counts": {
            "recordings": len(recs),
            "clips": dict(clips_per_split),
            "frames_stored": frames_stored,
            "dropped": {k: drops.get(k, 0) for k in DROP_REASONS},
        },
        "tool": {"and_toolkit": __version__, "versions": tool_versions()},
    }
    recordings = {
        r.ing.name: {
            "location": r.location,
            "split": r.split,
            "frames_ingested": len(r.ing),
            "frames_in_stream": r.ing.manifest["counts"]["frames_in_stream"],
            "fps": round(r.frames.fps, 4),
            "step_frames": r.frames.step,
            "stride_frames": r.frames.stride,
            "clips": len(r.clips),
            "dropped": {k: r.drops.get(k, 0) for k in DROP_REASONS},
            "points": int(len(r.ing.points)),
            "ingest_sha256": sha256_file(r.ing.path / "manifest.json"),
            "stats": {k: v.to_json() for k, v in r.stats.items()},
        }
        for r in recs
    }
    stats = {
        split: {
            k: v.to_json()
            for k, v in merge_stats([r.stats for r in recs if split in (r.split, "all")]).items()
        }
        for split in STATS_SPLITS
    }
    _dump(tmp / "meta" / "recordings.json", recordings)
    _dump(tmp / "meta" / "stats.json", stats)
    _dump(tmp / "meta" / "shards.json", files)
    _dump(tmp / "meta" / "info.json", info)  # last: its presence marks a complete dataset
    return BuildSummary(
        tmp,
        dict(clips_per_split),
        frames_stored,
        sum(f["table"] == "frames" for f in files),
        sum(f["bytes"] for f in files),
        drops,
        len(recs),
    )
