"""Export one-row-per-clip shards (frames embedded) for tools that want self-contained rows."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from and_dataset.core.atomic import EXPORT, building, check_output
from and_dataset.shards.reader import AndDataset, fixed_to_numpy

# what an embed-frames export holds besides export.json (listed there: core.atomic.EXPORT)
FILES = ("[0-9]*.parquet", "info.json")


def export_embedded(
    root: Path, out: Path, progress: bool = True, overwrite: bool = False
) -> list[Path]:
    """Write ``out/NNNNN.parquet``: every clip column plus ``jpegs`` (list of T JPEGs);
    an existing export there is replaced only with ``overwrite``."""
    out = Path(out)
    check_output(out, EXPORT, overwrite, inputs=[root])
    ds = AndDataset(root)
    written = []
    with building(out, EXPORT, overwrite) as tmp:
        for shard in tqdm(ds.shards, desc="export", unit="shard", disable=not progress):
            frames = ds.read_table(shard.frames, "frames", ["jpeg"])["jpeg"]
            clips = ds.read_table(shard.clips, "clips")
            rows = fixed_to_numpy(clips["frame_rows"], (ds.T,))
            jpegs = pa.array(
                [[frames[int(r)].as_py() for r in clip] for clip in rows],
                pa.list_(pa.binary(), ds.T),
            )
            table = clips.append_column("jpegs", jpegs)
            table = table.replace_schema_metadata(
                {**(clips.schema.metadata or {}), b"and.export": b"embed-frames"}
            )
            path = tmp / f"{shard.number:05d}.parquet"
            pq.write_table(table, path, compression="zstd")
            written.append(out / path.name)
        (tmp / "info.json").write_text(
            json.dumps({"source": str(Path(root).resolve()), **ds.info}, indent=2, sort_keys=True)
        )
        marker = {"format": "and-export", "kind": "embed-frames", "shards": len(written)}
        marker["file_patterns"] = list(FILES)
        (tmp / "export.json").write_text(json.dumps(marker, indent=2) + "\n")  # last
    return written
