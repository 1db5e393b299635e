"""Read an AND dataset: meta/, shards (schema-checked), clips with their frames."""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from urllib.parse import unquote, urlsplit

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from and_dataset.core.checks import SPLITS
from and_dataset.core.errors import InputError
from and_dataset.core.provenance import sha256_bytes
from and_dataset.core.untrusted import contained, read_regular, relative_path_problem
from and_dataset.shards import schema as shard_schema
from and_dataset.shards.meta import recordings_problems, stats_problems
from and_dataset.storage.remote import RemoteRoot, is_connection_error, is_remote, reason_of

MAX_META_BYTES = 2**31  # a local meta/*.json file (a FIFO or device is refused unread)
DAMAGED = (
    "the file was changed or damaged after the build "
    "(and-build validate --deep lists every damaged file)"
)
BLUR_MISMATCH = "JPEG is not the one its blur record names"


def matches_blur_record(blob: bytes, record: str | None) -> bool:
    """True unless a stored JPEG has a ``blur_record`` (the sha256 of the JPEG blur wrote)
    that its bytes do not hash to; a frame without a record has nothing to compare."""
    return record is None or sha256_bytes(blob) == record


def check_blur_record(blob: bytes, record: str | None, where: str) -> None:
    """Refuse a stored JPEG that is not the one its blur record names (the readers' check
    before they show or decode a frame; ``where`` names the shard and frame)."""
    if not matches_blur_record(blob, record):
        raise InputError(f"{BLUR_MISMATCH}: {DAMAGED}", where)


def _read_json(path: Path, text: bytes | None = None):
    try:
        return json.loads(read_regular(path, MAX_META_BYTES) if text is None else text)
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from exc
    except (ValueError, RecursionError) as exc:  # RecursionError: nested too deep
        raise InputError(f"not valid JSON ({str(exc)[:160]})", path) from exc


@dataclass(frozen=True)
class ShardFiles:
    number: int
    frames: Path | str  # a str URL for a remote root
    clips: Path | str


