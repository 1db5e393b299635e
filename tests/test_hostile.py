"""Hostile and careless inputs, one test per case: each gets a one-line `error:` naming the
file and the problem, a non-zero exit, no hang, and leaves every file outside the command's
output as it was (a snapshot of the whole test folder, outputs excluded, before and after).
Output-side cases (locks, --overwrite, symlinked outputs) are in test_hostile_outputs.py."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pickle
import shutil
import stat
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from test_release_import import make_session

from and_cli.build import main
from and_dataset.core.errors import InputError
from and_dataset.ingest.ingested import read_ingested
from conftest import deadline

CLIP = ["--past", "2", "--future", "2", "--step", "0.1", "--stride", "0.1", "--quiet"]
FRAMES = "rgb_data/undistorted_aa"


def snapshot(root: Path, outputs=()) -> dict:
    """Every path under ``root`` but ``outputs`` (and the locks beside them): its kind,
    size and sha256 (FIFOs and sockets by kind only: never opened)."""
    skip = [Path(o) for o in outputs]
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            if any(p == s or s in p.parents for s in skip) or name.endswith(".lock"):
                continue
            if any(p.name == f".{s.name}.partial" for s in skip):
                continue
            st = p.lstat()
            if stat.S_ISREG(st.st_mode):
                out[p] = ("file", st.st_size, hashlib.sha256(p.read_bytes()).hexdigest())
            elif stat.S_ISLNK(st.st_mode):
                out[p] = ("link", os.readlink(p))
            else:
                out[p] = (stat.S_IFMT(st.st_mode),)
        dirnames[:] = [d for d in dirnames if not (Path(dirpath) / d).is_symlink()]
    return out


def run(*args, seconds: int = 60):
    with deadline(seconds):
        return CliRunner().invoke(main, [str(a) for a in args])


def one_error(r, *parts: str) -> str:
    """The run failed with exactly one `error:` line holding ``parts``, and no traceback."""
    assert r.exit_code == 1, (r.exit_code, r.output, r.stderr, r.exception)
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit), (
        r.exception
    )
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.output + r.stderr
    for part in parts:
        assert part in lines[0], (part, lines[0])
    return lines[0]


def refused_import(tmp_path: Path, *parts: str, seconds: int = 60) -> str:
    """import-release of tmp/release refused in one line; nothing outside work changed,
    nothing left in work but its marker."""
    out = tmp_path / "work"
    before = snapshot(tmp_path, [out])
    r = run("import-release", tmp_path / "release", "--out", out, "--quiet", seconds=seconds)
    line = one_error(r, *parts)
    assert snapshot(tmp_path, [out]) == before
    assert not out.exists() or {p.name for p in out.iterdir()} <= {".and-work.json"}
    return line


def write_info(session: Path, data: bytes) -> None:
    (session / "rgb_data" / "rgb_info.pkl").write_bytes(data)


# --- 4. the plain-data unpickler has a work budget -------------------------------------


def shared_references(levels: int = 12, width: int = 10) -> bytes:
    """284 bytes: [1], then 12 lists of 10 references to the one before: 10**12 leaves."""
    ops = b"\x80\x04(K\x01l\x94"
    for i in range(levels):
        ops += b"(" + (b"h" + bytes([i])) * width + b"l\x94"
    return ops + b"."


def test_shared_reference_pickle_is_refused_at_once(tmp_path):
    s = make_session(tmp_path / "release")
    assert len(shared_references()) == 284
    write_info(s, shared_references())
    refused_import(tmp_path, "rgb_info.pkl", "unfolds to more than 10,000,000 objects", seconds=20)


def test_zero_stride_ndarray_pickle_is_refused(tmp_path):
    s = make_session(tmp_path / "release")
    big = (10**12).to_bytes(6, "little")  # ndarray((10**12, 2), 'b', b'xx', 0, (0, 0))
    data = b"\x80\x04cnumpy\nndarray\n(\x8a\x06" + big + b"K\x02\x86\x8c\x01bC\x02xxK\x00"
    data += b"K\x00K\x00\x86tR."
    assert len(data) <= 67
    assert pickle.loads(data).shape == (10**12, 2)  # what a plain unpickler builds
    write_info(s, data)
    refused_import(tmp_path, "rgb_info.pkl", "builds a numpy.ndarray", seconds=20)


def test_reconstruct_with_a_huge_shape_is_refused_before_allocating(tmp_path):
    s = make_session(tmp_path / "release")
    big = (10**12).to_bytes(6, "little")
    data = b"\x80\x04cnumpy._core.multiarray\n_reconstruct\ncnumpy\nndarray\n\x8a\x06" + big
    data += b"K\x02\x86C\x01b\x87R."
    write_info(s, data)
    refused_import(tmp_path, "rgb_info.pkl", "builds arrays of more than 256 MiB", seconds=20)


def test_npy_declaring_more_than_it_holds_is_refused(tmp_path):
    s = make_session(tmp_path / "release")
    path = s / "xyz_world.npy"
    header = {"descr": "<f8", "fortran_order": False, "shape": (10**11, 3)}
    with path.open("wb") as fh:
        np.lib.format.write_array_header_1_0(fh, header)
        fh.write(b"\0" * 48)
    refused_import(tmp_path, "xyz_world.npy", "declares an array of shape (100000000000, 3)")


def test_numpy_pickles_still_load(tmp_path):  # the guard beside the budget (passes on main too)
    from and_dataset.core.untrusted import load_data_pickle

    value = [np.arange(6, dtype=np.int64).reshape(3, 2), np.float32(2.5), (1, "a", None)]
    path = tmp_path / "x.pkl"
    path.write_bytes(pickle.dumps(value, protocol=4))
    got = load_data_pickle(path)
    assert np.array_equal(got[0], value[0]) and got[1] == np.float32(2.5) and got[2] == value[2]


# --- 5. frames found by row-group metadata, whoever wrote the shard -----------------------


def _reference_frames(ds_root: Path) -> dict:
    """(recording_id, frame_index) -> RGB decoded with OpenCV straight from the shards."""
    out = {}
    for f in sorted((ds_root / "shards").glob("*.frames.parquet")):
        t = pq.read_table(f, columns=["recording_id", "frame_index", "jpeg"])
        for rid, fi, jpeg in zip(*(t[c].to_pylist() for c in t.column_names), strict=True):
            bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
            out[(rid, fi)] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    return out


def _rewrite(path: Path, writer: str) -> list[int]:
    """Rewrite a frames shard with another writer (Arrow schema kept: its metadata names
    the shard's schema); returns the row-group sizes it wrote."""
    table = pq.read_table(path)
    arrow_schema = pq.ParquetFile(path).metadata.metadata[b"ARROW:schema"].decode()
    tmp = path.with_name("rewritten.parquet")
    if writer == "pyarrow-default":
        pq.write_table(table, tmp)
    elif writer == "pyarrow-5-10-12":
        with pq.ParquetWriter(tmp, table.schema) as w:
            start, k = 0, 0
            while start < table.num_rows:
                n = (5, 10, 12)[k % 3]
                w.write_table(table.slice(start, n))
                start, k = start + n, k + 1
    elif writer.startswith("duckdb"):
        import duckdb

        con = duckdb.connect()
        con.execute("SET threads=2")
        con.register("t", table)
        group = ", ROW_GROUP_SIZE 7" if writer == "duckdb-7" else ""
        con.execute(
            f"COPY (SELECT * FROM t) TO '{tmp}' (FORMAT parquet{group}, "
            f"KV_METADATA {{'ARROW:schema': '{arrow_schema}'}})"
        )
        con.close()
    elif writer.startswith("polars"):
        import polars as pl

        # the shard's row groups of 8, as separate chunks: a writer keeping them is fine
        df = pl.from_arrow(table, rechunk=False)
        extra = {"row_group_size": 6} if writer == "polars-6" else {}
        df.write_parquet(tmp, metadata={"ARROW:schema": arrow_schema}, **extra)
    os.replace(tmp, path)
    md = pq.ParquetFile(path).metadata
    return [md.row_group(g).num_rows for g in range(md.num_row_groups)]


def _fix_checksums(ds_root: Path) -> None:
    entries = json.loads((ds_root / "meta/shards.json").read_text())
    for e in entries:
        p = ds_root / e["file"]
        e["bytes"] = p.stat().st_size
        e["sha256"] = hashlib.sha256(p.read_bytes()).hexdigest()
    (ds_root / "meta/shards.json").write_text(json.dumps(entries))


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> Path:
    """A 5 s synthetic walk at 48 px, clips of 2 + 2 frames, frames in row groups of 8."""
    from and_dataset.clips.segment import ClipConfig
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.shards.writer import SegmentConfig, build_dataset
    from and_dataset.sources.folder import open_synthetic_recording
    from and_dataset.synthetic import SynthOptions, synthesize

    tmp = tmp_path_factory.mktemp("hostile_ds")
    opts = SynthOptions(seed=3, duration_s=5.05, image_size=128)
    rec = synthesize(tmp / "rec", opts, progress=False).path
    work = ingest_recording(
        open_synthetic_recording(rec),
        tmp / "work",
        IngestConfig(width=48, height=48, focal=15.0),
        progress=False,
    ).path
    cfg = SegmentConfig(
        clip=ClipConfig(2, 2, 0.05, 0.05),
        allow_unblurred=True,
        row_group_frames=8,
        shard_bytes=400_000,
    )
    build_dataset([work], tmp / "ds", cfg, progress=False)
    return tmp / "ds"


WRITERS = [
    "pyarrow-default",
    "pyarrow-5-10-12",
    "duckdb-default",
    "duckdb-7",
    "polars-default",
    "polars-6",
]


def test_shards_of_other_writers_give_the_right_frames(small_dataset, tmp_path):
    from and_dataset.loader import ClipDataset, SampleConfig
    from and_dataset.shards.validate import validate_dataset

    reference = _reference_frames(small_dataset)
    uneven = 0
    for writer in WRITERS:
        ds = tmp_path / writer
        shutil.copytree(small_dataset, ds)
        sizes = [_rewrite(f, writer) for f in sorted((ds / "shards").glob("*.frames.parquet"))]
        uneven += any(len(set(s[:-1] or s)) > 1 or s[0] != 8 for s in sizes)
        _fix_checksums(ds)
        report = validate_dataset(ds, deep=True)
        assert report.ok, (writer, report.problems)
        clips = ClipDataset(ds, config=SampleConfig(image_size=48, future_images=True),
                            allow_unblurred=True)  # fmt: skip
        table = clips.index.ds.clips(columns=["recording_id", "frame_indices"])
        rids = table["recording_id"].to_pylist()
        idx = table["frame_indices"].to_pylist()
        for i in range(len(clips)):
            sample = clips[i]
            images = np.concatenate([sample["images"], sample["future_images"]])  # T, 3, S, S
            for k, fi in enumerate(idx[i]):
                ref = reference[(rids[i], fi)].transpose(2, 0, 1)
                # the loader's decoder (simplejpeg) and OpenCV's libjpeg: within 2 levels
                err = np.abs(images[k].astype(int) - ref.astype(int)).max()
                assert err <= 2, (writer, i, k, fi, err)
    assert uneven >= 3  # most writers left row groups of other sizes than the shard's 8


def test_clip_rows_outside_the_shard_are_one_line(small_dataset, tmp_path):
    from and_dataset.loader import ClipDataset, SampleConfig

    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    path = next((ds / "shards").glob("*.clips.parquet"))
    t = pq.read_table(path)
    rows = t["frame_rows"].to_pylist()
    rows[0] = [10**6 + k for k in range(len(rows[0]))]
    col = pa.array(rows, t.schema.field("frame_rows").type)
    t = t.set_column(t.column_names.index("frame_rows"), t.schema.field("frame_rows"), col)
    pq.write_table(t.replace_schema_metadata(t.schema.metadata), path)
    _fix_checksums(ds)
    clips = ClipDataset(ds, config=SampleConfig(image_size=48), allow_unblurred=True)
    with pytest.raises(InputError, match=r"frames.parquet: a clip refers to frame row 1000000"):
        clips[0]
    r = run("validate", ds, "--deep")
    assert r.exit_code == 1 and "frame rows outside shard" in r.output + r.stderr


# --- 6. work-folder paths stay inside the recording --------------------------------------


def _imported(tmp_path: Path) -> Path:
    make_session(tmp_path / "release")
    r = run("import-release", tmp_path / "release", "--out", tmp_path / "work", "--quiet")
    assert r.exit_code == 0, r.output + r.stderr
    return tmp_path / "work" / "Plaza_jan10"


def _set_column(rec: Path, column: str, row: int, value: str) -> None:
    t = pq.read_table(rec / "frames.parquet")
    values = t[column].to_pylist()
    values[row] = value
    i = t.column_names.index(column)
    t = t.set_column(i, t.schema.field(column), pa.array(values, t.schema.field(column).type))
    pq.write_table(t, rec / "frames.parquet")


@pytest.mark.parametrize("column", ["file", "depth_file"])
def test_segment_refuses_a_frame_file_outside_the_recording(tmp_path, column):
    rec = _imported(tmp_path)
    secret = tmp_path / "secret.jpg"
    shutil.copy(rec / "frames" / "000003.jpg", secret)  # a valid JPEG someone else owns
    _set_column(rec, column, 3, "../../secret.jpg")
    out = tmp_path / "ds"
    before = snapshot(tmp_path, [out])
    r = run("segment", tmp_path / "work", "--out", out, *CLIP)
    one_error(r, "frames.parquet", "row 3", "'../../secret.jpg'")
    assert snapshot(tmp_path, [out]) == before and not out.exists()


def test_blur_touches_no_file_outside_the_recording(tmp_path):
    rec = _imported(tmp_path)
    elsewhere = tmp_path / "mine"
    elsewhere.mkdir()
    shutil.copy(rec / "frames" / "000002.jpg", elsewhere / "photo.jpg")
    (elsewhere / ".notes.tmp").write_text("my notes")  # blur clears its own *.tmp
    _set_column(rec, "file", 2, "frames/../../../mine/photo.jpg")
    before = snapshot(tmp_path, [rec])
    r = run("blur", tmp_path / "work", "--quiet")
    one_error(r, "frames.parquet", "row 2", "leaves the dataset folder")
    assert snapshot(tmp_path, [rec]) == before


def test_a_symlink_in_frames_out_of_the_recording_is_refused(tmp_path):
    rec = _imported(tmp_path)
    secret = tmp_path / "secret.jpg"
    shutil.copy(rec / "frames" / "000004.jpg", secret)
    (rec / "frames" / "000004.jpg").unlink()
    (rec / "frames" / "000004.jpg").symlink_to(secret)
    out = tmp_path / "ds"
    before = snapshot(tmp_path, [out])
    r = run("segment", tmp_path / "work", "--out", out, *CLIP)
    one_error(r, "frames.parquet", "row 4", "leads outside frames/")
    assert snapshot(tmp_path, [out]) == before


# --- 7. sessions.csv is real CSV --------------------------------------------------------


def test_sessions_csv_round_trips_commas_and_quotes(tmp_path):
    import csv

    location = 'Plaza, "north" side'  # a newline is no location name: refused as given
    make_session(tmp_path / "release")
    r = run("import-release", tmp_path / "release", "--out", tmp_path / "work", "--location",
            location, "--split", "train", "--quiet")  # fmt: skip
    assert r.exit_code == 0, r.output + r.stderr
    r = run("segment", tmp_path / "work", "--out", tmp_path / "ds", *CLIP)
    assert r.exit_code == 0, r.output + r.stderr
    r = run("export", tmp_path / "ds", "--format", "lookout-release", "--out", tmp_path / "rel")
    assert r.exit_code == 0, r.output + r.stderr
    with (tmp_path / "rel/sessions.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows == [["session", "location", "split"], ["Plaza_jan10", location, "train"]]
    r = run("import-release", tmp_path / "rel", "--out", tmp_path / "work2", "--manifest",
            tmp_path / "rel/sessions.csv", "--quiet")  # fmt: skip
    assert r.exit_code == 0, r.output + r.stderr
    manifest = read_ingested(tmp_path / "work2/Plaza_jan10").manifest
    assert (manifest["location"], manifest["split"]) == (location, "train")


# --- 8. hangs and blow-ups ---------------------------------------------------------------


@pytest.mark.parametrize("which", ["png", "depth"])
def test_a_fifo_in_place_of_a_frame_does_not_hang(tmp_path, which):
    s = make_session(tmp_path / "release")
    name = "5_undistorted_32_16.png" if which == "png" else "5_undistorted_32_16_depth_metric.npy"
    (s / FRAMES / name).unlink()
    os.mkfifo(s / FRAMES / name)
    refused_import(tmp_path, name, "is not a regular file (a FIFO)", seconds=20)


def _rewrite_info(s: Path, change) -> None:
    info = pickle.loads((s / "rgb_data/rgb_info.pkl").read_bytes())
    write_info(s, pickle.dumps(change(info), protocol=4))


def test_a_frame_number_far_ahead_of_its_time_is_refused(tmp_path):
    s = make_session(tmp_path / "release")
    _rewrite_info(s, lambda info: [*info[:-1], (600_000_000, info[-1][1])])
    (s / FRAMES / "11_undistorted_32_16.png").rename(s / FRAMES / "600000000_undistorted_32_16.png")
    refused_import(tmp_path, "rgb_info.pkl", "frame number jumps from 10 to 600000000")


def test_a_frame_number_edited_in_a_work_folder_is_refused_by_segment(tmp_path):
    rec = _imported(tmp_path)
    t = pq.read_table(rec / "frames.parquet")
    fi = t["frame_index"].to_numpy().copy()
    fi[-1] = 600_000_000
    t = t.set_column(t.column_names.index("frame_index"), "frame_index", pa.array(fi))
    pq.write_table(t, rec / "frames.parquet")
    out = tmp_path / "ds"
    before = snapshot(tmp_path, [out])
    r = run("segment", tmp_path / "work", "--out", out, *CLIP, seconds=30)
    one_error(r, "frames.parquet", "frame number jumps")
    assert snapshot(tmp_path, [out]) == before


def _png_declaring(width: int, height: int) -> bytes:
    """A PNG whose header declares width x height and whose data is a few bytes."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0" * 64))
        + chunk(b"IEND", b"")
    )


def test_a_png_declaring_gigapixels_is_refused_before_decoding(tmp_path):
    s = make_session(tmp_path / "release")
    (s / FRAMES / "0_undistorted_32_16.png").write_bytes(_png_declaring(60000, 60000))
    refused_import(tmp_path, "0_undistorted_32_16.png", "declares a 60000x60000 image")


def test_a_later_png_of_another_declared_size_is_refused_before_decoding(tmp_path, monkeypatch):
    s = make_session(tmp_path / "release")
    bomb = _png_declaring(8000, 8000)
    (s / FRAMES / "7_undistorted_32_16.png").write_bytes(bomb)
    decoded = []
    real = cv2.imdecode

    def imdecode(buf, flags):
        decoded.append(bytes(buf))
        return real(buf, flags)

    monkeypatch.setattr(cv2, "imdecode", imdecode)
    refused_import(tmp_path, "7_undistorted_32_16.png", "frame declares 8000x8000")
    assert decoded and bomb not in decoded  # refused from its header, never decoded


def _server(handler):
    import http.server
    import threading

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def test_a_silent_server_times_out(monkeypatch):
    import http.server
    import threading

    from and_dataset.shards.reader import AndDataset

    release = threading.Event()

    class Silent(http.server.BaseHTTPRequestHandler):
        def log_message(self, *args):
            pass

        def do_HEAD(self):
            release.wait(30)

        do_GET = do_HEAD

    monkeypatch.setenv("AND_REMOTE_TIMEOUT_S", "1")
    server = _server(Silent)
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/ds"
        with deadline(20), pytest.raises(InputError, match="no answer from the server within 1 s"):
            AndDataset(url)
    finally:
        release.set()
        server.shutdown()


def test_an_endless_body_is_cut_off(monkeypatch, tmp_path):
    import http.server

    from and_dataset.shards.reader import AndDataset
    from and_dataset.storage import remote

    sent = []

    class Endless(http.server.BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.0"  # no length: the body ends when the server says so

        def log_message(self, *args):
            pass

        def do_HEAD(self):
            self.send_response(200)
            self.end_headers()

        def do_GET(self):
            self.send_response(200)
            self.end_headers()
            with contextlib.suppress(OSError):
                for _ in range(4096):  # 256 MiB at most: the test itself is bounded
                    self.wfile.write(b"[" * 65536)
                    sent.append(1)

    monkeypatch.setattr(remote, "MAX_META_BYTES", 2**20)
    monkeypatch.setenv("AND_REMOTE_TIMEOUT_S", "5")
    server = _server(Endless)
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/ds"
        with deadline(30), pytest.raises(InputError, match="info.json: is longer than 1,048,576"):
            AndDataset(url, cache_dir=tmp_path / "cache")
    finally:
        server.shutdown()
    assert len(sent) < 4096


def _shard_ranges_server(root: Path, answer):
    """A server of the dataset ``root`` that serves every file as it is, but answers a
    shard's range request with ``answer(handler)``: 206 sent, then what it writes."""
    import http.server

    class ShardRanges(http.server.SimpleHTTPRequestHandler):
        protocol_version = "HTTP/1.0"  # no length: the body ends when the server says so

        def __init__(self, *args, **kwargs):
            super().__init__(*args, directory=str(root), **kwargs)

        def log_message(self, *args):
            pass

        def do_GET(self):
            if "Range" not in self.headers or "/shards/" not in self.path:
                return super().do_GET()
            self.send_response(206)
            self.end_headers()
            answer(self)

    server = _server(ShardRanges)
    return server, f"http://127.0.0.1:{server.server_address[1]}"


def test_an_endless_range_answer_is_cut_off(small_dataset, monkeypatch, tmp_path):
    """A server that answers a shard's range request with 206 and a body without end: the
    read stops a little past the range asked for and fails with a line that says so (fsspec
    alone reads a 206 body whole)."""
    from and_dataset.shards.reader import AndDataset

    sent = []

    def endless(handler):
        with contextlib.suppress(OSError):
            for _ in range(4096):  # 256 MiB at most: the test itself is bounded
                handler.wfile.write(b"\0" * 65536)
                sent.append(1)

    monkeypatch.setenv("AND_REMOTE_TIMEOUT_S", "5")
    server, url = _shard_ranges_server(small_dataset, endless)
    try:
        ds = AndDataset(url, cache_dir=tmp_path / "cache")
        with (
            deadline(60),
            pytest.raises(
                InputError,
                match=r"cannot read the shard from the server \(the server sent more than "
                r"the [0-9,]+ bytes of the range",
            ) as err,
        ):
            ds.clips()
    finally:
        server.shutdown()
    assert "shards/" in str(err.value.path)
    assert len(sent) < 4096


def test_a_shard_read_that_stalls_times_out_with_the_reason(small_dataset, monkeypatch, tmp_path):
    """A server that starts a shard's range answer and then says nothing: the read fails
    after $AND_REMOTE_TIMEOUT_S with that reason, naming the shard (fsspec's block cache
    alone turned it into "a bytes-like object is required")."""
    import threading

    from and_dataset.shards.reader import AndDataset

    release = threading.Event()

    def stall(handler):
        handler.wfile.write(b"PAR1")
        handler.wfile.flush()
        release.wait(30)

    monkeypatch.setenv("AND_REMOTE_TIMEOUT_S", "1")
    server, url = _shard_ranges_server(small_dataset, stall)
    try:
        ds = AndDataset(url, cache_dir=tmp_path / "cache")
        want = r"cannot read the shard from the server \(no answer from the server within 1 s"
        with deadline(30), pytest.raises(InputError, match=want) as err:
            ds.clips()
    finally:
        release.set()
        server.shutdown()
    assert "shards/" in str(err.value.path)


# --- 9. smaller ones ----------------------------------------------------------------------


def test_zero_padded_duplicate_frame_names_are_refused(tmp_path):
    s = make_session(tmp_path / "release")
    shutil.copy(s / FRAMES / "3_undistorted_32_16.png", s / FRAMES / "003_undistorted_32_16.png")
    refused_import(
        tmp_path, "003_undistorted_32_16.png and 3_undistorted_32_16.png are both frame 3"
    )


def test_a_focal_length_of_1e308_is_refused(tmp_path):
    s = make_session(tmp_path / "release")
    np.save(
        s / "rgb_data/pix_T_rgbcam_ver_aa.npy",
        np.array([[1e308, 0, 15.5], [0, 1e308, 15.5], [0, 0, 1]]),
    )
    refused_import(tmp_path, "pix_T_rgbcam_ver_aa.npy", "focal length fx 1e+308")


def test_validate_refuses_a_focal_length_of_1e308(small_dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    path = next((ds / "shards").glob("*.frames.parquet"))
    t = pq.read_table(path)
    K = np.array(t["K"].to_pylist())
    K[:, 0] = K[:, 4] = 1e308
    col = pa.array(K.tolist(), t.schema.field("K").type)
    t = t.set_column(t.column_names.index("K"), t.schema.field("K"), col)
    pq.write_table(t, path, row_group_size=8)
    _fix_checksums(ds)
    r = run("validate", ds)
    assert r.exit_code == 1, r.output + r.stderr
    assert (
        "K (fx 1e+308, fy 1e+308, cx 23.5" in r.output + r.stderr
        and "is not the pinhole of a 48x48 frame" in r.output + r.stderr
    )


def test_a_hub_id_in_a_config_is_never_fetched(monkeypatch):
    from transformers import Dinov2WithRegistersModel

    from and_dataset.lookout.model.config import ModelConfig
    from and_dataset.lookout.model.network import build_model

    fetched = []
    monkeypatch.setattr(Dinov2WithRegistersModel, "from_pretrained",
                        classmethod(lambda cls, *a, **k: fetched.append(a) or 1 / 0))  # fmt: skip
    cfg = ModelConfig(backbone="dinov2", backbone_path="facebook/dinov2-with-registers-small")
    with pytest.raises(InputError, match="hub ids are not fetched"):
        build_model(cfg)
    assert fetched == []


def _control_name() -> str:
    return "Evil\nerror: forged\u202e_jan10"


def test_control_and_bidi_characters_in_a_session_name_are_escaped(tmp_path):
    make_session(tmp_path / "release", name=_control_name())  # refused: its name is printed
    make_session(tmp_path / "release", name="Good_jan10")
    r = run("import-release", tmp_path / "release", "--out", tmp_path / "work", "--quiet")
    line = one_error(r, "Evil\\nerror: forged\\u202e_jan10", "holds a control or invisible")
    assert "\u202e" not in r.stdout + r.stderr and "\nerror: forged" not in r.stdout + r.stderr
    assert line.startswith("error: ")
    assert "failed: Evil\\nerror: forged\\u202e_jan10" in r.stdout
    assert read_ingested(tmp_path / "work/Good_jan10").manifest["location"] == "Good"


def test_a_symlinked_session_is_refused_and_the_others_imported(tmp_path):
    make_session(tmp_path / "elsewhere", name="Outside_jan10")
    make_session(tmp_path / "release", name="Good_jan10")
    (tmp_path / "release/Link_jan10").symlink_to(tmp_path / "elsewhere/Outside_jan10")
    before = snapshot(tmp_path, [tmp_path / "work"])
    r = run("import-release", tmp_path / "release", "--out", tmp_path / "work", "--quiet")
    one_error(r, "Link_jan10", "leads outside")
    assert "imported  Good_jan10" in r.stdout and "1 of 2 sessions" in r.stdout
    assert snapshot(tmp_path, [tmp_path / "work"]) == before
    assert not (tmp_path / "work/Link_jan10").exists()


def test_an_unexpected_error_in_one_session_lets_the_others_go_on(tmp_path, monkeypatch):
    from and_dataset.interop import release

    make_session(tmp_path / "release", name="A_jan10")
    make_session(tmp_path / "release", name="B_jan10")
    real = release.read_session

    def flaky(path, turn=None):
        if Path(path).name == "A_jan10":
            raise ZeroDivisionError("division by zero")
        return real(path, turn)

    monkeypatch.setattr(release, "read_session", flaky)
    r = run("import-release", tmp_path / "release", "--out", tmp_path / "work", "--quiet")
    one_error(r, "A_jan10", "unexpected ZeroDivisionError (division by zero)")
    assert "imported  B_jan10" in r.stdout and (tmp_path / "work/B_jan10/manifest.json").is_file()


# --- 10. tracebacks on user input become one line ------------------------------------------


def test_a_time_beyond_64_bits_is_one_line(tmp_path):
    s = make_session(tmp_path / "release")
    _rewrite_info(s, lambda info: [(i, t + (2**70 if i == 4 else 0)) for i, t in info])
    refused_import(tmp_path, "rgb_info.pkl", "not 64-bit integers")


def test_a_negative_frame_number_is_one_line(tmp_path):
    s = make_session(tmp_path / "release")
    _rewrite_info(s, lambda info: [(i - 1 if i == 0 else i, t) for i, t in info])
    (s / FRAMES / "0_undistorted_32_16.png").rename(s / FRAMES / "x.png")
    refused_import(tmp_path, "rgb_info.pkl", "frame number -1 is outside")


def _deep_json(n: int = 100_000) -> str:
    return "[" * n + "]" * n


@pytest.mark.parametrize("name", ["info.json", "shards.json"])
def test_deep_json_in_a_dataset_is_one_line(small_dataset, tmp_path, name):
    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    (ds / "meta" / name).write_text(_deep_json())
    before = snapshot(tmp_path)
    one_error(run("info", ds), f"meta/{name}", "not valid JSON")
    assert snapshot(tmp_path) == before


def test_deep_toml_in_a_train_config_is_one_line(small_dataset, tmp_path):
    from and_cli.train import main as train_main

    config = tmp_path / "deep.toml"
    config.write_text("[train]\nx = " + "[" * 100_000 + "]" * 100_000 + "\n")
    before = snapshot(tmp_path, [tmp_path / "run"])
    with deadline(60):
        args = ["fit", "--data", small_dataset, "--out", tmp_path / "run", "--config", config]
        r = CliRunner().invoke(train_main, [str(a) for a in args])
    one_error(r, "deep.toml", "not valid TOML")
    assert snapshot(tmp_path, [tmp_path / "run"]) == before


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda info, shards: info.pop("clip"), "clip past / future are not frame counts"),
        (
            lambda info, shards: info["clip"].update(past="8"),
            "clip past / future are not frame counts",
        ),
        (lambda info, shards: shards[0].pop("bytes"), "entry 0 needs file, sha256, bytes and rows"),
        (
            lambda info, shards: shards[1].update(rows=-3),
            "entry 1 needs file, sha256, bytes and rows",
        ),
    ],
)
def test_damaged_meta_files_are_one_line(small_dataset, tmp_path, damage, message):
    ds = tmp_path / "ds"
    shutil.copytree(small_dataset, ds)
    info = json.loads((ds / "meta/info.json").read_text())
    shards = json.loads((ds / "meta/shards.json").read_text())
    damage(info, shards)
    (ds / "meta/info.json").write_text(json.dumps(info))
    (ds / "meta/shards.json").write_text(json.dumps(shards))
    for command in (["info", ds], ["validate", ds, "--deep"]):
        one_error(run(*command), "meta/", message)


