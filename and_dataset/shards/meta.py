"""The meta/ folder of an AND dataset (info, recordings, stats, shards) and the build's
summary; ``meta/info.json`` is written last and marks a complete dataset. Also the checks
of these files as read back (validate, the reader, the hub export)."""

from __future__ import annotations

import json
import os
import stat
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from and_dataset.clips.segment import DROP_REASONS
from and_dataset.core.checks import SPLITS, location_problem, name_problem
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


# Checks of the meta/ files as read back (``validate``'s files class, the reader, the hub
# export): each problem is (file relative to the root, what is wrong with which field).
MAX_FPS = 1000.0
MAX_SECONDS = 1e6
OWN_FILES = (
    "meta/info.json",
    "meta/recordings.json",
    "meta/stats.json",
    "meta/shards.json",
    f"schemas/{shard_schema.SCHEMA_FILE}",
)


def _is_count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _in_range(v, high: float) -> bool:
    """A number above 0 and at most ``high`` (NaN and inf fail)."""
    return isinstance(v, int | float) and not isinstance(v, bool) and 0 < v <= high


def own_file_problem(root: Path, rel: str) -> str | None:
    """Why ``root/rel`` is not a regular file of the dataset's own (None: it is): a
    symlink (whose target could be any file), a FIFO or device, or a path through a
    linked folder that leads outside ``root``."""
    path = Path(root) / rel
    try:
        mode = os.lstat(path).st_mode
    except OSError as exc:
        return f"cannot read ({exc.strerror})"
    if stat.S_ISLNK(mode):
        target = os.readlink(path)
        return f"is a symlink (to {target}); refused: meta and schema files are the dataset's own"
    real, real_root = os.path.realpath(path), os.path.realpath(root)
    if not real.startswith(real_root.rstrip(os.sep) + os.sep):
        return f"leads outside the dataset (to {real}, through a linked folder); refused"
    if not stat.S_ISREG(mode):
        return "is not a regular file (a FIFO, device, socket or folder); refused"
    return None


def _seconds(v) -> bool:
    return _in_range(v, MAX_SECONDS)


