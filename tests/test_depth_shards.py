"""Stored depth through the pipeline: an ingested recording's depth/NNNNNN.png reaches the
shards byte for byte, validate and info see it, and the loader returns it resized like the
frame (checked against Pillow's nearest resize); older shards still read."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from PIL import Image

torch = pytest.importorskip("torch")

from and_cli.build import main as cli  # noqa: E402
from and_dataset.clips.segment import ClipConfig  # noqa: E402
from and_dataset.core.depth_png import decode_depth_png, encode_depth_png  # noqa: E402
from and_dataset.core.errors import AndError, InputError  # noqa: E402
from and_dataset.core.provenance import sha256_file  # noqa: E402
from and_dataset.ingest.recording import IngestConfig, ingest_recording  # noqa: E402
from and_dataset.loader import ClipDataset, SampleConfig  # noqa: E402
from and_dataset.shards.reader import AndDataset  # noqa: E402
from and_dataset.shards.validate import validate_dataset  # noqa: E402
from and_dataset.shards.writer import SegmentConfig, build_dataset  # noqa: E402
from and_dataset.sources.folder import open_synthetic_recording  # noqa: E402
from and_dataset.synthetic import SynthOptions, synthesize  # noqa: E402

W, H, S = 48, 40, 32  # stored frame and loader size: no pixel centre falls on a tie
CFG = SegmentConfig(clip=ClipConfig(1, 1, 0.05, 0.05), allow_unblurred=True)


def add_depth(work, missing: int) -> dict[int, bytes]:
    """Write a random depth map (with holes) per frame of an ingested recording as
    import-release does: depth/NNNNNN.png and the depth_file column; frame ``missing`` has
    none. Returns frame index -> PNG bytes."""
    table = pq.read_table(work / "frames.parquet")
    rng = np.random.default_rng(7)
    files, written = [], {}
    (work / "depth").mkdir()
    for fi in table["frame_index"].to_pylist():
        if fi == missing:
            files.append(None)
            continue
        depth = rng.uniform(0.3, 40.0, (H, W))
        depth[rng.random((H, W)) < 0.2] = 0.0
        data = encode_depth_png(depth)
        rel = f"depth/{fi:06d}.png"
        (work / rel).write_bytes(data)
        files.append(rel)
        written[fi] = data
    table = table.append_column("depth_file", pa.array(files, pa.string()))
    pq.write_table(table, work / "frames.parquet")
    return written


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("depth_shards")
    opts = SynthOptions(seed=5, duration_s=1.0, image_size=96)
    rec = synthesize(tmp / "rec", opts, progress=False).path
    shutil.rmtree(rec / "rgb" / "depth")  # a recording without depth of its own (as a VRS)
    cfg = IngestConfig(width=W, height=H, focal=15.0)
    work = ingest_recording(open_synthetic_recording(rec), tmp / "work", cfg, progress=False).path
    plain = tmp / "plain"
    build_dataset([work], plain, CFG, progress=False)
    frame_indices = pq.read_table(work / "frames.parquet")["frame_index"].to_pylist()
    written = add_depth(work, missing=frame_indices[3])
    build_dataset([work], tmp / "ds", CFG, progress=False)
    return work, tmp / "ds", plain, written


def frames_table(ds):
    return pq.read_table(ds / "shards" / "00000.frames.parquet")


def test_depth_bytes_reach_the_shards_unchanged(built):
    _, ds, _, written = built
    t = frames_table(ds)
    assert t.schema.field("depth_png").nullable
    for fi, blob in zip(t["frame_index"].to_pylist(), t["depth_png"].to_pylist(), strict=True):
        assert blob == written.get(fi)  # None for the frame without depth
    info = json.loads((ds / "meta" / "info.json").read_text())
    assert info["schema_version"] == "1.2.0"
    assert info["depth"]["frames"] == len(written)
    assert t["depth_png"].null_count == 1


def test_validate_and_info_see_depth(built, tmp_path):
    _, ds, plain, written = built
    assert validate_dataset(ds, deep=True).ok
    out = CliRunner().invoke(cli, ["info", str(ds)])
    assert out.exit_code == 0, out.output
    assert f"depth             {len(written)} frames (frames.depth_png" in out.output
    out = CliRunner().invoke(cli, ["info", str(plain)])
    assert "depth             none" in out.output
    # A depth map of another size: the header check (not only --deep) names the row.
    bad = tmp_path / "bad"
    shutil.copytree(ds, bad)
    t = frames_table(bad)
    blobs = t["depth_png"].to_pylist()
    blobs[0] = encode_depth_png(np.ones((H, W + 2)))
    rewrite(bad, t.set_column(t.schema.get_field_index("depth_png"), "depth_png", pa.array(blobs)))
    report = validate_dataset(bad)
    assert report.failed_class == "depth"
    assert report.problems == [
        f"shard 00000 frame row 0 ({t['recording_id'][0]} frame {t['frame_index'][0]}): "
        f"depth PNG is {W + 2}x{H}, the frame is {W}x{H}"
    ]


def rewrite(ds, table: pa.Table) -> None:
    """Replace the first frames shard (keeping its metadata) and fix meta/shards.json."""
    path = ds / "shards" / "00000.frames.parquet"
    pq.write_table(table, path, compression="zstd", row_group_size=64)
    files = json.loads((ds / "meta" / "shards.json").read_text())
    for f in files:
        if f["file"] == "shards/00000.frames.parquet":
            f["bytes"], f["sha256"] = path.stat().st_size, sha256_file(path)
    (ds / "meta" / "shards.json").write_text(json.dumps(files))


def pillow_nearest(depth: np.ndarray, size: int) -> np.ndarray:
    """The reference: Pillow's nearest resize of a float image (pixel-centre mapping)."""
    return np.asarray(Image.fromarray(depth.astype(np.float32)).resize((size, size), 0))