def test_an_unlistable_frames_folder_is_one_line(tmp_path, monkeypatch):
    s = make_session(tmp_path / "release")
    frames = s / FRAMES
    real = Path.iterdir

    def iterdir(self):
        if self == frames:  # as chmod 000 does for a user other than root
            raise PermissionError(13, "Permission denied", str(self))
        return real(self)

    monkeypatch.setattr(Path, "iterdir", iterdir)
    refused_import(tmp_path, "undistorted_aa", "cannot list the frames (Permission denied)")


def test_a_session_name_that_is_not_utf8_is_one_line(tmp_path):
    make_session(tmp_path / "release", name="Good_jan10")
    raw = os.fsencode(tmp_path / "release") + b"/Caf\xe9_jan10"
    shutil.copytree(tmp_path / "release/Good_jan10", os.fsdecode(raw))
    os.unlink(os.fsdecode(raw) + "/xyz_world.npy")
    r = run("import-release", tmp_path / "release", "--out", tmp_path / "work", "--quiet")
    one_error(r, "Caf\\xe9_jan10", "is not valid UTF-8")  # it would name the recording
    assert "imported  Good_jan10" in r.stdout


def test_a_session_name_too_long_for_the_output_is_one_line(tmp_path):
    name = "S" * 240 + "_jan10"  # fits the release; .<name>.partial beside it would not
    make_session(tmp_path / "release", name=name)
    out = tmp_path / "work"
    before = snapshot(tmp_path, [out])
    r = run("import-release", tmp_path / "release", "--out", out, "--quiet")
    one_error(r, name[:40], "is 246 bytes long in UTF-8, more than 200")
    assert snapshot(tmp_path, [out]) == before


