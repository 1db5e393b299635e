"""``and-build validate``: every checksum, schema, frame reference and pose of a dataset.

Checks run class by class (files, schema, references, poses); the first class with
problems stops the run and is reported with every problem of that class.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from and_dataset.errors import InputError
from and_dataset.geometry.rotations import poses_to_9d
from and_dataset.provenance import sha256_file
from and_dataset.shards.reader import AndDataset, fixed_to_numpy

CLASSES = ("files", "schema", "references", "poses")


@dataclass
class Report:
    failed_class: str | None = None
    problems: list[str] = field(default_factory=list)
    checked: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.failed_class is None


def _check_files(ds: AndDataset) -> list[str]:
    problems = []
    for entry in ds.files:
        path = ds.root / entry["file"]
        if not path.is_file():
            problems.append(f"{entry['file']}: missing")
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
    return problems


def _orthonormal(R: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    eye = np.eye(3)
    err = np.abs(np.swapaxes(R, -1, -2) @ R - eye).max(axis=(-2, -1))
    return (err < tol) & (np.abs(np.linalg.det(R) - 1) < tol)


def _check_poses(ds: AndDataset) -> list[str]:
    problems = []
    for shard in ds.shards:
        frames = ds.read_table(shard.frames, "frames", ["world_T_camera", "K"])
        T = fixed_to_numpy(frames["world_T_camera"], (4, 4))
        bad = ~(np.isfinite(T).all(axis=(1, 2)) & _orthonormal(T[:, :3, :3]))
        for i in np.flatnonzero(bad)[:20]:
            problems.append(
                f"shard {shard.number:05d} frame row {i}: world_T_camera is not a "
                "finite rigid transform"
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


def validate_dataset(root) -> Report:
    ds = AndDataset(root)
    report = Report()
    for name, check in zip(
        CLASSES, (_check_files, _check_schema, _check_references, _check_poses), strict=True
    ):
        problems = check(ds)
        report.checked[name] = len(ds.files) if name in ("files", "schema") else len(ds.shards)
        if problems:
            report.failed_class, report.problems = name, problems
            return report
    return report
