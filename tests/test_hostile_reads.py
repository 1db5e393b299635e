"""A dataset damaged after its build is refused by the readers, not read as other data.

Before, only ``and-train fit`` and ``validate`` compared the shards with meta/shards.json:
the loader returned other pixels for a flipped bit in a JPEG, a non-rigid pose for a
flipped byte in a clips shard, and ``and-train eval`` wrote metrics of an edited clips
shard with exit 0. Each case here damages a copy of a real (blurred) build.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_dataset.blur.centerface import CenterFaceSpec
from and_dataset.blur.engine import Engine
from and_dataset.blur.recording import BlurConfig, blur_recording
from and_dataset.clips.segment import ClipConfig
from and_dataset.core.errors import AndError, InputError
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.loader import ClipDataset, IterableClips, SampleConfig
from and_dataset.shards.reader import AndDataset
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.folder import open_synthetic_recording
from and_dataset.synthetic import SynthOptions, synthesize

DAMAGED = "the file was changed or damaged after the build"


@pytest.fixture(scope="module")
def blurred(tmp_path_factory):
    """A dataset of blurred frames (every frame has a blur record)."""
    tmp = tmp_path_factory.mktemp("blurred")
    rec = synthesize(
        tmp / "rec", SynthOptions(seed=5, duration_s=3.05, image_size=128), progress=False
    ).path
    work = ingest_recording(
        open_synthetic_recording(rec),
        tmp / "work",
        IngestConfig(width=64, height=64, focal=20.0),
        progress=False,
    ).path
    with Engine(CenterFaceSpec()) as engine:
        blur_recording(work, engine, BlurConfig(), progress=False)
    cfg = SegmentConfig(clip=ClipConfig(2, 2, 0.1, 0.1), row_group_frames=8)
    build_dataset([work], tmp / "ds", cfg, progress=False)
    return tmp / "ds"


@pytest.fixture()
def copy(blurred, tmp_path):
    return shutil.copytree(blurred, tmp_path / "ds")


def _frames_shard(ds):
    return next((ds / "shards").glob("*.frames.parquet"))


def _clips_shard(ds):
    return next((ds / "shards").glob("*.clips.parquet"))


def _samples(ds, **kw):
    d = ClipDataset(ds, config=SampleConfig(image_size=64), **kw)
    return [d[i] for i in range(len(d))]


def test_a_flipped_bit_in_a_jpeg_is_refused_naming_the_frame(blurred, copy):
    good = _samples(blurred)
    assert good and AndDataset(blurred).info["privacy"]["unblurred_frames"] == 0
    path = _frames_shard(copy)
    raw = bytearray(path.read_bytes())
    table = pq.read_table(path, columns=["jpeg", "frame_index"])
    row = table.num_rows // 2
    jpeg = table["jpeg"][row].as_py()
    middle = jpeg[len(jpeg) // 2 : len(jpeg) // 2 + 32]  # entropy-coded: unique in the file
    assert raw.count(middle) == 1
    raw[raw.find(middle) + 8] ^= 0x10
    path.write_bytes(bytes(raw))  # same size: meta/shards.json's byte count still agrees
    frame = table["frame_index"][row].as_py()
    with pytest.raises(InputError, match=f"frame {frame}: JPEG is not the one its blur record"):
        _samples(copy)


def test_a_flipped_byte_in_a_clips_shard_is_refused_when_the_dataset_opens(copy):
    path = _clips_shard(copy)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    for open_it in (lambda: ClipDataset(copy), lambda: IterableClips(copy)):
        with pytest.raises(InputError) as err:
            open_it()
        assert str(err.value) == f"{path}: sha256 does not match meta/shards.json: {DAMAGED}" + (
            " (and-build validate --deep lists every damaged file)"
        )


def _move_futures(path, metres):
    """The clips shard written again by pyarrow with every future moved ``metres`` along Z."""
    pf = pq.ParquetFile(path)
    t = pf.read()
    P = np.array(t["canon_T_camera"].to_pylist()).reshape(t.num_rows, -1, 4, 4)
    P[:, 2:, 2, 3] += metres
    i = t.schema.get_field_index("canon_T_camera")
    column = pa.FixedSizeListArray.from_arrays(pa.array(P.reshape(-1)), P[0].size)
    t = t.set_column(i, t.schema.field(i), column).replace_schema_metadata(pf.schema_arrow.metadata)
    pq.write_table(t, path, compression="zstd")


def test_an_edited_clips_shard_stops_eval_in_one_line_and_writes_nothing(copy, tmp_path):
    from and_cli.train import main

    path = _clips_shard(copy)
    _move_futures(path, 5.0)
    out = tmp_path / "ev"
    r = CliRunner().invoke(main, ["eval", str(copy), "--split", "train", "--methods"]
                           + ["const_vel,gt", "--out", str(out), "--quiet"])  # fmt: skip
    assert r.exit_code == 1, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {path}: "), r.output
    assert "where meta/shards.json lists" in lines[0] or "sha256 does not match" in lines[0]
    assert not out.exists()


def test_a_frames_shard_of_another_size_is_refused_when_it_opens(copy):
    path = _frames_shard(copy)
    listed = path.stat().st_size
    with path.open("ab") as f:
        f.write(b"\0" * 16)
    with pytest.raises(InputError) as err:
        _samples(copy)
    assert f"{listed + 16} bytes where meta/shards.json lists {listed}: {DAMAGED}" in str(err.value)


def test_past_and_future_counts_moved_in_info_json_are_refused(copy):
    info = copy / "meta" / "info.json"
    data = json.loads(info.read_text())
    assert (data["clip"]["past"], data["clip"]["future"]) == (2, 2)
    data["clip"]["past"], data["clip"]["future"] = 3, 1  # same length: the schema agrees
    info.write_text(json.dumps(data))
    with pytest.raises(InputError, match="pose 3 is not at its canonical origin: meta/info.json's "
                       "clip.past 3 / clip.future 1 are not the split"):  # fmt: skip
        ClipDataset(copy)


def test_a_misspelt_split_is_refused_not_an_empty_dataset(blurred):
    assert len(ClipDataset(blurred, split="train")) > 0
    for split in ("training", "Train", ""):
        with pytest.raises(AndError, match=f"no split {split!r} \\(splits are train, val, test\\)"):
            ClipDataset(blurred, split=split)
