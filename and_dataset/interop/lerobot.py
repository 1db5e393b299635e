"""Export an AND dataset as a LeRobot v3 dataset (``codebase_version`` v3.0, images in Parquet).

Episodes are the recordings (cut where their stored frames have a gap; lerobot_timing);
a LeRobot frame is a stored AND frame, at the stored frame rate. The JPEGs are copied
as they are into Hugging Face ``Image`` cells. ``meta/info.json`` holds, under ``and``,
the ``delta_timestamps`` that give each sample the window of an AND clip anchored at it.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from and_dataset.core.atomic import OutputKind, building, check_output, json_field
from and_dataset.core.errors import InputError
from and_dataset.core.jpeg import decode_rgb
from and_dataset.interop.lerobot_timing import Timing, one, timing
from and_dataset.interop.release_export import recording_frames
from and_dataset.shards.export import check_source, privacy, source_name
from and_dataset.shards.reader import AndDataset, fixed_to_numpy

LEROBOT = OutputKind(
    "a LeRobot export",
    json_field("meta/info.json", "and_export", "lerobot"),
    files=(
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-<n>/file-<n>.parquet",
        "data/chunk-<n>/file-<n>.parquet",
    ),
)
CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)
DATA_FILE_MB = 100  # a data file is closed once it passes this (LeRobot's default)
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # LeRobot's stats quantiles q01 ... q99
IMAGE_STAT_FRAMES = 100  # evenly spaced frames per episode for the image statistics
TASK = "walk"
IMAGE_KEY = "observation.images.rgb"
POSE_NAMES = ["tx", "ty", "tz", "r00", "r10", "r20", "r01", "r11", "r21"]
VECTORS = {  # key: (dtype, length, names)
    "observation.state": ("float32", 9, POSE_NAMES),
    "observation.world_T_camera": ("float64", 16, [f"m{i}{j}" for i in range(4) for j in range(4)]),
    "observation.intrinsics": ("float32", 9, [f"k{i}{j}" for i in range(3) for j in range(3)]),
    "observation.gravity_world": ("float32", 3, ["x", "y", "z"]),
}
SCALARS = {
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
    "source_frame_index": "int64",
}


@dataclass
class Episode:
    """One run of consecutive stored frames of one recording."""

    recording_id: str
    location: str
    split: str
    frame_index: np.ndarray  # (n,) int64, the recording's frame indices
    columns: dict  # name: (n, ...) array, or list of JPEG bytes for "jpeg"
    where: list[str]  # each frame's shard file and frame, for messages


def _stats(values: np.ndarray) -> dict:
    """LeRobot's per-dimension statistics of ``values`` (n, d): min, max, mean, std, count, q."""
    v = values.astype(np.float64)
    out = {
        "min": v.min(0),
        "max": v.max(0),
        "mean": v.mean(0),
        "std": v.std(0),
        "count": np.array([len(v)]),
    }
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(v, q, axis=0)
    return out


def _image_stats(jpegs: list[bytes], where: list[str]) -> dict:
    """Per-channel statistics in [0, 1] of evenly spaced frames, shaped (3, 1, 1)."""
    picks = np.unique(np.round(np.linspace(0, len(jpegs) - 1, IMAGE_STAT_FRAMES)).astype(int))
    rgb = [decode_rgb(jpegs[i], where=where[i]) for i in picks]
    pixels = np.concatenate([im.reshape(-1, 3) for im in rgb]).astype(np.float64) / 255.0
    out = {k: v.reshape(3, 1, 1) for k, v in _stats(pixels).items() if k != "count"}
    out["count"] = np.array([len(picks)])
    return out


def _episodes(
    ds: AndDataset, clips: pa.Table, tm: Timing, allow_unblurred: bool
) -> Iterator[Episode]:
    """Episodes in split order (train, val, test), recordings in dataset order; each a run
    of one phase of the recording's stored-frame step, frames one step apart."""
    order = {"train": 0, "val": 1, "test": 2}
    by_rec: dict[str, tuple[str, str, set]] = {}
    for rid, loc, split, shard in zip(
        clips["recording_id"].to_pylist(),
        clips["location"].to_pylist(),
        clips["split"].to_pylist(),
        clips["shard"].to_pylist(),
        strict=True,
    ):
        by_rec.setdefault(rid, (loc, split, set()))[2].add(shard)
    recordings = sorted(by_rec, key=lambda r: order.get(by_rec[r][1], 3))
    for rid in recordings:
        loc, split, shards = by_rec[rid]
        step, gap_ns = tm.steps[rid], 1.5 * tm.steps[rid] * 1e9 / tm.rates[rid]
        f = recording_frames(ds, rid, allow_unblurred, sorted(shards), optional=())
        where = f["where"]
        frames = {k: f[k] for k in ("frame_index", "t_ns", "jpeg", "gravity_world")}
        frames["K"] = f["K"].reshape(-1, 9)
        frames["world_T_camera"] = f["world_T_camera"].reshape(-1, 16)
        by_phase = np.lexsort((frames["frame_index"], frames["frame_index"] % step))
        frames = {
            k: [v[i] for i in by_phase] if k == "jpeg" else v[by_phase] for k, v in frames.items()
        }
        where = [where[i] for i in by_phase]
        cut = (np.diff(frames["frame_index"]) != step) | (np.diff(frames["t_ns"]) > gap_ns)
        bounds = [0, *(np.flatnonzero(cut) + 1).tolist(), len(frames["frame_index"])]
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            cols = {k: v[a:b] for k, v in frames.items()}
            yield Episode(rid, loc, split, cols["frame_index"], cols, where[a:b])