def test_a_resumed_run_with_an_edited_config_or_an_other_checkpoint_is_one_line(
    small_dataset, tmp_path
):
    import torch

    from and_cli.train import main as train_main
    from conftest import TINY

    base = ["--data", str(small_dataset), "--set", "model.T1=2", "--set", "model.T2=2",
            "--set", "train.steps=2", "--set", "train.val_split=\"\"", "--quiet"]  # fmt: skip
    sets = [a for kv in TINY if not kv.startswith(("model.T1", "model.T2")) for a in ("--set", kv)]

    def fit(out, *extra):
        with deadline(300):
            return CliRunner().invoke(train_main, ["fit", *base, *sets, "--out", str(out), *extra])

    r = fit(tmp_path / "run")
    assert r.exit_code == 0, r.output + r.stderr
    config = tmp_path / "run/config.toml"
    text = config.read_text()
    config.write_text(text.replace("head_dim = 32", "head_dim = 16"))
    one_error(fit(tmp_path / "run", "--resume"), "config.toml", "was changed since the run started")
    config.write_text(text)
    last = tmp_path / "run/checkpoints/last.pt"
    state = torch.load(last, weights_only=False)
    state["model"] = {k: v[:1] if v.ndim else v for k, v in state["model"].items()}
    torch.save(state, last)
    before = snapshot(tmp_path)
    one_error(fit(tmp_path / "run", "--resume"), "last.pt", "does not fit this run's model")
    assert snapshot(tmp_path) == before