def test_loader_depth_is_the_frame_resize_by_nearest(built):
    _, ds, _, written = built
    data = ClipDataset(ds, config=SampleConfig(image_size=S, depth=True), allow_unblurred=True)
    seen_missing = False
    for i in range(len(data)):
        sample = data[i]
        depth = sample["depth"]
        assert depth.dtype == torch.float32 and depth.shape == (1, S, S)
        assert sample["images"].shape == (1, 3, S, S)
        fi = int(sample["frame_indices"][0])
        if fi not in written:
            assert not depth.any()  # no depth stored: zeros
            seen_missing = True
            continue
        ref = pillow_nearest(decode_depth_png(written[fi]), S)
        assert np.array_equal(depth[0].numpy(), ref)
    assert seen_missing


def test_depth_needs_a_dataset_that_stores_it(built):
    _, _, plain, _ = built
    with pytest.raises(AndError, match="the dataset stores no depth"):
        ClipDataset(plain, config=SampleConfig(depth=True), allow_unblurred=True)


def test_a_depth_model_on_a_dataset_without_depth_names_its_own_key(built):
    """fit (open_split, as eval's ModelPredictor) says model.depth, not the loader's
    SampleConfig(depth=True) keyword; with depth stored the same model opens the split."""
    from and_dataset.lookout.model.config import ModelConfig
    from and_dataset.lookout.train.config import TrainConfig
    from and_dataset.lookout.train.data import open_split

    _, ds, plain, _ = built
    model = ModelConfig(backbone="rgb", image_size=32, feature_size=8, T1=1, T2=1, depth=True)
    train = TrainConfig(allow_unblurred=True)
    with pytest.raises(InputError, match=r"plain: .*stores no depth.*--set model.depth=false"):
        open_split(plain, "train", model, train)
    assert open_split(ds, "train", model, train) is not None


def test_an_older_shard_still_reads(built, tmp_path):
    """A 1.1 shard (before depth_png) reads as before; depth from it is refused in one line;
    a 1.2 shard that lacks the column is broken, not old."""
    _, ds, _, _ = built
    old = tmp_path / "old"
    shutil.copytree(ds, old)
    t = frames_table(old).drop_columns(["depth_png"])
    meta = dict(t.schema.metadata)
    meta[b"and.schema_version"] = b"1.1.0"
    rewrite(old, t.replace_schema_metadata(meta))
    assert validate_dataset(old, deep=True).ok
    sample = ClipDataset(old, config=SampleConfig(image_size=S), allow_unblurred=True)[0]
    assert sample["images"].shape == (1, 3, S, S) and "depth" not in sample
    with pytest.raises(AndError, match="no depth_png column"):
        ClipDataset(old, config=SampleConfig(image_size=S, depth=True), allow_unblurred=True)[0]
    meta[b"and.schema_version"] = b"1.2.0"
    rewrite(old, t.replace_schema_metadata(meta))
    with pytest.raises(InputError, match="column depth_png is missing"):
        AndDataset(old).read_table(old / "shards" / "00000.frames.parquet", "frames")


def test_segment_refuses_a_wrong_depth_file(built, tmp_path):
    work, _, _, written = built
    copy = tmp_path / "work" / work.name
    shutil.copytree(work, copy)
    fi = next(iter(written))
    (copy / f"depth/{fi:06d}.png").write_bytes(encode_depth_png(np.ones((H + 1, W))))
    with pytest.raises(InputError, match=f"depth PNG is {W}x{H + 1}, the frame is {W}x{H}"):
        build_dataset([copy], tmp_path / "ds", CFG, progress=False)
    (copy / f"depth/{fi:06d}.png").unlink()
    with pytest.raises(InputError, match="depth file cannot be read"):
        build_dataset([copy], tmp_path / "ds", CFG, progress=False)
    assert not (tmp_path / "ds").exists()


def test_stored_depth_reads_row_groups_of_any_size(built, tmp_path):
    """Col_dyn's and A*'s depth reader on a shard another writer left with uneven row
    groups: every frame's depth is its own PNG, as the whole-table read gives it."""
    from and_dataset.lookout.evaluate.people import StoredDepth

    _, ds, _, written = built
    ds2 = tmp_path / "ds"
    shutil.copytree(ds, ds2)
    t = frames_table(ds2)
    path = ds2 / "shards" / "00000.frames.parquet"
    with pq.ParquetWriter(path, t.schema, compression="zstd") as w:
        start, k = 0, 0
        while start < t.num_rows:
            n = (3, 7, 5)[k % 3]
            w.write_table(t.slice(start, n))
            start, k = start + n, k + 1
    md = pq.ParquetFile(path).metadata
    assert [md.row_group(g).num_rows for g in range(md.num_row_groups)][:3] == [3, 7, 5]
    files = json.loads((ds2 / "meta" / "shards.json").read_text())
    for f in files:
        if f["file"] == "shards/00000.frames.parquet":
            f["bytes"], f["sha256"] = path.stat().st_size, sha256_file(path)
    (ds2 / "meta" / "shards.json").write_text(json.dumps(files))
    depth = StoredDepth(AndDataset(ds2))
    rid = t["recording_id"][0].as_py()
    for fi in t["frame_index"].to_pylist()[::-1]:  # backwards: every group re-read
        if fi not in written:
            assert not depth.has(rid, fi)
            continue
        got = depth.read(rid, fi)
        np.testing.assert_array_equal(got, decode_depth_png(written[fi], "reference"))