class AndDataset:
    """A built dataset folder or URL (s3://, gs://, hf://, http(s)://: ``interop.remote``).
    Shards are opened lazily and checked against the schema; a shard whose size (for a
    remote root: the size its store lists) is not the one meta/shards.json lists is refused
    when it opens, and a clips or points
    table is read whole once and refused unless its sha256 is the listed one (a frames
    shard is large: the loader checks each JPEG against its blur record instead)."""

    def __init__(self, root: Path | str, cache_dir: Path | None = None, block_bytes=None):
        self.remote = None
        if isinstance(root, str) and root.startswith("file://"):  # a local folder's URL
            root = Path(unquote(urlsplit(root).path))
        if is_remote(root):
            opts = {} if block_bytes is None else {"block_bytes": int(block_bytes)}
            self.remote = RemoteRoot(str(root), cache_dir, **opts)
            self.root = self.remote.url
        else:
            if not Path(root).is_dir():  # named as the caller gave it
                exists = Path(root).exists()
                why = "is a file, not a dataset folder" if exists else "dataset folder not found"
                raise InputError(why, root)
            self.root = Path(root).absolute()  # shards open later, maybe after a chdir
        if not self._is_file("meta/info.json"):
            if self.remote is None and (self.root / "meta/info.json").exists():
                raise InputError("is not a file: a damaged dataset", self.root / "meta/info.json")
            raise InputError("not a complete AND dataset (no meta/info.json)", self.root)
        info_path = self._path("meta/info.json")
        self.info = self._json("meta/info.json")
        if not isinstance(self.info, dict):
            raise InputError("not a JSON object", info_path)
        if self.info.get("format") != shard_schema.DATASET_FORMAT:
            raise InputError(f"not an AND dataset (format {self.info.get('format')!r})", info_path)
        found = str(self.info.get("schema_version", "0"))
        if not all(part.isdigit() for part in found.split(".")):
            raise InputError(f"schema_version {found!r:.40} is not a version number", info_path)
        if shard_schema.major(found) != shard_schema.major(shard_schema.version()):
            raise InputError(
                f"dataset schema version {found} is not readable by this toolkit (reads "
                f"{shard_schema.major(shard_schema.version())}.x)",
                info_path,
            )
        self.files = self._checked_entries(self._json("meta/shards.json"))
        self._entries = {e["file"]: e for e in self.files}
        self._verified: set[str] = set()  # tables read whole whose sha256 matched
        clip = self.info.get("clip")
        counts = [clip.get(k) for k in ("past", "future")] if isinstance(clip, dict) else []
        if not (
            len(counts) == 2
            and all(
                isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= 4096 for n in counts
            )
        ):
            raise InputError(f"clip past / future are not frame counts: {clip!r:.80}", info_path)
        self.past, self.future = counts
        privacy, image = self.info.get("privacy"), self.info.get("image")
        unblurred = privacy.get("unblurred_frames") if isinstance(privacy, dict) else None
        if not (isinstance(unblurred, int) and not isinstance(unblurred, bool) and unblurred >= 0):
            raise InputError(f"privacy.unblurred_frames is not a count: {privacy!r:.80}", info_path)
        sizes = [image.get(k) for k in ("width", "height")] if isinstance(image, dict) else []
        if not (len(sizes) == 2 and all(isinstance(n, int) and 0 < n <= 2**16 for n in sizes)):
            raise InputError(f"image width / height are not sizes: {image!r:.80}", info_path)
        self.T = self.past + self.future

    @cached_property
    def recordings(self) -> dict[str, dict]:
        """meta/recordings.json: per recording location, split, fps, counts, statistics."""
        return self._checked_json("meta/recordings.json", recordings_problems)

    def stats(self, split: str = "train") -> dict[str, dict]:
        """meta/stats.json of one split (train, val, test) or "all"; normalise with train."""
        stats = self._checked_json("meta/stats.json", stats_problems)
        if split not in stats:
            raise InputError(f"no statistics for split {split!r} (has {sorted(stats)})", self.root)
        return stats[split]

    def _checked_json(self, rel: str, problems_of):
        """A meta JSON file whose first damaged field (``shards.meta``'s checks) is refused."""
        data = self._json(rel)
        if problems := problems_of(data):
            raise InputError(problems[0], self._path(rel))
        return data

    def _checked_entries(self, entries) -> list[dict]:
        """meta/shards.json entries whose paths stay inside the root and whose shard files
        are named ``shards/NNNNN.<table>.parquet`` (a dataset is data, never a pointer to
        other files)."""
        where = self._path("meta/shards.json")
        if not isinstance(entries, list) or not all(
            isinstance(e, dict) and isinstance(e.get("table"), str) for e in entries
        ):
            raise InputError("a list of file entries expected", where)
        for n, e in enumerate(entries):
            kinds = {"file": str, "sha256": str, "bytes": int, "rows": int}
            bad = [k for k, t in kinds.items() if not isinstance(e.get(k), t) or e.get(k) is True]
            if bad or e["bytes"] < 0 or e["rows"] < 0:
                raise InputError(
                    f"entry {n} needs file, sha256, bytes and rows (wrong or missing: "
                    f"{', '.join(bad) or 'a negative count'})",
                    where,
                )
        for e in entries:
            rel = e.get("file")
            if self.remote is None:
                contained(self.root, rel, where)
            elif (problem := relative_path_problem(rel)) is not None:
                raise InputError(f"{problem}; paths in it must stay inside the dataset", where)
            if e.get("table") in ("frames", "clips"):
                _shard_number(rel, e["table"], where)
        return entries

    @cached_property
    def shards(self) -> list[ShardFiles]:
        where = self._path("meta/shards.json")
        numbers = sorted(
            {
                _shard_number(f["file"], f["table"], where)
                for f in self.files
                if f["table"] in ("frames", "clips")
            }
        )
        return [
            ShardFiles(
                n,
                self._path(f"shards/{n:05d}.frames.parquet"),
                self._path(f"shards/{n:05d}.clips.parquet"),
            )
            for n in numbers
        ]

    @cached_property
    def shards_by_number(self) -> dict[int, ShardFiles]:
        return {s.number: s for s in self.shards}

    def _path(self, rel: str) -> Path | str:
        return self.root / rel if self.remote is None else self.remote.join(rel)

    def _is_file(self, rel: str) -> bool:
        return (self.root / rel).is_file() if self.remote is None else self.remote.is_file(rel)

    def _json(self, rel: str):
        """A meta JSON file; reading shards.json of a remote root starts its block cache."""
        if self.remote is None:  # never another dataset's meta through a linked meta/
            return _read_json(contained(self.root, rel, self.root / rel))
        text = self.remote.read_bytes(rel)
        if rel == "meta/shards.json":
            self.remote.start_cache(text)
        return _read_json(self.remote.join(rel), text)

    def _entry(self, path: Path | str) -> dict | None:
        """``path``'s entry in meta/shards.json (None: a file it does not list)."""
        prefix, text = f"{self.root}/", str(path)
        if self.remote is None:
            prefix, text = os.path.normpath(self.root) + os.sep, os.path.normpath(text)
        if not text.startswith(prefix):
            return None
        return self._entries.get(text[len(prefix) :].replace(os.sep, "/"))

    def _check_size(self, path: Path | str, entry: dict | None) -> None:
        """A listed file of another size than meta/shards.json gives is refused before it
        is opened (a remote one by the size its store lists: nothing of it is read)."""
        if entry is None:
            return
        if self.remote is None:
            size = os.stat(path).st_size
            if size != entry["bytes"]:
                why = f"{size} bytes where meta/shards.json lists {entry['bytes']}: {DAMAGED}"
                raise InputError(why, path)
            return
        size = self.remote.size(str(path))
        if size != entry["bytes"]:
            listed = "no size" if size is None else f"a size of {size:,} bytes"
            why = (
                f"the server gives {listed} where meta/shards.json lists {entry['bytes']:,}: "
                "not the file the dataset was built with; refused unread"
            )
            raise InputError(why, path)

    def open_parquet(self, path: Path | str, table: str) -> pq.ParquetFile:
        """Open one shard file, refusing corrupt files, a local file of another size than
        meta/shards.json lists, and other schema versions."""
        with shard_reads(path):
            self._check_size(path, self._entry(path))
            pf = pq.ParquetFile(path if self.remote is None else self.remote.open(str(path)))
        shard_schema.check_shard_schema(pf.schema_arrow, table, self.T, path)
        return pf

    def read_table(self, path: Path, table: str, columns=None) -> pa.Table:
        """A shard table; clips and points files are checked whole against their sha256 in
        meta/shards.json the first time they are read."""
        entry = self._entry(path)
        if table == "frames" or entry is None or entry["file"] in self._verified:
            pf = self.open_parquet(path, table)
        else:
            with shard_reads(path):
                self._check_size(path, entry)
                if self.remote is None:
                    data = read_regular(Path(path), entry["bytes"])
                else:
                    with self.remote.open(str(path)) as f:
                        data = f.read()
                if sha256_bytes(data) != entry["sha256"]:
                    raise InputError(f"sha256 does not match meta/shards.json: {DAMAGED}", path)
                pf = pq.ParquetFile(pa.BufferReader(data))
            shard_schema.check_shard_schema(pf.schema_arrow, table, self.T, path)
            self._verified.add(entry["file"])
        with shard_reads(path):
            return pf.read(columns=columns)

    def clips(self, split: str | None = None, columns=None) -> pa.Table:
        """All clips (optionally of one split: train, val or test), with a ``shard`` column."""
        if split is not None and split not in SPLITS:
            raise InputError(f"no split {split!r} (splits are {', '.join(SPLITS)})", self.root)
        parts = []
        for shard in self.shards:
            t = self.read_table(shard.clips, "clips", columns)
            t = t.append_column("shard", pa.array(np.full(t.num_rows, shard.number, np.int32)))
            parts.append(t)
        table = pa.concat_tables(parts)
        if split is not None:
            table = table.filter(pc.equal(table["split"], split))
        return table

    def points(self, recording_id: str) -> np.ndarray:
        rel = f"points/{recording_id}.parquet"
        if self.remote is None:
            path = contained(self.root, rel, self.root)
        elif (problem := relative_path_problem(rel)) is not None:
            raise InputError(problem, self.root)
        else:
            path = self._path(rel)
        t = self.read_table(path, "points")
        return np.stack([t[k].to_numpy() for k in "xyz"], axis=1)


