"""``and-build validate``: every checksum, schema, frame reference and pose of a dataset.

Checks run class by class (files: the meta/ and schema files, regular files of the dataset's
own with their fields in range, then every shard's size and sha256; schema; references,
the meta counts among them; privacy: blur records against meta/info.json, with ``deep``
every JPEG against its record (``shards.privacy``); poses, geometry, depth: the stored depth
maps' PNG headers, and with ``deep`` frames: every JPEG and depth map decoded); the first
class with problems stops the run and is reported with every problem of that class (up to
20 per shard)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from and_dataset.core.depth_png import DEPTH_SHARD_COLUMN, decode_depth_png
from and_dataset.core.errors import InputError
from and_dataset.core.jpeg import decode_rgb
from and_dataset.core.provenance import sha256_file
from and_dataset.geometry.rotations import geodesic_angle, poses_to_9d
from and_dataset.shards.depth_frames import png_header_problem
from and_dataset.shards.meta import (
    OWN_FILES,
    info_problems,
    own_file_problem,
    recordings_problems,
    schema_problems,
    stats_problems,
)
from and_dataset.shards.privacy import privacy_problems
from and_dataset.shards.reader import (
    AndDataset,
    fixed_to_numpy,
    locate_row,
    read_row_group,
    row_group_starts,
)

CLASSES = ("files", "schema", "references", "privacy", "poses", "geometry", "depth", "frames")
POSE_TOL_M = 1e-6  # composed poses, goal: float64 arithmetic is ~1e-12
ANGLE_TOL_DEG = 1e-4  # canonical up, anchor heading
MAX_PER_SHARD = 20
FOCAL_RANGE = 1000.0  # as import-release: a field of view between 0.06 and 179.9 degrees


@dataclass
class Report:
    failed_class: str | None = None
    problems: list[str] = field(default_factory=list)
    checked: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.failed_class is None


def _check_meta(ds: AndDataset) -> list[str]:
    """The meta/ and schema files: regular files of the dataset's own, every field the
    toolkit reads of them in its range (``shards.meta``'s checks), each named with its file."""
    problems = [f"{rel}: {why}" for rel in OWN_FILES if (why := own_file_problem(ds.root, rel))]
    if problems:
        return problems
    problems += [f"meta/info.json: {p}" for p in info_problems(ds.info)]
    for rel, problems_of in (
        ("meta/recordings.json", recordings_problems),
        ("meta/stats.json", stats_problems),
        (OWN_FILES[-1], schema_problems),
    ):
        try:
            problems += [f"{rel}: {p}" for p in problems_of(ds._json(rel))]
        except InputError as exc:
            problems.append(f"{rel}: {str(exc).removeprefix(f'{exc.path}: ')}")
    return problems


def _check_files(ds: AndDataset) -> list[str]:
    """The meta files (``_check_meta``), then every shard against meta/shards.json."""
    return _check_meta(ds) + _shard_files(ds)


def _shard_files(ds: AndDataset) -> list[str]:
    problems = []
    for entry in ds.files:
        path = ds.root / entry["file"]
        if not path.is_file():
            why = "is not a regular file" if path.exists() else "missing"
            problems.append(f"{entry['file']}: {why}")
        elif path.stat().st_size != entry["bytes"]:
            problems.append(
                f"{entry['file']}: {path.stat().st_size} bytes, manifest says {entry['bytes']}"
            )
        elif sha256_file(path) != entry["sha256"]:
            problems.append(f"{entry['file']}: sha256 does not match meta/shards.json")
    return problems


def _check_schema(ds: AndDataset) -> list[str]:
    problems = []
    for entry in ds.files:
        try:
            pf = ds.open_parquet(ds.root / entry["file"], entry["table"])
            if pf.metadata.num_rows != entry["rows"]:
                problems.append(
                    f"{entry['file']}: {pf.metadata.num_rows} rows, manifest says {entry['rows']}"
                )
        except InputError as exc:
            problems.append(str(exc))
    return problems


def _check_references(ds: AndDataset) -> list[str]:
    problems = []
    for shard in ds.shards:
        frames = ds.read_table(shard.frames, "frames", ["recording_id", "frame_index", "t_ns"])
        clips = ds.read_table(shard.clips, "clips")
        f_rid = frames["recording_id"].to_pylist()
        f_idx = frames["frame_index"].to_numpy()
        f_t = frames["t_ns"].to_numpy()
        rows = fixed_to_numpy(clips["frame_rows"], (ds.T,))
        idx = fixed_to_numpy(clips["frame_indices"], (ds.T,))
        t = fixed_to_numpy(clips["t_ns"], (ds.T,))
        for c, (cid, rid) in enumerate(
            zip(clips["clip_id"].to_pylist(), clips["recording_id"].to_pylist(), strict=True)
        ):
            r = rows[c]
            if r.min() < 0 or r.max() >= len(f_idx):
                problems.append(f"{cid}: frame rows outside shard {shard.number:05d}")
                continue
            if any(f_rid[i] != rid for i in r):
                problems.append(f"{cid}: refers to frames of another recording")
            if not np.array_equal(f_idx[r], idx[c]) or not np.array_equal(f_t[r], t[c]):
                problems.append(f"{cid}: frame_indices / t_ns differ from the frames table")
    return problems + count_problems(ds)


def count_problems(ds: AndDataset) -> list[str]:
    """meta/recordings.json (clips and split per recording) and meta/info.json counts
    against the clips tables' rows and the frames tables' rows in meta/shards.json."""
    held = Counter()  # (recording, split) -> clips in the clips tables
    for shard in ds.shards:
        t = ds.read_table(shard.clips, "clips", ["recording_id", "split"])
        held.update(zip(t["recording_id"].to_pylist(), t["split"].to_pylist(), strict=True))
    recs, problems = ds._json("meta/recordings.json"), []  # read as it is: any field
    recs = {k: v for k, v in recs.items() if isinstance(v, dict)} if isinstance(recs, dict) else {}
    for rid, split in sorted(held):
        if rid not in recs or recs[rid].get("split") != split:
            where = "is not listed" if rid not in recs else f"is in split {recs[rid].get('split')}"
            problems.append(f"meta/recordings.json: {rid} {where}; the clips tables hold "
                            f"{held[rid, split]} of its clips in split {split}")  # fmt: skip
    for rid, rec in sorted(recs.items()):
        n = sum(v for (r, _), v in held.items() if r == rid)
        if rec.get("clips") != n:
            problems.append(f"meta/recordings.json: {rid}: {rec['clips']} clips, the clips "
                            f"tables hold {n}")  # fmt: skip
    counts, splits = ds.info.get("counts") or {}, Counter()
    for (_, split), v in held.items():
        splits[split] += v
    said = {k: v for k, v in (counts.get("clips") or {}).items() if v != 0}
    if said != dict(splits):
        problems.append(f"meta/info.json: counts.clips is {dict(sorted(said.items()))}, the "
                        f"clips tables hold {dict(sorted(splits.items()))}")  # fmt: skip
    frames = sum(int(e["rows"]) for e in ds.files if e["table"] == "frames")
    for key, n in (("recordings", len(recs)), ("frames_stored", frames)):
        if key in counts and counts[key] != n:
            problems.append(f"meta/info.json: counts.{key} is {counts[key]}, the dataset has {n}")
    return problems


def _orthonormal(R: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    with np.errstate(invalid="ignore"):  # NaN poses are reported, not warned about
        err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
        return (err < tol) & (np.abs(np.linalg.det(R) - 1) < tol)


def _check_poses(ds: AndDataset) -> list[str]:
    problems = []
    for shard in ds.shards:
        frames = ds.read_table(shard.frames, "frames", ["world_T_camera", "K", "width", "height"])
        T = fixed_to_numpy(frames["world_T_camera"], (4, 4))
        bad = ~(np.isfinite(T).all(axis=(1, 2)) & _orthonormal(T[:, :3, :3]))
        for i in np.flatnonzero(bad)[:20]:
            problems.append(
                f"shard {shard.number:05d} frame row {i}: world_T_camera is not a "
                "finite rigid transform"
            )
        K = fixed_to_numpy(frames["K"], (3, 3))
        w, h = frames["width"].to_numpy(), frames["height"].to_numpy()
        for i in np.flatnonzero(~_pinhole_ok(K, w, h))[:20]:
            problems.append(
                f"shard {shard.number:05d} frame row {i}: K (fx {K[i, 0, 0]:g}, fy {K[i, 1, 1]:g}, "
                f"cx {K[i, 0, 2]:g}, cy {K[i, 1, 2]:g}, skew {K[i, 0, 1]:g}) is not the "
                f"pinhole of a {w[i]}x{h[i]} frame (focal lengths within side/{FOCAL_RANGE:g}.."
                f"side*{FOCAL_RANGE:g}, no skew, principal point inside the frame)"
            )
        clips = ds.read_table(shard.clips, "clips")
        P = fixed_to_numpy(clips["canon_T_camera"], (ds.T, 4, 4))
        h = fixed_to_numpy(clips["poses_9d"], (ds.T, 9))
        ids = clips["clip_id"].to_pylist()
        finite = np.isfinite(P).all(axis=(1, 2, 3)) & np.isfinite(h).all(axis=(1, 2))
        rigid = _orthonormal(P[:, :, :3, :3]).all(axis=1)
        anchor = np.abs(P[:, ds.past - 1, :3, 3]).max(axis=1) < 1e-9
        consistent = np.abs(poses_to_9d(P) - h).max(axis=(1, 2)) < 1e-5
        for c in np.flatnonzero(~(finite & rigid & anchor & consistent))[:20]:
            why = (
                "not finite"
                if not finite[c]
                else "not rigid"
                if not rigid[c]
                else "anchor pose not at the origin"
                if not anchor[c]
                else "poses_9d differ from canon_T_camera"
            )
            problems.append(f"{ids[c]}: {why}")
    return problems


def _pinhole_ok(K: np.ndarray, w: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Per frame: K (N, 3, 3) is a pinhole a w x h frame can have (finite, focal lengths
    within [side / FOCAL_RANGE, side * FOCAL_RANGE], no skew, last row 0 0 1, principal
    point inside the frame)."""
    side = np.maximum(w, h).astype(np.float64)
    with np.errstate(invalid="ignore"):
        fx, fy, cx, cy = K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]
        return (
            np.isfinite(K).all(axis=(1, 2))
            & (np.minimum(fx, fy) >= side / FOCAL_RANGE)
            & (np.maximum(fx, fy) <= side * FOCAL_RANGE)
            & (np.abs(K[:, 0, 1]) < 1e-9)
            & (np.abs(K[:, 1, 0]) < 1e-9)
            & np.all(K[:, 2] == [0.0, 0.0, 1.0], axis=1)
            & (cx >= -0.5)
            & (cx <= w - 0.5)
            & (cy >= -0.5)
            & (cy <= h - 0.5)
        )


def _deg(x) -> np.ndarray:
    return np.degrees(np.asarray(x))


def _clip_geometry(P, W, world_T_camera, gravity, goal, anchor) -> list[str]:
    """Why one clip's geometry is wrong (empty when right): P (T, 4, 4) canon_T_camera,
    W (4, 4) world_T_canon, world_T_camera (T, 4, 4) and gravity (T, 3) of its frames."""
    why = []
    composed = W[None] @ P
    dt = np.linalg.norm(composed[:, :3, 3] - world_T_camera[:, :3, 3], axis=1)
    dR = _deg(geodesic_angle(np.swapaxes(composed[:, :3, :3], 1, 2) @ world_T_camera[:, :3, :3]))
    if not (dt.max() <= POSE_TOL_M and dR.max() <= ANGLE_TOL_DEG):  # NaN fails too
        k = int(np.argmax(np.nan_to_num(dt + dR, nan=np.inf)))
        why.append(
            f"world_T_canon @ canon_T_camera differs from the frames' world_T_camera "
            f"(frame {k}: {dt[k]:.3g} m, {dR[k]:.3g} deg)"
        )
    up = -gravity[anchor] / np.linalg.norm(gravity[anchor])
    tilt = _deg(np.arccos(np.clip(W[:3, 1] @ up, -1, 1)))
    if not tilt <= ANGLE_TOL_DEG:
        why.append(f"canonical Y axis is {tilt:.3g} deg from up (against gravity)")
    view = P[anchor, :3, 2]
    heading = _deg(np.arctan2(view[0], view[2]))
    if not abs(heading) <= ANGLE_TOL_DEG:
        why.append(f"anchor heading is {heading:.3g} deg, expected 0")
    miss = np.linalg.norm(goal - P[-1, :3, 3])
    if not miss <= POSE_TOL_M:
        why.append(f"goal is {miss:.3g} m from the last future translation")
    return why


def _check_geometry(ds: AndDataset) -> list[str]:
    """The canonical frame of every clip against its frames' poses and gravity."""
    problems = []
    for shard in ds.shards:
        frames = ds.read_table(shard.frames, "frames", ["world_T_camera", "gravity_world"])
        Tw = fixed_to_numpy(frames["world_T_camera"], (4, 4))
        g = fixed_to_numpy(frames["gravity_world"], (3,))
        clips = ds.read_table(shard.clips, "clips")
        rows = fixed_to_numpy(clips["frame_rows"], (ds.T,))
        P = fixed_to_numpy(clips["canon_T_camera"], (ds.T, 4, 4))
        W = fixed_to_numpy(clips["world_T_canon"], (4, 4))
        goal = fixed_to_numpy(clips["goal"], (3,))
        found = []
        for c, cid in enumerate(clips["clip_id"].to_pylist()):
            r = rows[c]
            for why in _clip_geometry(P[c], W[c], Tw[r], g[r], goal[c], ds.past - 1):
                found.append(f"{cid}: {why}")
        problems += found[:MAX_PER_SHARD]
    return problems


def _check_frames(ds: AndDataset) -> list[str]:
    """Decode every stored JPEG (and depth map, where stored) and compare its size with the
    frames table; then find every clip's frames as the loader does (row group and row from
    the file's row-group metadata, ``reader.locate_row``) and check they are the clip's."""
    problems = []
    for shard in ds.shards:
        pf = ds.open_parquet(shard.frames, "frames")
        found, row = [], 0
        cols = ["recording_id", "frame_index", "jpeg", "width", "height"]
        has_depth = DEPTH_SHARD_COLUMN in pf.schema_arrow.names
        by_group = []  # (recording_id, frame_index) per row, per row group
        for g in range(pf.metadata.num_row_groups):
            t = read_row_group(
                pf, g, cols + ([DEPTH_SHARD_COLUMN] if has_depth else []), shard.frames
            )
            depth = t[DEPTH_SHARD_COLUMN].to_pylist() if has_depth else [None] * t.num_rows
            ids = list(
                zip(t["recording_id"].to_pylist(), t["frame_index"].to_pylist(), strict=True)
            )
            by_group.append(ids)
            for rid, fi, blob, w, h, d in zip(
                *(t[k].to_pylist() for k in cols), depth, strict=True
            ):
                where = f"shard {shard.number:05d} frame row {row} ({rid} frame {fi})"
                try:
                    rgb = decode_rgb(blob)
                    if rgb.shape[:2] != (h, w):
                        found.append(
                            f"{where}: JPEG is {rgb.shape[1]}x{rgb.shape[0]}, table says {w}x{h}"
                        )
                except InputError as exc:
                    found.append(f"{where}: {str(exc).split(': ', 1)[-1]}")
                if d is not None:
                    found += _depth_problems(d, w, h, where)
                row += 1
        found += _clip_frames_found(ds, shard, pf, by_group)
        problems += found[:MAX_PER_SHARD]
    return problems


def _clip_frames_found(ds: AndDataset, shard, pf, by_group) -> list[str]:
    """Every clip's frame rows looked up as the loader looks them up."""
    starts = row_group_starts(pf)
    clips = ds.read_table(shard.clips, "clips", ["clip_id", "recording_id", "frame_rows"])
    rows = fixed_to_numpy(clips["frame_rows"], (ds.T,))
    idx = fixed_to_numpy(
        ds.read_table(shard.clips, "clips", ["frame_indices"])["frame_indices"], (ds.T,)
    )
    found = []
    for c, (cid, rid) in enumerate(
        zip(clips["clip_id"].to_pylist(), clips["recording_id"].to_pylist(), strict=True)
    ):
        for k, row in enumerate(rows[c].tolist()):
            try:
                g, i = locate_row(starts, row, shard.frames)
            except InputError as exc:
                found.append(f"{cid}: {str(exc).split(': ', 1)[-1]}")
                break
            if by_group[g][i] != (rid, int(idx[c, k])):
                found.append(
                    f"{cid}: frame row {row} (row group {g}, row {i}) holds {by_group[g][i][0]} "
                    f"frame {by_group[g][i][1]}, the clip names {rid} frame {int(idx[c, k])}"
                )
                break
    return found


def _depth_problems(data: bytes, w: int, h: int, where: str) -> list[str]:
    """A stored depth map that does not decode as 16-bit millimetres of the frame's size."""
    try:
        depth = decode_depth_png(data)
    except InputError as exc:
        return [f"{where}: {str(exc).split(': ', 1)[-1]}"]
    if depth.shape != (h, w):
        return [f"{where}: depth is {depth.shape[1]}x{depth.shape[0]}, table says {w}x{h}"]
    return []


def _check_depth_headers(ds: AndDataset) -> list[str]:
    """Every stored depth map is a 16-bit PNG of its frame's size (from the PNG header)."""
    problems = []
    for shard in ds.shards:
        pf = ds.open_parquet(shard.frames, "frames")
        if DEPTH_SHARD_COLUMN not in pf.schema_arrow.names:
            continue
        cols = ["recording_id", "frame_index", "width", "height", DEPTH_SHARD_COLUMN]
        t = ds.read_table(shard.frames, "frames", cols)
        found = []
        for row, (rid, fi, w, h, d) in enumerate(
            zip(*(t[k].to_pylist() for k in cols), strict=True)
        ):
            problem = None if d is None else png_header_problem(d, w, h)
            if problem is not None:
                found.append(
                    f"shard {shard.number:05d} frame row {row} ({rid} frame {fi}): {problem}"
                )
        problems += found[:MAX_PER_SHARD]
    return problems


def validate_dataset(root, deep: bool = False) -> Report:
    """Check ``root`` class by class; ``deep`` also decodes every frame."""
    ds = AndDataset(root)
    report = Report()
    privacy = lambda ds: privacy_problems(ds, deep)  # noqa: E731
    checks = [_check_files, _check_schema, _check_references, privacy, _check_poses]
    checks += [_check_geometry, _check_depth_headers] + ([_check_frames] if deep else [])
    for name, check in zip(CLASSES, checks, strict=False):
        problems = check(ds)
        report.checked[name] = len(ds.files) if name in ("files", "schema") else len(ds.shards)
        if problems:
            report.failed_class, report.problems = name, problems
            return report
    return report
