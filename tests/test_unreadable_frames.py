"""A missing or corrupt frame is its own error: ``frame_unreadable`` in segment (with a
warning naming the file), and an error naming the shard and frame in the loader."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.core.errors import InputError
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.sources.vrs_mps import open_vrs_recording
from conftest import relist, write_retimed_mps

SHORT = ["--past", "2", "--future", "2", "--step", "0.05", "--stride", "0.05"]  # 20 fps


@pytest.fixture(scope="module")
def work(aea_vrs, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("unreadable")
    mps_dir, _ = write_retimed_mps(aea_vrs, tmp / "mps")
    rec = open_vrs_recording(aea_vrs, mps_dir, location="bedroom")
    ingest_recording(
        rec, tmp / "work", IngestConfig(width=256, height=256, focal=75.0), progress=False
    )
    return tmp / "work"


def segment(work, out):
    args = ["segment", str(work), "--out", str(out), *SHORT, "--allow-unblurred", "--quiet"]
    return CliRunner().invoke(main, args)


def test_segment_drops_clips_of_unreadable_frames(work, tmp_path):
    broken = tmp_path / "work"
    shutil.copytree(work, broken)
    frames = broken / "aea_recording" / "frames"
    jpeg = frames / "000007.jpg"
    jpeg.write_bytes(jpeg.read_bytes()[:3000])  # truncated
    (frames / "000000.jpg").unlink()  # missing
    r = segment(broken, tmp_path / "ds")
    assert r.exit_code == 0, r.stderr
    # Clips of 4 frames start at 0..4: the one with frame 0 and the one with frame 7 drop.
    rec = json.loads((tmp_path / "ds" / "meta" / "recordings.json").read_text())
    dropped = rec["aea_recording"]["dropped"]
    assert dropped["frame_unreadable"] == 2 and dropped["unblurred"] == 0
    assert rec["aea_recording"]["clips"] == 3
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 2
    assert f"{frames / '000000.jpg'}: frame cannot be read" in warnings[0]
    assert f"{jpeg}: JPEG cannot be decoded" in warnings[1] and "truncated" in warnings[1]
    assert "Premature end" not in r.stderr + r.stdout  # no libjpeg chatter
    stored = pq.read_table(tmp_path / "ds" / "shards" / "00000.frames.parquet")
    assert stored["frame_index"].to_pylist() == [1, 2, 3, 4, 5, 6]


def test_loader_raises_on_a_corrupt_jpeg(work, tmp_path):
    pytest.importorskip("torch")
    from and_dataset.loader import ClipDataset

    assert segment(work, tmp_path / "ds").exit_code == 0
    path = tmp_path / "ds" / "shards" / "00000.frames.parquet"
    table = pq.read_table(path)
    jpegs = table["jpeg"].to_pylist()
    blob = bytearray(jpegs[2])
    blob[len(blob) // 2 : len(blob) // 2 + 40] = b"\xff\x12" * 20  # bad markers in the scan
    jpegs[2] = bytes(blob)
    import pyarrow as pa

    i = table.schema.get_field_index("jpeg")
    table = table.set_column(i, table.schema.field("jpeg"), pa.array(jpegs, pa.binary()))
    pq.write_table(table, path, compression="zstd", row_group_size=64)
    relist(tmp_path / "ds", "shards/00000.frames.parquet")
    ds = ClipDataset(tmp_path / "ds", allow_unblurred=True)
    past = ds.index.frame_indices[:, : ds.index.past]
    first = int(np.flatnonzero((past == 2).any(axis=1))[0])  # the first clip that shows it
    with pytest.raises(InputError, match=r"00000\.frames\.parquet: aea_recording frame 2: JPEG"):
        ds[first]
