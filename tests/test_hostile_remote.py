"""Hostile remote roots and clusters: a frame row that is not its clip's frame, a block
cache reused by another process, a shard whose listed size is a lie, short range answers,
servers without range support, and a Ray cluster that does not answer."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from and_dataset.core.errors import InputError
from and_dataset.core.executors import within
from conftest import reverse_frames_shard

fsspec = pytest.importorskip("fsspec", reason="fsspec is not installed (interop extra)")
pytest.importorskip("aiohttp", reason="aiohttp is not installed (fsspec[http], interop extra)")

RANGE = re.compile(r"bytes=(\d+)-(\d*)$")


class Hostile:
    """A loopback server of a folder whose frames shards are answered per ``mode``: ``honest``,
    ``short`` (206 with half the bytes asked, honest headers), ``whole`` (200 with the whole
    file, Range ignored), ``huge`` (the shard is listed as 1 TiB); every request is logged."""

    def __init__(self, folder):
        self.folder, self.mode, self.log = folder, "honest", []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args) -> None:
                pass

            def do_HEAD(self) -> None:
                self.do_GET(head=True)

            def do_GET(self, head: bool = False) -> None:
                rel = self.path.lstrip("/")
                outer.log.append((self.command, rel, self.headers.get("Range")))
                path = outer.folder / rel
                if not path.is_file():
                    self.send_response(404)
                    self.send_header("Content-Length", "0")
                    self.end_headers()
                    return
                data, frames = path.read_bytes(), rel.endswith("frames.parquet")
                mode = outer.mode if frames else "honest"
                size = 2**40 if mode == "huge" else len(data)
                m = RANGE.match(self.headers.get("Range", ""))
                if mode == "whole":
                    m = None
                start, end = 0, size - 1
                if m:
                    start = int(m.group(1))
                    end = min(int(m.group(2)) if m.group(2) else end, size - 1)
                body = data[start : end + 1]
                if mode == "short" and m:
                    body = body[: len(body) // 2]
                    end = start + len(body) - 1
                self.send_response(206 if m else 200)
                self.send_header("Accept-Ranges", "bytes")
                self.send_header("Content-Length", str(size if head else len(body)))
                if m:
                    self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
                self.end_headers()
                if not head:
                    self.wfile.write(body)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def frames_gets(self) -> list:
        return [e for e in self.log if e[0] == "GET" and "frames.parquet" in e[1]]

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture()
def hostile(synthetic_dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("AND_CACHE_DIR", str(tmp_path / "cache"))
    server = Hostile(synthetic_dataset)
    yield server
    server.close()


def _clips(root):
    from and_dataset.loader import ClipDataset, SampleConfig

    return ClipDataset(root, config=SampleConfig(image_size=32), allow_unblurred=True)


def test_loader_refuses_a_frame_row_that_is_not_the_clips_frame(synthetic_dataset, tmp_path):
    """A frames shard re-written in another row order (its sizes and sha256 re-listed, every
    JPEG still its own blur record's) would give clips another part of the walk."""
    ds = tmp_path / "ds"
    shutil.copytree(synthetic_dataset, ds)
    shard = ds / "shards" / "00000.frames.parquet"
    table = reverse_frames_shard(ds)
    clips = _clips(ds)
    i = clips.index.shard.tolist().index(0)
    row = int(clips.index.frame_rows[i, 0])
    got = table.slice(table.num_rows - 1 - row, 1).to_pylist()[0]
    want = (clips.index.recording_id[i], clips.index.frame_indices[i, 0], clips.index.t_ns[i, 0])
    with pytest.raises(InputError) as err:
        clips[i]
    assert str(err.value) == (
        f"{shard}: frame row {row} is {got['recording_id']} frame {got['frame_index']} "
        f"(t_ns {got['t_ns']}), but clip {clips.index.clip_id[i]} names {want[0]} frame "
        f"{want[1]} (t_ns {want[2]}) there: the file was changed or damaged after the build "
        "(and-build validate --deep lists every damaged file)"
    )
    assert _clips(synthetic_dataset)[i]["clip_id"] == clips.index.clip_id[i]  # intact: served


SECOND = """
import hashlib, sys
from and_dataset.loader import ClipDataset, SampleConfig
ds = ClipDataset(sys.argv[1], config=SampleConfig(image_size=32), allow_unblurred=True)
for i in (0, 37, 99):
    print(hashlib.sha256(ds[i]["images"].numpy().tobytes()).hexdigest())
"""


def test_a_second_process_reuses_the_block_cache(hostile, synthetic_dataset, tmp_path):
    local, first = _clips(synthetic_dataset), _clips(hostile.url)
    want = [hashlib.sha256(local[i]["images"].numpy().tobytes()).hexdigest() for i in (0, 37, 99)]
    for i in (0, 37, 99):
        np.testing.assert_array_equal(first[i]["images"], local[i]["images"])
    assert hostile.frames_gets()  # the first reader (its shard files still open) fetched
    before = len(hostile.frames_gets())
    out = subprocess.run(
        [sys.executable, "-c", SECOND, hostile.url],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "AND_CACHE_DIR": str(tmp_path / "cache")},
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == want
    assert hostile.frames_gets()[before:] == []  # another process: no shard byte fetched


def test_a_short_range_answer_is_one_line_and_leaves_no_bad_block(hostile, synthetic_dataset):
    hostile.mode = "short"
    clips = _clips(hostile.url)  # the clips tables are answered honestly
    with pytest.raises(InputError) as err:
        clips[0]
    msg = str(err.value)
    assert "\n" not in msg
    assert re.fullmatch(
        re.escape(f"{hostile.url}/shards/00000.frames.parquet: cannot read the shard from the ")
        + r"server \(the server sent [\d,]+ bytes for a range of [\d,]+ \(bytes \d+-\d+\)\)",
        msg,
    ), msg
    hostile.mode = "honest"  # the same cache, the server fixed: the blocks are fetched again
    again = _clips(hostile.url)
    np.testing.assert_array_equal(again[0]["images"], _clips(synthetic_dataset)[0]["images"])


def test_a_server_without_range_support_is_named(hostile, tmp_path):
    from and_dataset.shards.reader import AndDataset

    hostile.mode = "whole"
    ds = AndDataset(hostile.url, cache_dir=tmp_path / "c", block_bytes=2048)  # ranges < a shard
    with pytest.raises(InputError) as err:
        ds.open_parquet(ds.shards[0].frames, "frames")
    assert str(err.value) == (
        f"{hostile.url}/shards/00000.frames.parquet: cannot read the shard from the server "
        "(the server does not answer range requests (200 with the whole file instead of 206 "
        "with the range asked for); serve the dataset from a server or store with range "
        "support)"
    )


def test_a_remote_shard_of_another_size_is_refused_unread(hostile, synthetic_dataset, tmp_path):
    hostile.mode = "huge"
    listed = json.loads((synthetic_dataset / "meta" / "shards.json").read_text())
    size = next(e["bytes"] for e in listed if e["file"] == "shards/00000.frames.parquet")
    with pytest.raises(InputError) as err:
        _clips(hostile.url)[0]
    assert str(err.value) == (
        f"{hostile.url}/shards/00000.frames.parquet: the server gives a size of "
        f"1,099,511,627,776 bytes where meta/shards.json lists {size:,}: not the file the "
        "dataset was built with; refused unread"
    )
    assert hostile.frames_gets() == []
    cached = [p for p in (tmp_path / "cache").rglob("*") if p.is_file()]
    assert sum(p.stat().st_size for p in cached) < 10 * 2**20  # no sparse 1 TiB file


RAY_CONNECT = """
import sys, time
import ray  # its import (up to seconds on a loaded machine) is not the connection's time
from and_dataset.core.errors import InputError
from and_dataset.core.executors import within
from and_dataset.core.executors import RayExecutor
t = time.monotonic()
try:
    with RayExecutor(sys.argv[1]):
        print("connected")
except InputError as exc:
    print(f"{time.monotonic() - t:.1f}", exc)
"""


@pytest.mark.parametrize("listening", [False, True], ids=["refused", "silent"])
def test_an_unreachable_ray_cluster_fails_in_one_line(listening):
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'and-toolkit[ray]')")
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    if listening:  # takes TCP connections and never answers: Ray retries without end
        sock.listen(64)
    else:
        sock.close()  # nothing listens: the connection is refused
    try:
        out = subprocess.run(
            [sys.executable, "-c", RAY_CONNECT, f"127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=90,
            env={**os.environ, "AND_RAY_CONNECT_TIMEOUT_S": "4"},
        )
    finally:
        sock.close()
    assert len(out.stdout.splitlines()) == 1, out
    seconds, _, message = out.stdout.strip().partition(" ")
    if listening:  # Ray before 2.61 retries (our timeout ends it), 2.61 gives up with a reason
        assert message.startswith(f"cannot connect to Ray at 127.0.0.1:{port}"), out
        ours = message == (
            f"cannot connect to Ray at 127.0.0.1:{port}: no answer within 4 s "
            "($AND_RAY_CONNECT_TIMEOUT_S)"
        )
        assert ours or message.startswith(f"cannot connect to Ray at 127.0.0.1:{port} ("), out
    else:
        assert message == f"cannot connect to Ray at 127.0.0.1:{port}: Connection refused", out
    assert float(seconds) < (12 if listening else 2)


def test_a_connection_that_never_answers_ends_at_the_timeout():
    """The timeout that ends a Ray connection attempt retried without end (Ray before
    2.61 on a host that takes TCP connections and never answers)."""
    t = time.monotonic()
    with pytest.raises(InputError) as err:
        within(lambda: time.sleep(30), 0.5, "cannot connect to Ray at 10.0.0.1:6379")
    assert str(err.value) == (
        "cannot connect to Ray at 10.0.0.1:6379: no answer within 0.5 s "
        "($AND_RAY_CONNECT_TIMEOUT_S)"
    )
    assert 0.5 <= time.monotonic() - t < 5