def _episode_table(ep: Episode, episode_index: int, first_index: int) -> tuple[pa.Table, dict]:
    """The episode's data rows and their LeRobot statistics."""
    n = len(ep.frame_index)
    c = ep.columns
    T = c["world_T_camera"].reshape(n, 4, 4)
    state = np.concatenate([T[:, :3, 3], T[:, :3, 0], T[:, :3, 1]], axis=1)  # [t | R0 | R1]
    values = {
        "observation.state": state,
        "observation.world_T_camera": c["world_T_camera"],
        "observation.intrinsics": c["K"],
        "observation.gravity_world": c["gravity_world"],
        "timestamp": (c["t_ns"] - c["t_ns"][0]) / 1e9,
        "frame_index": np.arange(n),
        "episode_index": np.full(n, episode_index),
        "index": np.arange(first_index, first_index + n),
        "task_index": np.zeros(n, np.int64),
        "source_frame_index": ep.frame_index,
    }
    arrays, names = [], []
    image = pa.StructArray.from_arrays(
        [pa.array(c["jpeg"], pa.binary()), pa.nulls(n, pa.string())], ["bytes", "path"]
    )
    arrays.append(image)
    names.append(IMAGE_KEY)
    stats = {IMAGE_KEY: _image_stats(c["jpeg"], ep.where)}
    for key, (dtype, length, _) in VECTORS.items():
        v = np.ascontiguousarray(values[key], dtype=dtype).reshape(n, length)
        arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(v.ravel()), length))
        names.append(key)
        stats[key] = _stats(v)
    for key, dtype in SCALARS.items():
        v = np.asarray(values[key]).astype(dtype)
        arrays.append(pa.array(v))
        names.append(key)
        stats[key] = _stats(v.reshape(n, 1))
    return pa.Table.from_arrays(arrays, names=names), stats


def _features(height: int, width: int) -> dict:
    feats = {IMAGE_KEY: {"dtype": "image", "shape": [height, width, 3],
                         "names": ["height", "width", "channels"]}}  # fmt: skip
    for key, (dtype, length, names) in VECTORS.items():
        feats[key] = {"dtype": dtype, "shape": [length], "names": names}
    for key, dtype in SCALARS.items():
        feats[key] = {"dtype": dtype, "shape": [1], "names": None}
    return feats


def _hf_metadata(features: dict) -> bytes:
    """The ``huggingface`` schema metadata, so ``datasets`` reads images as ``Image``."""
    hf = {}
    for key, ft in features.items():
        if ft["dtype"] == "image":
            hf[key] = {"_type": "Image"}
        elif ft["shape"] == [1]:
            hf[key] = {"dtype": ft["dtype"], "_type": "Value"}
        else:
            value = {"dtype": ft["dtype"], "_type": "Value"}
            hf[key] = {"feature": value, "length": ft["shape"][0], "_type": "List"}
    return json.dumps({"info": {"features": hf}}).encode()


def _tolist(stats: dict) -> dict:
    return {k: {s: np.asarray(v).tolist() for s, v in st.items()} for k, st in stats.items()}


def _all_stats(per_episode: list[dict], tables: list[dict]) -> dict:
    """Dataset statistics: numeric features over every frame, images over the samples."""
    out = {}
    for key in per_episode[0]:
        if key == IMAGE_KEY:
            counts = np.array([s[key]["count"][0] for s in per_episode], np.float64)
            w = counts / counts.sum()
            mean = sum(wi * s[key]["mean"] for wi, s in zip(w, per_episode, strict=True))
            second = sum(
                wi * (s[key]["std"] ** 2 + s[key]["mean"] ** 2)
                for wi, s in zip(w, per_episode, strict=True)
            )
            img = {"mean": mean, "std": np.sqrt(np.maximum(second - mean**2, 0.0))}
            img["min"] = np.min([s[key]["min"] for s in per_episode], axis=0)
            img["max"] = np.max([s[key]["max"] for s in per_episode], axis=0)
            for q in QUANTILES:  # count-weighted mean of the episodes' quantiles (as LeRobot)
                name = f"q{round(q * 100):02d}"
                img[name] = sum(wi * s[key][name] for wi, s in zip(w, per_episode, strict=True))
            img["count"] = np.array([int(counts.sum())])
            out[key] = img
            continue
        rows = np.concatenate([t[key] for t in tables])
        out[key] = _stats(rows)
    return out


