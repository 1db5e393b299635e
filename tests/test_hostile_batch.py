"""A batch carries on: a recording that cannot be segmented is named and left out, the
others still make the dataset, and the command exits 1 (``and-build segment`` and ``run``;
``build_dataset`` without ``left_out`` refuses the batch instead).

Before, one recording whose stored poses were refused at segment stopped the whole build:
no dataset of the good recordings either.
"""

from __future__ import annotations

import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.clips.segment import ClipConfig
from and_dataset.core.errors import InputError
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.shards.reader import AndDataset
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.folder import open_synthetic_recording
from and_dataset.synthetic import SynthOptions, synthesize


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """Two ingested recordings, ``good`` and ``bad``; ``bad``'s stored poses moved 1e30 m."""
    tmp = tmp_path_factory.mktemp("batch")
    rec = synthesize(
        tmp / "src" / "good", SynthOptions(seed=4, duration_s=3.05, image_size=96), progress=False
    ).path
    good = ingest_recording(
        open_synthetic_recording(rec), tmp / "work", IngestConfig(width=48, height=48, focal=15.0),
        progress=False,
    ).path  # fmt: skip
    bad = shutil.copytree(good, tmp / "work" / "bad")
    path = bad / "frames.parquet"
    t = pq.read_table(path)
    T = np.array(t["world_T_camera"].to_pylist())
    T[:, 3] = 1e30  # the x translation of every pose (row-major 4 x 4)
    i = t.schema.get_field_index("world_T_camera")
    column = pa.FixedSizeListArray.from_arrays(pa.array(T.reshape(-1)), 16)
    pq.write_table(t.set_column(i, t.schema.field(i), column), path)
    return good, bad


CFG = SegmentConfig(clip=ClipConfig(1, 1, 0.05, 0.05), allow_unblurred=True)


def test_segment_refuses_the_batch_naming_the_bad_recording(work, tmp_path):
    good, bad = work
    with pytest.raises(InputError, match="world_T_camera / gravity_world is not a finite rigid"):
        build_dataset([good, bad], tmp_path / "ds", CFG, progress=False)
    assert not (tmp_path / "ds").exists()


def test_with_left_out_the_good_recordings_make_the_dataset(work, tmp_path):
    good, bad = work
    bad2 = shutil.copytree(bad, tmp_path / "bad2")
    left = []
    summary = build_dataset([good, bad], tmp_path / "ds", CFG, progress=False, left_out=left)
    assert [name for name, _ in left] == ["bad"]
    assert left[0][1].startswith(f"{bad / 'frames.parquet'}: row 0: world_T_camera")
    ds = AndDataset(summary.path)
    assert set(ds.recordings) == {good.name}
    alone = build_dataset([good], tmp_path / "alone", CFG, progress=False)
    assert ds.clips().num_rows == AndDataset(alone.path).clips().num_rows > 0
    none = []
    with pytest.raises(InputError, match="no recording could be segmented"):
        build_dataset([bad, bad2], tmp_path / "none", CFG, progress=False, left_out=none)
    assert [name for name, _ in none] == ["bad", "bad2"] and not (tmp_path / "none").exists()


def test_segment_command_names_the_bad_recording_and_builds_the_others(work, tmp_path):
    good, bad = work
    opts = ["--past", "1", "--future", "1", "--step", "0.05", "--stride", "0.05"]
    opts += ["--allow-unblurred", "--quiet"]
    args = ["segment", str(good), str(bad), "--out", str(tmp_path / "ds"), *opts]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1, r.output
    lines = r.stderr.splitlines()
    assert f"error: {bad / 'frames.parquet'}: row 0: world_T_camera" in r.stderr
    assert lines[-1] == "left out of the dataset (1, see above): bad"
    ds = AndDataset(tmp_path / "ds")
    assert set(ds.recordings) == {good.name}
    alone = build_dataset([good], tmp_path / "alone", CFG, progress=False)
    assert ds.clips().num_rows == AndDataset(alone.path).clips().num_rows > 0
    # the bad one alone: its own error, one line, and nothing written
    r = CliRunner().invoke(main, ["segment", str(bad), "--out", str(tmp_path / "ds2"), *opts])
    assert r.exit_code == 1 and not (tmp_path / "ds2").exists()
    assert r.stderr.startswith(f"error: {bad / 'frames.parquet'}: row 0: world_T_camera")
    assert len(r.stderr.splitlines()) == 1, r.stderr
