"""`and-build blur` on a hostile or damaged work folder: a link or FIFO planted where the
blur log goes is refused with nothing written, a second blur of a recording refuses
naming the first, a log line cut by a crash is dropped before the next records, and an
empty frame file is one line naming it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_cli.blur_cmd import blur
from and_dataset.blur.records import log_path, read_blur_records, unblurred_frames
from and_dataset.core.locks import lock_path

N_FRAMES = 3


@pytest.fixture()
def work(tmp_path) -> tuple[Path, Path]:
    """A work folder with one ingested recording of plain (face-free) frames."""
    rec = tmp_path / "work" / "walk"
    (rec / "frames").mkdir(parents=True)
    rng = np.random.default_rng(0)
    files = [f"frames/{i * 6:06d}.jpg" for i in range(N_FRAMES)]
    for file in files:
        cv2.imwrite(str(rec / file), rng.integers(0, 255, (96, 128, 3), np.uint8))
    camera = {"width": 128, "height": 96, "fx": 150.0, "fy": 150.0, "cx": 63.5, "cy": 47.5}
    (rec / "camera.json").write_text(json.dumps(camera))
    table = {
        "frame_index": pa.array([i * 6 for i in range(N_FRAMES)], pa.int64()),
        "t_ns": pa.array([i * 300_000_000 for i in range(N_FRAMES)], pa.int64()),
        "file": pa.array(files, pa.string()),
        "pose_valid": pa.array([True] * N_FRAMES, pa.bool_()),
    }
    pq.write_table(pa.table(table), rec / "frames.parquet")
    pq.write_table(pa.table({"x": pa.array([], pa.float32())}), rec / "points.parquet")
    (rec / "manifest.json").write_text(json.dumps({"name": "walk", "complete": True}))
    return tmp_path / "work", rec


def run_blur(*args) -> tuple[int, str]:
    result = CliRunner().invoke(blur, [*map(str, args), "--quiet"])
    return result.exit_code, result.output


def one_error_line(code: int, out: str, *words: str) -> None:
    assert code == 1, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), out
    assert all(w in lines[0] for w in words), out
    assert "Traceback" not in out


def frames_of(rec: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((rec / "frames").iterdir())}


# -- links and special files where blur writes ----------------------------------------------


def _plant(rec: Path, victim: Path, where: str) -> Path:
    """Plant ``where`` in ``rec``; returns the path blur must refuse."""
    blur_dir = rec / "blur"
    if where == "folder link":
        victim.mkdir()
        blur_dir.symlink_to(victim, target_is_directory=True)
        return blur_dir
    blur_dir.mkdir()
    victim.write_bytes(b"")  # empty: a log blur would happily append to
    name = "summary.json" if where == "summary link" else "log.jsonl"
    if where == "log folder":
        (blur_dir / name).mkdir()
    else:
        (blur_dir / name).symlink_to(victim)
    return blur_dir / name


@pytest.mark.parametrize("where", ["folder link", "log link", "summary link", "log folder"])
def test_a_link_or_folder_where_blur_writes_is_refused_untouched(work, tmp_path, where):
    root, rec = work
    victim = tmp_path / "victim"
    refused = _plant(rec, victim, where)
    before = frames_of(rec)
    code, out = run_blur(root)
    one_error_line(code, out, str(refused), "is a symlink or not a regular file")
    if victim.is_dir():
        assert list(victim.iterdir()) == []
    else:
        assert victim.read_bytes() == b""
    assert frames_of(rec) == before


def test_a_fifo_at_the_blur_log_is_refused_not_waited_on(work):
    root, rec = work
    (rec / "blur").mkdir()
    os.mkfifo(rec / "blur" / "log.jsonl")
    p = subprocess.run(
        [
            sys.executable,
            "-c",
            "from and_cli.build import main; main()",
            "blur",
            str(root),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=120,  # a blocking open of the FIFO would wait here for ever
    )
    one_error_line(p.returncode, p.stdout + p.stderr, str(rec / "blur" / "log.jsonl"))
    assert not (rec / "blur" / "summary.json").exists()


# -- one writer per recording ---------------------------------------------------------------

HOLDER = """
import sys
from and_dataset.core.locks import hold
with hold(sys.argv[1]):
    print("held", flush=True)
    sys.stdin.read()
"""


def test_blur_of_a_work_folder_refuses_a_recording_another_blur_holds(work):
    root, rec = work
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(rec)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "held"
        before = frames_of(rec)
        code, out = run_blur(root)
        one_error_line(code, out, f"(pid {proc.pid} ", "is writing this recording now")
        assert str(lock_path(rec)) in out
        assert frames_of(rec) == before and not (rec / "blur").exists()
    finally:
        proc.stdin.close()
        proc.wait(timeout=30)
    code, out = run_blur(root)  # the holder gone: blur goes on
    assert code == 0, out
    assert not lock_path(rec).exists() and not lock_path(root).exists()


# -- a log cut by a crash -------------------------------------------------------------------


def test_a_torn_last_log_line_is_dropped_before_the_next_records(work):
    root, rec = work
    assert run_blur(root)[0] == 0
    log = log_path(rec)
    whole = log.read_bytes()
    log.write_bytes(whole[:-40])  # a crash while the last record was appended
    for _ in range(2):  # the resumed run, and one after it
        code, out = run_blur(root)
        assert code == 0, out
    lines = log.read_bytes().split(b"\n")
    assert lines[-1] == b"" and all(json.loads(line) for line in lines[:-1])
    assert len(lines) - 1 == N_FRAMES  # the cut record is gone, its frame logged again
    assert sorted(read_blur_records(rec)) == [0, 6, 12] and unblurred_frames(rec) == []


def test_a_whole_last_record_without_its_newline_is_kept(work):
    root, rec = work
    assert run_blur(root)[0] == 0
    log = log_path(rec)
    whole = log.read_bytes()
    log.write_bytes(whole[:-1])
    code, out = run_blur(root)
    assert code == 0 and "0 checked, 3 already blurred" in out, out
    assert log.read_bytes() == whole


def test_an_invalid_whole_line_before_the_last_stays_an_error(work):
    root, rec = work
    assert run_blur(root)[0] == 0
    log = log_path(rec)
    damaged = b"garbage\n" + log.read_bytes()
    log.write_bytes(damaged)
    one_error_line(*run_blur(root), str(log), "blur log line 1 is not a valid blur record")
    assert log.read_bytes() == damaged


# -- damaged frames -------------------------------------------------------------------------


def test_an_empty_frame_file_is_one_line_naming_it(work):
    root, rec = work
    empty = rec / "frames" / "000006.jpg"
    empty.write_bytes(b"")
    one_error_line(*run_blur(root), str(empty), "image file is empty (0 bytes)")
