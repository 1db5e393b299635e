"""The lookout-release and vint exports read each frames shard for the recordings it holds
only, and only the row groups holding them: not every shard in full once per recording."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from and_dataset.interop import release_export
from and_dataset.shards.reader import AndDataset, fixed_to_numpy

ROW_GROUP = 8  # the least: the clip length


@pytest.fixture(scope="module")
def many_shards(train_dataset, tmp_path_factory) -> Path:
    """The trainer dataset's two recordings re-segmented into small shards of small row
    groups."""
    from and_dataset.clips.segment import ClipConfig, SplitConfig
    from and_dataset.ingest.ingested import find_recordings
    from and_dataset.shards.writer import SegmentConfig, build_dataset

    work = [p for w in ("work1", "work2") for p in find_recordings(train_dataset.parent / w)[0]]
    cfg = SegmentConfig(
        clip=ClipConfig(past=4, future=4, step_s=0.15, stride_s=0.15),
        split=SplitConfig(val_locations=("plaza_b",)),
        allow_unblurred=True,
        row_group_frames=ROW_GROUP,
        shard_bytes=60_000,
    )
    out = tmp_path_factory.mktemp("many_shards") / "ds"
    build_dataset(work, out, cfg, progress=False)
    return out


def _holders(ds: AndDataset) -> dict[str, set[str]]:
    """Frames file name -> the recordings stored in it (read with pyarrow)."""
    return {
        Path(s.frames).name: set(pq.read_table(s.frames, columns=["recording_id"])[0].to_pylist())
        for s in ds.shards
    }


@pytest.mark.parametrize("kind", ["vint", "release"])
def test_each_shard_is_read_for_its_own_recordings(many_shards, tmp_path, monkeypatch, kind):
    ds = AndDataset(many_shards)
    holders = _holders(ds)
    assert len(holders) >= 4 and len(set().union(*holders.values())) == 2
    jpeg_rows: Counter = Counter()  # frames file -> JPEG cells read from it
    opened = AndDataset.open_parquet

    class Counting:
        def __init__(self, pf, name):
            self.pf, self.name = pf, name

        def __getattr__(self, attr):
            return getattr(self.pf, attr)

        def _count(self, table):
            if "jpeg" in table.column_names:
                jpeg_rows[self.name] += table.num_rows
            return table

        def read(self, *args, **kw):
            return self._count(self.pf.read(*args, **kw))

        def read_row_groups(self, *args, **kw):
            return self._count(self.pf.read_row_groups(*args, **kw))

        def read_row_group(self, *args, **kw):
            return self._count(self.pf.read_row_group(*args, **kw))

    def counting(self, path, table):
        return Counting(opened(self, path, table), Path(path).name)

    monkeypatch.setattr(AndDataset, "open_parquet", counting)
    export = {"vint": release_export.export_vint, "release": release_export.export_release}
    export[kind](many_shards, tmp_path / "out", progress=False, allow_unblurred=True)
    for s in ds.shards:
        name = Path(s.frames).name
        rows = pq.ParquetFile(s.frames).metadata.num_rows
        # each recording's own rows once, plus the one row group two recordings may share
        assert 0 < jpeg_rows[name] <= rows + ROW_GROUP * (len(holders[name]) - 1), name


def test_recording_frames_are_every_stored_frame(many_shards):
    """The row-group reads give back what reading every shard whole gives."""
    ds = AndDataset(many_shards)
    rids = {r for rs in _holders(ds).values() for r in rs}
    for rid in sorted(rids):
        got = release_export.recording_frames(ds, rid, allow_unblurred=True)
        table = pa.concat_tables([pq.read_table(s.frames) for s in ds.shards])
        table = table.filter(pc.equal(table["recording_id"], rid))
        _, first = np.unique(table["frame_index"].to_numpy(), return_index=True)
        want = table.take(first)
        assert got["frame_index"].tolist() == want["frame_index"].to_pylist()
        assert got["jpeg"] == want["jpeg"].to_pylist()
        np.testing.assert_array_equal(
            got["world_T_camera"], fixed_to_numpy(want["world_T_camera"], (4, 4))
        )