def _fraction(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v <= 1


def _above_0(v) -> bool:
    return _is_count(v) and v > 0


def _counts_by_name(v) -> bool:
    return isinstance(v, dict) and all(map(_is_count, v.values()))


def _names(v) -> bool:
    return isinstance(v, list) and all(isinstance(n, str) for n in v)


def _is(kind):
    return lambda v: isinstance(v, kind)


SECONDS = f"a time in seconds (a number above 0 and at most {MAX_SECONDS:g})"
# meta/info.json fields the toolkit reads beyond those ``AndDataset`` checks as it opens a
# dataset (format, schema_version, clip.past / future, image width / height,
# privacy.unblurred_frames): the field, how it may be left out ("": never, "absent": left
# out, "null": left out or null), its test and what it must be. The fields inside an object
# that is left out or damaged are not looked at (the object is named instead).
INFO_FIELDS = (
    ("clip.step_s", "", _seconds, SECONDS),
    ("clip.stride_s", "absent", _seconds, SECONDS),
    ("clip.span_s", "", _seconds, SECONDS),
    (
        "clip.tolerance",
        "absent",
        lambda v: _fraction(v) and 0 < v < 1,
        "a fraction of the step, above 0 and below 1",
    ),
    ("image.encoding", "", lambda v: v == "jpeg", "'jpeg' (the frames are JPEGs)"),
    ("image.orientation", "absent", lambda v: v == "upright", "'upright'"),
    ("counts", "", _is(dict), "an object"),
    ("counts.recordings", "", _is_count, "a count"),
    (
        "counts.clips",
        "",
        lambda v: _counts_by_name(v) and set(v) <= set(SPLITS),
        "counts by split (train, val, test)",
    ),
    ("counts.frames_stored", "", _is_count, "a count"),
    ("counts.dropped", "", _counts_by_name, "counts by name"),
    ("depth", "null", _is(dict), "an object"),
    ("depth.frames", "absent", _is_count, "a count"),
    (
        "depth.unit_m",
        "absent",
        lambda v: _in_range(v, 1.0),
        "a length in metres (a number above 0 and at most 1)",
    ),
    ("privacy.allow_unblurred", "", _is(bool), "true or false"),
    ("privacy.blurred_frames", "", _counts_by_name, "counts by name"),
    ("privacy.boxes_by_label", "null", _counts_by_name, "counts by name"),
    ("privacy.models", "null", _is(dict), "an object"),
    ("build", "absent", _is(dict), "an object"),
    ("build.shard_bytes", "absent", _above_0, "a size in bytes"),
    ("build.row_group_frames", "absent", _above_0, "a count above 0"),
    ("build.compression", "absent", _is(str), "text"),
    ("build.split", "absent", _is(dict), "an object"),
    ("build.split.heldout_fraction", "absent", _fraction, "a fraction from 0 to 1"),
    ("build.split.seed", "absent", _is_count, "a count"),
    ("build.split.val_locations", "absent", _names, "a list of location names"),
    ("build.split.test_locations", "absent", _names, "a list of location names"),
)
# the clip timing of datasets built before it was in seconds (frames between clip frames,
# between clip starts), in place of step_s / stride_s / span_s
FRAME_COUNT_CLIP = (
    ("clip.dilation", "", _above_0, "a count of frames above 0"),
    ("clip.stride", "absent", _above_0, "a count of frames above 0"),
)
TIMING = ("clip.step_s", "clip.stride_s", "clip.span_s")


def info_problems(info: dict, frame_count_clips: bool = False) -> list[str]:
    """meta/info.json fields (``INFO_FIELDS``) beyond those ``AndDataset`` checks as it
    opens a dataset, each named with its dotted path. ``frame_count_clips``: a clip timed in
    frames (``FRAME_COUNT_CLIP``, datasets built before timing in seconds) is accepted."""
    fields_ = INFO_FIELDS
    clip = info.get("clip")
    if frame_count_clips and isinstance(clip, dict) and "dilation" in clip and "step_s" not in clip:
        fields_ = FRAME_COUNT_CLIP + tuple(f for f in INFO_FIELDS if f[0] not in TIMING)
    out = []
    for name, optional, ok, what in fields_:
        *parents, key = name.split(".")
        where = info
        for p in parents:
            where = where.get(p) if isinstance(where, dict) else None
        if not isinstance(where, dict):
            continue  # inside a left-out object (not read) or a damaged one (named itself)
        if key not in where:
            if not optional:
                out.append(f"{name} is missing; it must be {what}")
            continue
        v = where[key]
        if not ((v is None and optional == "null") or ok(v)):
            out.append(f"{name} is {v!r:.60}, not {what}")
    return out


def recordings_problems(recs) -> list[str]:
    """meta/recordings.json: one object a recording with its split, location, frame rate
    and counts (what the hub export's card and the statistics are made of)."""
    if not isinstance(recs, dict):
        return [f"is a JSON {type(recs).__name__}, an object of recordings expected"]
    out = []
    for name, rec in recs.items():
        if (why := name_problem(name)) is not None:
            out.append(f"recording name {name!r:.60} {why}")
        if not isinstance(rec, dict):
            out.append(f"{name:.60} is {rec!r:.40}, not an object")
            continue
        if rec.get("split") not in SPLITS:
            out.append(f"{name:.60}.split is {rec.get('split')!r:.40}, not one of train, val, test")
        if location_problem(rec.get("location")) is not None:
            out.append(
                f"{name:.60}.location is {rec.get('location')!r:.60}, not a location name "
                "(printable text without '..' steps or a leading '/')"
            )
        if not _in_range(rec.get("fps"), MAX_FPS):
            out.append(
                f"{name:.60}.fps is {rec.get('fps')!r:.40}, not a frame rate (a number above 0 "
                f"and at most {MAX_FPS:g})"
            )
        counts = ("clips", "frames_ingested", "frames_in_stream", "points", "step_frames")
        for key in (k for k in counts if k == "clips" or k in rec):
            if not _is_count(rec.get(key)):
                out.append(f"{name:.60}.{key} is {rec.get(key)!r:.40}, not a count")
        if not isinstance(rec.get("poses", ""), str | None):
            out.append(
                f"{name:.60}.poses is {rec['poses']!r:.40}, not text (where its poses come from)"
            )
    return out


def stats_problems(stats) -> list[str]:
    """meta/stats.json: per split an object of per-field statistics (objects)."""
    if not isinstance(stats, dict):
        return [f"is a JSON {type(stats).__name__}, an object of splits expected"]
    out = []
    for split, fields_ in stats.items():
        if not isinstance(fields_, dict):
            out.append(f"{split:.40} is {fields_!r:.40}, not an object of field statistics")
            continue
        for name, s in fields_.items():
            if not isinstance(s, dict) or ("count" in s and not _is_count(s["count"])):
                out.append(f"{split:.40}.{name:.40} is {s!r:.40}, not field statistics")
    return out


def schema_problems(schema) -> list[str]:
    """schemas/and_shard.v1.json: tables of columns, each with a name and a type (a shape
    of sizes or "T", a description: text), the clips table with its split column."""
    tables = schema.get("tables") if isinstance(schema, dict) else None
    if not isinstance(tables, dict):
        return ["has no object of tables; not an AND shard schema"]
    out = []
    for table, spec in tables.items():
        cols = spec.get("columns") if isinstance(spec, dict) else None
        if not isinstance(cols, list) or not isinstance(spec.get("row", ""), str):
            out.append(f"tables.{table:.40} is not a table (row text, a list of columns)")
            continue
        for n, c in enumerate(cols):
            ok = isinstance(c, dict) and all(isinstance(c.get(k), str) for k in ("name", "type"))
            ok = ok and isinstance(c.get("description", ""), str)
            shape = c.get("shape", []) if ok else []
            ok = ok and isinstance(shape, list)
            ok = ok and all(d == "T" or (_is_count(d) and 0 < d <= 2**20) for d in shape)
            if not ok:
                out.append(f"tables.{table:.40}.columns[{n}] is {c!r:.60}, not a column")
    clips = tables.get("clips")
    if isinstance(clips, dict) and isinstance(clips.get("columns"), list):
        if not any(isinstance(c, dict) and c.get("name") == "split" for c in clips["columns"]):
            out.append("tables.clips has no split column")
    return out
