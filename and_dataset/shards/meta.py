"""The meta/ folder of an AND dataset (info, recordings, stats, shards) and the build's
summary; ``meta/info.json`` is written last and marks a complete dataset."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from and_dataset.clips.segment import DROP_REASONS
from and_dataset.core.depth_png import DEPTH_SHARD_COLUMN, DEPTH_UNIT_M
from and_dataset.core.provenance import content_sha256, tool_versions
from and_dataset.core.version import __version__
from and_dataset.shards import schema as shard_schema
from and_dataset.shards.stats import merge_stats

if TYPE_CHECKING:
    from and_dataset.shards.config import SegmentConfig, SegmentedRecording

DATASET_FORMAT = shard_schema.DATASET_FORMAT
STATS_SPLITS = ("train", "val", "test", "all")  # meta/stats.json: normalise with "train"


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


def _dump(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n")


def depth_info(recs: list[SegmentedRecording]) -> dict:
    """info.json ``depth``: how many of the clips' frames have a stored depth map, and how
    it is encoded (``frames.depth_png``; 0 frames: the dataset has no depth)."""
    return {
        "frames": sum(len(r.depth) for r in recs if r.depth is not None),
        "column": f"frames.{DEPTH_SHARD_COLUMN}",
        "encoding": "png16",
        "unit_m": DEPTH_UNIT_M,
        "meaning": "z-depth along the stored camera's Z axis; 0 = no depth",
    }


def write_meta(
    tmp: Path, recs: list[SegmentedRecording], files: list[dict], cfg: SegmentConfig
) -> BuildSummary:
    """Write meta/ of the dataset being built in ``tmp`` (info.json last) and summarise it."""
    frames_stored = sum(f["rows"] for f in files if f["table"] == "frames")
    clips_per_split = Counter()
    for r in recs:
        clips_per_split[r.split] += len(r.clips)
    drops = sum((r.drops for r in recs), Counter())
    backends, models, unblurred, labels = Counter(), Counter(), 0, Counter()
    for r in recs:
        used = {int(w) for c in r.clips for w in c.rows}
        for w in used:
            if r.blur.blurred[w]:
                backends[r.blur.backend[w]] += 1
                models[r.blur.models[w]] += 1
                labels.update(r.blur.labels.get(w, {}))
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
        "depth": depth_info(recs),
        "privacy": {
            "allow_unblurred": cfg.allow_unblurred,
            "blurred_frames": dict(backends),
            "models": dict(models),
            "boxes_by_label": dict(labels),  # blurred boxes (face, license_plate) in clip frames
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
            # where the poses come from: "mps closed loop", or the glasses' own VIO
            "poses": r.ing.manifest.get("trajectory", {}).get("source", "mps closed loop"),
            # the ingest manifest's content without its times (provenance.content_sha256)
            "ingest_sha256": content_sha256(r.ing.manifest),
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