def fixed_or_scalar(column) -> np.ndarray:
    """(n, d) values of a fixed-size-list column, (n, 1) of a scalar one."""
    arr = column.combine_chunks() if hasattr(column, "combine_chunks") else column
    if pa.types.is_fixed_size_list(arr.type):
        return fixed_to_numpy(arr, (arr.type.list_size,))
    return arr.to_numpy(zero_copy_only=False).reshape(-1, 1)


def _tasks_table() -> pa.Table:
    """``meta/tasks.parquet`` as pandas writes it: the task strings are the index."""
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
    }  # fmt: skip
    table = pa.table({"task_index": pa.array([0], pa.int64()), "__index_level_0__": [TASK]})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


class _DataFiles:
    """``data/chunk-CCC/file-FFF.parquet``: episodes appended, a new file past the size."""

    def __init__(self, root: Path, metadata: bytes):
        self.root, self.metadata = root, metadata
        self.chunk = self.file = 0
        self.writer = None

    def path(self) -> Path:
        return self.root / "data" / f"chunk-{self.chunk:03d}" / f"file-{self.file:03d}.parquet"

    def write(self, table: pa.Table) -> tuple[int, int]:
        table = table.replace_schema_metadata({b"huggingface": self.metadata})
        if self.writer is None:
            self.path().parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(self.path(), table.schema, compression="zstd")
        self.writer.write_table(table, row_group_size=64)
        where = (self.chunk, self.file)
        if self.path().stat().st_size > DATA_FILE_MB * 2**20:
            self.close()
            self.chunk, self.file = divmod(self.chunk * CHUNKS_SIZE + self.file + 1, CHUNKS_SIZE)
        return where

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def export_lerobot(
    root: Path | str,
    out: Path,
    progress: bool = True,
    overwrite: bool = False,
    allow_unblurred: bool = False,
) -> dict:
    """Write ``out`` as a LeRobot v3 dataset; returns its ``meta/info.json``, whose
    ``and.privacy`` is the dataset's privacy record. A dataset with unblurred frames is
    refused unless ``allow_unblurred``."""
    out = Path(out)
    check_output(out, LEROBOT, overwrite, inputs=[] if isinstance(root, str) else [root])
    ds = AndDataset(root)
    check_source(ds)
    record = privacy(ds, allow_unblurred)
    clips = ds.clips(columns=["recording_id", "location", "split", "frame_indices", "t_ns"])
    if clips.num_rows == 0:
        raise InputError("the dataset has no clips to export", ds.root)
    tm = timing(ds, clips)
    features = _features(int(ds.info["image"]["height"]), int(ds.info["image"]["width"]))
    with building(out, LEROBOT, overwrite) as tmp:
        data = _DataFiles(tmp, _hf_metadata(features))
        rows, ep_stats, numeric, index = [], [], [], 0
        splits: dict[str, list[int]] = {}
        episodes = _episodes(ds, clips, tm, allow_unblurred)
        for e, ep in enumerate(
            tqdm(episodes, desc="lerobot", unit="episode", disable=not progress)
        ):
            table, stats = _episode_table(ep, e, index)
            chunk, file = data.write(table)
            n = table.num_rows
            rows.append({
                "episode_index": e, "tasks": [TASK], "length": n,
                "data/chunk_index": chunk, "data/file_index": file,
                "dataset_from_index": index, "dataset_to_index": index + n,
                "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                "recording_id": ep.recording_id, "location": ep.location, "split": ep.split,
                "source_first_frame_index": int(ep.frame_index[0]),
                **{f"stats/{k}/{s}": np.asarray(v).tolist()
                   for k, st in stats.items() for s, v in st.items()},
            })  # fmt: skip
            ep_stats.append(stats)
            numeric.append({k: fixed_or_scalar(table[k]) for k in stats if k != IMAGE_KEY})
            splits.setdefault(ep.split, []).append(e)
            index += n
        data.close()
        ep_path = tmp / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
        ep_path.parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(rows), ep_path, compression="zstd")
        pq.write_table(_tasks_table(), tmp / "meta" / "tasks.parquet")
        (tmp / "meta" / "stats.json").write_text(
            json.dumps(_tolist(_all_stats(ep_stats, numeric)), indent=2)
        )
        window = [round(o / tm.fps, 9) for o in tm.offsets]
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": "project_aria",
            "total_episodes": len(rows),
            "total_frames": index,
            "total_tasks": 1,
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILE_MB,
            "video_files_size_in_mb": 200,
            "fps": tm.fps,
            "splits": {s: f"{min(e)}:{max(e) + 1}" for s, e in splits.items()},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": None,
            "features": features,
            "and_export": "lerobot",
            "and": {
                "source": source_name(ds),
                "privacy": record,
                "recording_fps": one(tm.rates.values()),
                "stored_frame_step": one(tm.steps.values()),
                "recordings": {
                    r: {"fps": tm.rates[r], "stored_frame_step": tm.steps[r]} for r in tm.steps
                },
                "clip": ds.info["clip"],
                "clip_offsets": tm.offsets,
                "delta_timestamps": {
                    IMAGE_KEY: window[: ds.past],
                    "observation.state": window,
                    "observation.world_T_camera": window,
                },
            },
        }
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4) + "\n")  # last
    return info