def _shard_number(rel: str, table: str, where) -> int:
    """The NNNNN of ``shards/NNNNN.<table>.parquet``; any other name is refused in one line."""
    head, _, name = rel.rpartition("/")
    number, _, rest = name.partition(".")
    if head != "shards" or rest != f"{table}.parquet" or not number.isdigit():
        raise InputError(
            f"{table} shard entry {rel!r} is not named shards/NNNNN.{table}.parquet", where
        )
    return int(number)


def fixed_to_numpy(column, shape: tuple[int, ...]) -> np.ndarray:
    """A fixed-size-list column to an array of shape (rows, *shape)."""
    arr = column.combine_chunks() if hasattr(column, "combine_chunks") else column
    values = arr.flatten().to_numpy(zero_copy_only=False)
    return np.array(values, copy=True).reshape((len(arr), *shape))


def row_group_starts(pf: pq.ParquetFile) -> np.ndarray:
    """First row of each row group of ``pf`` and its row count at the end (G + 1,), from
    the file's row-group metadata: groups of any sizes (other writers' defaults differ)."""
    md = pf.metadata
    sizes = [md.row_group(g).num_rows for g in range(md.num_row_groups)]
    return np.concatenate([[0], np.cumsum(sizes, dtype=np.int64)]).astype(np.int64)


def locate_row(starts: np.ndarray, row: int, where) -> tuple[int, int]:
    """``(row group, row inside it)`` of ``row``; a row outside the file is refused."""
    if not 0 <= row < starts[-1]:
        why = f"a clip refers to frame row {row}, the shard has {starts[-1]} rows"
        raise InputError(why, where)
    g = int(np.searchsorted(starts, row, side="right")) - 1
    return g, row - int(starts[g])


def read_row_group(pf: pq.ParquetFile, g: int, columns, where) -> pa.Table:
    """Row group ``g`` of ``pf``; a damaged one (bad compression, cut short) is refused."""
    with shard_reads(where):
        return pf.read_row_group(g, columns=columns)


@contextmanager
def shard_reads(where):
    """Shard reads inside fail with one line naming ``where``: a missing file, the server's
    reason where a remote read failed on the connection, else the file's damage
    (``ValueError``: undecodable text). Any other exception is a bug and goes up as it is."""
    try:
        yield
    except FileNotFoundError as exc:
        raise InputError("shard file is missing", where) from exc
    except Exception as exc:
        if is_connection_error(exc) and is_remote(str(where)):
            why = f"cannot read the shard from the server ({reason_of(exc)})"
            raise InputError(why, where) from exc
        if isinstance(exc, (pa.ArrowException, OSError, ValueError)):
            raise InputError(f"shard is truncated or corrupt ({exc})", where) from exc
        raise