# --- the fuzz loop, small ---------------------------------------------------------------


def test_a_short_fuzz_pass_finds_no_traceback_hang_or_outside_change():
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[1] / "bench" / "fuzz.py"
    args = [sys.executable, str(script), "--cases", "30", "--seed", "3", "--timeout", "20"]
    r = subprocess.run(args, capture_output=True, text=True, timeout=600)
    rows = {ln.split("|")[1].strip(): ln for ln in r.stdout.splitlines() if ln.startswith("| ")}
    assert r.returncode == 0, r.stdout + r.stderr[-2000:]
    for family in ("release", "work", "dataset"):
        cells = [c.strip() for c in rows[family].split("|")[1:-1]]
        cases, ok, refused, traceback, hang, outside = map(int, cells[1:7])
        assert cases == 10 and ok + refused == cases and traceback == hang == outside == 0, cells


def test_a_full_disk_during_a_checkpoint_is_one_line_and_leaves_no_tmp(tmp_path, monkeypatch):
    import torch

    from and_dataset.core.errors import OutputError
    from and_dataset.lookout.train import runs

    run = runs.RunFolder(tmp_path / "run")
    run.checkpoints.mkdir(parents=True)

    def full(state, fh):  # what torch.save says when the disk fills mid-write
        fh.write(b"PK\x03\x04" + b"\0" * 100)
        raise RuntimeError("[enforce fail at inline_container.cc:778] . PytorchStreamWriter "
                           "failed writing file data/0: file write failed")  # fmt: skip

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(OutputError, match="cannot write a checkpoint .*file write failed"):
        runs.save_checkpoint(run, {"step": 1}, 1, keep=2)
    assert list(run.checkpoints.iterdir()) == []


