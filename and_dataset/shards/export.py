"""Export one-row-per-clip shards (frames embedded) for tools that want self-contained rows,
and the checks every export makes of the dataset it reads (``check_source``, ``privacy``,
``check_frame``): an export is published, so it never carries a damaged, unverified or
silently unblurred frame."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from and_dataset.core.atomic import EXPORT, building, check_output
from and_dataset.core.errors import InputError
from and_dataset.core.jpeg import jpeg_problem
from and_dataset.shards.meta import info_problems
from and_dataset.shards.reader import DAMAGED, AndDataset, check_blur_record, fixed_to_numpy
from and_dataset.shards.validate import _shard_files, count_problems

# what an embed-frames export holds besides export.json (listed there: core.atomic.EXPORT)
FILES = ("<n>.parquet", "info.json")
ALLOW_UNBLURRED = "--allow-unblurred"  # how a user of `and-build export` allows it


def check_source(ds: AndDataset) -> None:
    """Refuse a dataset whose shard files disagree with meta/shards.json (size, sha256,
    rows) or whose meta counts disagree with its clips tables (``validate``'s checks),
    naming the first problem and its file."""
    if info := info_problems(ds.info):  # the meta fields first: the counts below read them
        raise InputError(info[0], ds._path("meta/info.json"))
    problems = _shard_files(ds) if ds.remote is None else []  # a remote one is read in parts
    for entry in [] if problems else ds.files:
        rows = ds.open_parquet(ds._path(entry["file"]), entry["table"]).metadata.num_rows
        if rows != entry["rows"]:
            problems.append(f"{entry['file']}: {rows} rows, manifest says {entry['rows']}")
    try:
        problems = problems or count_problems(ds)
    except (KeyError, TypeError, AttributeError, ValueError) as exc:  # info.json's are checked
        raise InputError(
            f"a field the clip counts are read from is missing or not a count ({exc!r:.80})",
            ds._path("meta/recordings.json"),
        ) from exc
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        rel, why = problems[0].split(": ", 1)  # each problem names its file first
        raise InputError(f"{why}{more}; run and-build validate", ds._path(rel))


def privacy(ds: AndDataset, allow_unblurred: bool, option: str = ALLOW_UNBLURRED) -> dict:
    """The dataset's privacy record (meta/info.json) for the export's own metadata; a
    dataset holding frames without a blur record is refused unless ``allow_unblurred``."""
    record = dict(ds.info["privacy"])
    unblurred = int(record["unblurred_frames"])
    if unblurred and not allow_unblurred:
        raise InputError(
            f"{unblurred} frames have no blur record (the dataset was built with "
            "--allow-unblurred); blur the recordings and segment again, or to export your "
            f"own data pass {option}",
            ds.root,
        )
    return record


def check_frame(blob: bytes, record: str | None, allow_unblurred: bool, where: str) -> None:
    """One stored JPEG before an export copies it: the one its blur record names (as the
    loader checks), without a record only where unblurred frames are allowed, and then a
    JPEG that decodes (``core.jpeg.jpeg_problem``)."""
    if record is None:
        if not allow_unblurred:
            raise InputError(
                "frame has no blur record, but meta/info.json counts no unblurred frames; "
                "run and-build validate",
                where,
            )
    else:
        check_blur_record(blob, record, where)
        return  # the bytes blur wrote and checked: decoding them again would only cost time
    if (problem := jpeg_problem(blob)) is not None:
        raise InputError(problem, where)


def check_stored_frames(ds: AndDataset) -> None:
    """Every stored JPEG checked as ``check_frame`` does (unblurred ones allowed: the
    export keeps the dataset's privacy record), for exports that copy shards whole."""
    for shard in ds.shards:
        t = ds.read_table(
            shard.frames, "frames", ["recording_id", "frame_index", "jpeg", "blur_record"]
        )
        ids = zip(t["recording_id"].to_pylist(), t["frame_index"].to_pylist(), strict=True)
        for n, (rid, fi) in enumerate(ids):
            where = f"{shard.frames}: {rid} frame {fi}"
            check_frame(t["jpeg"][n].as_py(), t["blur_record"][n].as_py(), True, where)


def _clip_jpegs(ds: AndDataset, shard, clips: pa.Table, allow_unblurred: bool) -> pa.Array:
    """The T JPEGs of every clip of ``shard``, each row checked to be the frame the clip
    names (recording, frame index, time) and the JPEG its blur record names."""
    cols = ["recording_id", "frame_index", "t_ns", "jpeg", "blur_record"]
    frames = ds.read_table(shard.frames, "frames", cols)
    f_rid = frames["recording_id"].to_pylist()
    f_idx, f_t = frames["frame_index"].to_numpy(), frames["t_ns"].to_numpy()
    jpeg, record = frames["jpeg"], frames["blur_record"].to_pylist()
    rows = fixed_to_numpy(clips["frame_rows"], (ds.T,))
    idx = fixed_to_numpy(clips["frame_indices"], (ds.T,))
    t_ns = fixed_to_numpy(clips["t_ns"], (ds.T,))
    out, checked = [], set()
    for c, rid in enumerate(clips["recording_id"].to_pylist()):
        for k, r in enumerate(rows[c].tolist()):
            where = f"{shard.frames}: {rid} frame {int(idx[c, k])}"
            if not 0 <= r < len(f_idx):
                raise InputError(f"frame row {r} is outside the shard's {len(f_idx)} rows", where)
            if (f_rid[r], f_idx[r], f_t[r]) != (rid, idx[c, k], t_ns[c, k]):
                raise InputError(
                    f"frame row {r} holds {f_rid[r]} frame {int(f_idx[r])} (t_ns {int(f_t[r])}), "
                    f"not the clip's frame (t_ns {int(t_ns[c, k])}): {DAMAGED}",
                    where,
                )
            if r not in checked:
                check_frame(jpeg[r].as_py(), record[r], allow_unblurred, where)
                checked.add(r)
        out.append([jpeg[int(r)].as_py() for r in rows[c]])
    return pa.array(out, pa.list_(pa.binary(), ds.T))


def export_embedded(
    root: Path, out: Path, progress: bool = True, overwrite: bool = False
) -> list[Path]:
    """Write ``out/NNNNN.parquet``: every clip column plus ``jpegs`` (list of T JPEGs);
    an existing export there is replaced only with ``overwrite``. ``info.json`` is the
    dataset's, its privacy record included, with ``source`` the dataset's folder name."""
    out = Path(out)
    check_output(out, EXPORT, overwrite, inputs=[root])
    ds = AndDataset(root)
    check_source(ds)
    allow = bool(int(ds.info["privacy"]["unblurred_frames"]))  # info.json keeps the record
    written = []
    with building(out, EXPORT, overwrite) as tmp:
        for shard in tqdm(ds.shards, desc="export", unit="shard", disable=not progress):
            clips = ds.read_table(shard.clips, "clips")
            table = clips.append_column("jpegs", _clip_jpegs(ds, shard, clips, allow))
            table = table.replace_schema_metadata(
                {**(clips.schema.metadata or {}), b"and.export": b"embed-frames"}
            )
            path = tmp / f"{shard.number:05d}.parquet"
            pq.write_table(table, path, compression="zstd")
            written.append(out / path.name)
        (tmp / "info.json").write_text(
            json.dumps({**ds.info, "source": source_name(ds)}, indent=2, sort_keys=True)
        )
        marker = {"format": "and-export", "kind": "embed-frames", "shards": len(written)}
        marker["file_patterns"] = list(FILES)
        (tmp / "export.json").write_text(json.dumps(marker, indent=2) + "\n")  # last
    return written


def source_name(ds: AndDataset) -> str:
    """The dataset an export came from as its metadata names it: the folder's name (or a
    remote root's last path part), never a local absolute path."""
    root = str(ds.root).rstrip("/")
    return Path(root).resolve().name if ds.remote is None else root.rsplit("/", 1)[-1]
