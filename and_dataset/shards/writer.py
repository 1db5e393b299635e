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

import os
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
from tqdm import tqdm

from and_dataset.clips.segment import (
    blur_state,
    clip_rows,
    cut_clips,
    no_clip_message,
    recording_frames,
)
from and_dataset.core.atomic import DATASET, building, check_output
from and_dataset.core.checks import check_locations
from and_dataset.core.errors import AndError, InputError
from and_dataset.ingest.ingested import MANIFEST, read_ingested
from and_dataset.shards import schema as shard_schema
from and_dataset.shards.config import SegmentConfig, SegmentedRecording
from and_dataset.shards.depth_frames import read_depth_files
from and_dataset.shards.files import atomic_parquet, file_entry, plan_shards, write_shard
from and_dataset.shards.meta import DATASET_FORMAT, BuildSummary, write_meta
from and_dataset.shards.stats import add_clip, empty_stats

__all__ = ["DATASET_FORMAT", "BuildSummary", "SegmentConfig", "SegmentedRecording", "build_dataset"]


def _segmented(path: Path, cfg: SegmentConfig) -> SegmentedRecording:
    """One ingested recording read, checked (its poses and points too) and cut into clips."""
    folder_id = _folder_id(path)
    ing = read_ingested(path)
    frames = recording_frames(ing, cfg.clip)
    blur = blur_state(ing, clip_rows(ing, frames))
    clips, drops = cut_clips(ing, cfg.clip, frames, blur, cfg.allow_unblurred)
    _ = ing.points  # read and checked here, before any output exists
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
    used = np.unique(np.concatenate([c.rows for c in clips])) if clips else []
    depth = read_depth_files(ing, used)
    return SegmentedRecording(
        ing, frames, location, split, clips, drops, blur, stats, gaze, depth, folder_id
    )


def _folder_id(path: Path) -> tuple[int, ...] | None:
    """The folder's and its manifest's identity: a rebuild writes a new manifest (a new
    inode, a new mtime) even where a file system reuses the old folder's inode."""
    try:
        st, manifest = os.stat(path), os.stat(Path(path) / MANIFEST)
    except OSError:
        return None  # read_ingested names a missing folder or manifest
    return st.st_dev, st.st_ino, manifest.st_ino, manifest.st_mtime_ns


def _check_unreplaced(recs: list[SegmentedRecording]) -> None:
    """Refuse a dataset whose recordings were replaced while they were read (an
    ``ingest --overwrite`` or ``run`` of the same work folder meanwhile): its frames and its
    poses could come from two ingests."""
    for rec in recs:
        if _folder_id(rec.ing.path) != rec.folder_id:
            raise InputError(
                "was replaced while segment read it (another command rebuilt it meanwhile); "
                "nothing was written: run segment again once that command has finished",
                rec.ing.path,
            )


def _load_recordings(
    work: list[Path], cfg: SegmentConfig, progress: bool, left_out: list | None = None
) -> list[SegmentedRecording]:
    recs, failed = [], []
    for path in tqdm(work, desc="segment", unit="rec", disable=not progress):
        try:
            recs.append(_segmented(path, cfg))
        except InputError as exc:
            if left_out is None:
                raise
            failed.append((Path(path).name, exc))
    if failed and not recs and len(work) == 1:
        raise failed[0][1]  # one recording: its own error is the whole story
    if left_out is not None:
        left_out.extend((name, str(exc)) for name, exc in failed)
    if not recs and work:
        raise InputError("no recording could be segmented", _common_parent(work))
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
    left_out: list | None = None,
) -> BuildSummary:
    """Cut clips from ingested recordings ``work`` and write the dataset to ``out``
    (an existing dataset there is replaced only with ``overwrite``). With ``left_out`` (a
    list), a recording that cannot be read or cut is appended to it as ``(name, error)``
    and left out of the dataset, instead of stopping the build."""
    cfg = cfg or SegmentConfig()
    cfg.check()
    check_output(out, DATASET, overwrite, inputs=work)
    known = []
    for p in work:
        try:
            known.append(read_ingested(p).manifest.get("location") or "")
        except InputError:
            if left_out is None:
                raise  # else named by _load_recordings
    check_locations(cfg.split, known, Path(work[0]).parent if work else None)
    if cfg.row_group_frames < cfg.clip.length:
        raise AndError("row_group_frames must be at least the clip length")
    recs = _load_recordings(sorted(work, key=lambda p: Path(p).name), cfg, progress, left_out)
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
        plan = plan_shards(recs, cfg.shard_bytes)
        for number, shard in enumerate(
            tqdm(plan, desc="shards", unit="shard", disable=not progress)
        ):
            files += write_shard(tmp, number, shard, recs, cfg)
        for rec in recs:
            pts = rec.ing.points
            rel = f"points/{rec.ing.name}.parquet"
            table = pa.table(
                {k: pts[:, j] for j, k in enumerate("xyz")},
                schema=shard_schema.arrow_schema("points", cfg.clip.length),
            )
            atomic_parquet(table, tmp / rel, cfg.compression, None)
            files.append(file_entry(tmp, rel, table.num_rows, "points"))
        (tmp / "schemas" / shard_schema.SCHEMA_FILE).write_text(shard_schema.schema_text())
        summary = write_meta(tmp, recs, files, cfg)
        _check_unreplaced(recs)  # every frame is read by now: the last moment it can change
    summary.path = out
    summary.unreadable = [why for r in recs for why in r.blur.unreadable.values()]
    return summary


def _common_parent(work: list[Path]) -> Path | None:
    if not work:
        return None
    parents = {Path(p).parent for p in work}
    return parents.pop() if len(parents) == 1 else None
