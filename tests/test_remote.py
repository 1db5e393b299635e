"""Remote dataset roots: HTTP (a loopback server with range requests) and fsspec's memory fs."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from and_dataset.core.errors import InputError
from and_dataset.shards.reader import AndDataset
from conftest import relist

fsspec = pytest.importorskip("fsspec", reason="fsspec is not installed (interop extra)")


def _http_ok() -> bool:
    try:
        import aiohttp  # noqa: F401
    except ImportError:
        return False
    return True


needs_http = pytest.mark.skipif(
    not _http_ok(), reason="aiohttp is not installed (fsspec[http], interop extra)"
)


@pytest.fixture()
def served(synthetic_dataset):
    from and_dataset.storage.http_serve import serve_folder

    with serve_folder(synthetic_dataset.parent, max_requests=3000) as (url, traffic):
        yield f"{url}/{synthetic_dataset.name}", traffic


@needs_http
def test_http_root_reads_the_same_clips_and_samples(served, synthetic_dataset, tmp_path):
    from and_dataset.loader import ClipDataset, SampleConfig

    url, _ = served
    remote = AndDataset(url, cache_dir=tmp_path / "cache")
    assert remote.root == url
    assert remote.clips().equals(AndDataset(synthetic_dataset).clips())
    cfg = SampleConfig(image_size=32)
    local_ds = ClipDataset(synthetic_dataset, config=cfg, allow_unblurred=True)
    remote_ds = ClipDataset(url, config=cfg, allow_unblurred=True)
    assert len(remote_ds) == len(local_ds) == 100
    for i in (0, 37, 99):
        a, b = local_ds[i], remote_ds[i]
        assert a["clip_id"] == b["clip_id"]
        for key in ("images", "past_poses", "future_poses", "K"):
            np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key]))


@pytest.fixture()
def long_shard(synthetic_dataset, tmp_path):
    """A copy of the dataset whose first frames shard has its frames 12 times over
    (the same schema and metadata, its size and sha256 listed in meta/shards.json; the
    clips' rows still point at the first copy)."""
    from and_dataset.storage.http_serve import serve_folder

    ds = tmp_path / "long" / "ds"
    shutil.copytree(synthetic_dataset, ds)
    shard = ds / "shards" / "00000.frames.parquet"
    table = pq.read_table(shard)
    pq.write_table(pa.concat_tables([table] * 12), shard, row_group_size=8, compression="zstd")
    relist(ds, "shards/00000.frames.parquet")
    with serve_folder(ds.parent, max_requests=3000) as (url, traffic):
        yield f"{url}/ds", traffic, shard


@needs_http
def test_http_reads_ranges_and_caches_blocks(long_shard, tmp_path):
    url, traffic, shard = long_shard
    local = pq.ParquetFile(shard)
    assert local.num_row_groups >= 24
    want = local.read_row_group(2, columns=["jpeg", "frame_index"])
    jpeg0 = local.metadata.row_group(0).column(local.schema_arrow.get_field_index("jpeg"))
    first0 = min(jpeg0.data_page_offset, jpeg0.dictionary_page_offset or jpeg0.data_page_offset)
    last0 = first0 + jpeg0.total_compressed_size - 1

    ds = AndDataset(url, cache_dir=tmp_path / "cache", block_bytes=2048)
    pf = ds.open_parquet(ds.shards[0].frames, "frames")
    assert pf.read_row_group(2, columns=["jpeg", "frame_index"]).equals(want)
    spans = [(a, b) for path, a, b in traffic.sent if path.endswith(shard.name)]
    assert spans and traffic.ranges == len(spans)  # every shard GET was a range request
    # Reading row group 2 does not download row group 0's JPEGs.
    assert all(b < first0 or a > last0 for a, b in spans), (spans, first0, last0)
    # At most: pyarrow's 64 KiB footer read, the footer, the two column chunks, and
    # the 2 KiB blocks they start and end in.
    rg2 = local.metadata.row_group(2)
    chunks = sum(
        rg2.column(local.schema_arrow.get_field_index(c)).total_compressed_size
        for c in ("jpeg", "frame_index")
    )
    bound = 65536 + local.metadata.serialized_size + chunks + 4 * 2048
    assert sum(b - a + 1 for a, b in spans) <= bound < 0.5 * shard.stat().st_size
    assert any(os.scandir(ds.remote.cache_folder()))

    # A new reader with the same cache reads the same blocks from disk: no shard GET.
    before = len(traffic.sent)
    again = AndDataset(url, cache_dir=tmp_path / "cache", block_bytes=2048)
    got2 = again.open_parquet(again.shards[0].frames, "frames").read_row_group(
        2, columns=["jpeg", "frame_index"]
    )
    assert got2.equals(want)
    assert [s for s in traffic.sent[before:] if "/shards/" in s[0]] == []


def _copy_to_memory(folder: Path, name: str) -> str:
    fs = fsspec.filesystem("memory")
    for path in folder.rglob("*"):
        if path.is_file():
            fs.pipe_file(f"/{name}/{path.relative_to(folder).as_posix()}", path.read_bytes())
    return f"memory://{name}"


@pytest.mark.parametrize("chain", ["", "simplecache::"])
def test_memory_root(synthetic_dataset, chain, tmp_path):
    url = _copy_to_memory(synthetic_dataset, f"ds_{len(chain)}")
    ds = AndDataset(chain + url)
    local = AndDataset(synthetic_dataset)
    assert ds.clips("train").equals(local.clips("train"))
    assert ds.recordings == local.recordings and ds.stats("all") == local.stats("all")
    rid = local.clips()["recording_id"][0].as_py()
    np.testing.assert_array_equal(ds.points(rid), local.points(rid))


def test_a_chain_whose_cache_cannot_wrap_the_store_is_one_error(synthetic_dataset):
    """fsspec's blockcache needs the store's files to have blocks; memory files have none
    (an AttributeError traceback before)."""
    url = "blockcache::" + _copy_to_memory(synthetic_dataset, "ds_block")
    with pytest.raises(InputError) as err:
        AndDataset(url)
    assert str(err.value).startswith(f"{url}/meta/info.json: the fsspec chain cannot open")
    assert "use another chain (simplecache::, filecache::) or none" in str(err.value)


def test_a_file_url_is_the_local_folder(synthetic_dataset):
    ds = AndDataset(synthetic_dataset.absolute().as_uri())
    assert ds.remote is None and ds.root == synthetic_dataset.absolute()
    assert ds.clips().equals(AndDataset(synthetic_dataset).clips())


def test_cache_is_keyed_by_the_shard_list(tmp_path):
    from and_dataset.storage.remote import RemoteRoot

    a, b = (
        RemoteRoot("https://example.invalid/ds", tmp_path),
        RemoteRoot("https://example.invalid/ds", tmp_path),
    )
    a.start_cache(b'[{"file": "shards/00000.frames.parquet", "sha256": "aa"}]')
    b.start_cache(b'[{"file": "shards/00000.frames.parquet", "sha256": "bb"}]')
    assert a.cache_folder() != b.cache_folder()
    assert a.cache_folder().parent == b.cache_folder().parent == tmp_path


def test_remote_root_errors(tmp_path):
    with pytest.raises(InputError, match=r"ftp://x/ds: unsupported dataset URL protocol ftp://"):
        AndDataset("ftp://x/ds")
    with pytest.raises(InputError, match=r"memory://nothing_here: not a complete AND dataset"):
        AndDataset("memory://nothing_here")
    try:
        import s3fs  # noqa: F401
    except ImportError:
        with pytest.raises(InputError, match=r"s3://bucket/ds: cannot open s3:// URLs"):
            AndDataset("s3://bucket/ds")