@pytest.fixture(scope="module")
def synth_folder(tmp_path_factory) -> Path:
    from and_dataset.synthetic import SynthOptions, synthesize

    tmp = tmp_path_factory.mktemp("hostile_synth")
    return synthesize(tmp / "rec", SynthOptions(seed=1, duration_s=1.0, image_size=64),
                      progress=False).path  # fmt: skip


def _ingest_folder_refused(tmp_path: Path, rec: Path, *parts: str) -> None:
    out = tmp_path / "work"
    before = snapshot(tmp_path, [out])
    r = run("ingest", "--folder", rec, "--out", out, "--quiet")
    one_error(r, *parts)
    assert snapshot(tmp_path, [out]) == before


def test_zero_padded_duplicates_in_a_frame_folder_are_refused(synth_folder, tmp_path):
    rec = tmp_path / "rec"
    shutil.copytree(synth_folder, rec)
    shutil.copy(rec / "rgb/000003.jpg", rec / "rgb/03.jpg")
    _ingest_folder_refused(tmp_path, rec, "000003.jpg and 03.jpg are both frame 3")


def test_a_frame_list_time_beyond_64_bits_is_one_line(synth_folder, tmp_path):
    rec = tmp_path / "rec"
    shutil.copytree(synth_folder, rec)
    lines = (rec / "rgb/frames.csv").read_text().splitlines()
    lines[3] = f"2,{2**70}"
    (rec / "rgb/frames.csv").write_text("\n".join(lines) + "\n")
    _ingest_folder_refused(tmp_path, rec, "frames.csv", "frame list needs integer columns")


