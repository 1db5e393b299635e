"""The depth maps a dataset stores (``frames.depth_png``: the release's Depth Pro maps,
synth's exact depth), read frame by frame for the people and free-space checks."""

from __future__ import annotations

import numpy as np

from and_dataset.core.depth_png import DEPTH_SHARD_COLUMN, decode_depth_png
from and_dataset.shards.reader import AndDataset, locate_row, read_row_group, row_group_starts


class StoredDepth:
    """The depth maps a dataset stores (``frames.depth_png``), read frame by frame: one
    row group of one shard is kept decoded-on-demand at a time."""

    def __init__(self, ds: AndDataset):
        self.ds = ds
        self._where: dict[tuple[str, int], tuple[int, int]] | None = None
        self._group: tuple[tuple[int, int], list] | None = None
        self._starts: dict[int, np.ndarray] = {}  # shard -> first row of each row group

    @property
    def frames(self) -> int:
        """Frames with stored depth (meta/info.json ``depth.frames``; 0: none)."""
        return int((self.ds.info.get("depth") or {}).get("frames", 0))

    def _index(self) -> dict[tuple[str, int], tuple[int, int]]:
        if self._where is None:
            self._where = {}
            for shard in self.ds.shards if self.frames else ():
                pf = self.ds.open_parquet(shard.frames, "frames")
                if DEPTH_SHARD_COLUMN not in pf.schema_arrow.names:
                    continue
                cols = ["recording_id", "frame_index", DEPTH_SHARD_COLUMN]
                t = self.ds.read_table(shard.frames, "frames", cols)
                has = t[DEPTH_SHARD_COLUMN].is_valid().to_numpy(zero_copy_only=False)
                rids, fis = t["recording_id"].to_pylist(), t["frame_index"].to_pylist()
                for row in np.flatnonzero(has).tolist():
                    self._where.setdefault((rids[row], int(fis[row])), (shard.number, row))
        return self._where

    def has(self, recording_id: str, frame_index: int) -> bool:
        return (recording_id, int(frame_index)) in self._index()

    def read(self, recording_id: str, frame_index: int) -> np.ndarray:
        """(H, W) float32 metres of one stored frame (0 = no depth)."""
        number, row = self._index()[(recording_id, int(frame_index))]
        path = self.ds.shards_by_number[number].frames
        pf = self.ds.open_parquet(path, "frames")
        if number not in self._starts:  # groups of any sizes, from the file's metadata
            self._starts[number] = row_group_starts(pf)
        g, inside = locate_row(self._starts[number], row, path)
        key = (number, g)
        if self._group is None or self._group[0] != key:
            col = read_row_group(pf, g, [DEPTH_SHARD_COLUMN], path)[DEPTH_SHARD_COLUMN]
            self._group = (key, col.to_pylist())
        blob = self._group[1][inside]
        return decode_depth_png(blob, f"{path}: {recording_id} frame {frame_index}")