def test_an_int_beyond_float64_in_camera_json_is_refused_in_one_line(small_dataset, tmp_path):
    """Found by bench/fuzz.py (seed 12): a pinhole number of 400 digits raised TypeError."""
    from and_dataset.core.errors import InputError

    work = small_dataset.parent / "work"
    rec = next(p for p in work.iterdir() if (p / "camera.json").is_file())
    copy = tmp_path / rec.name
    shutil.copytree(rec, copy)
    for key, value in (("fx", 10**400), ("K", [[10**400, 0, 0], [0, 1, 0], [0, 0, 1]])):
        camera = json.loads((rec / "camera.json").read_text())
        camera[key] = value
        (copy / "camera.json").write_text(json.dumps(camera))
        with pytest.raises(InputError, match=f"damaged: {key} missing or not numbers"):
            read_ingested(copy)


def test_a_frames_table_with_undecodable_column_names_is_refused(small_dataset, tmp_path):
    """Found by bench/fuzz.py (seeds 12, 13): pyarrow reads such a table and raises
    UnicodeDecodeError only when its column names are asked for."""
    from and_dataset.core.errors import InputError

    work = small_dataset.parent / "work"
    rec = next(p for p in work.iterdir() if (p / "frames.parquet").is_file())
    copy = tmp_path / rec.name
    shutil.copytree(rec, copy)
    table = pq.read_table(rec / "frames.parquet")
    pq.write_table(table.rename_columns([*table.column_names[:-1], "zzzz"]),
                   copy / "frames.parquet", store_schema=False)  # fmt: skip
    raw = (copy / "frames.parquet").read_bytes().replace(b"zzzz", b"\xff\xfezz")
    (copy / "frames.parquet").write_bytes(raw)
    with pytest.raises(InputError, match="cannot read the frames table"):
        read_ingested(copy)._frames  # noqa: B018 - reading it is the test
