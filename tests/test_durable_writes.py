"""An output is on disk before it is marked complete: every file of a build is flushed
(fsync) before the rename or mark that completes it, and the folder holding the new name
after it. A power cut then leaves the old output or the new one, never a complete-looking
one whose files came back empty. Checked by watching the system calls of real builds."""

from __future__ import annotations

import errno
import json
import os
import time
from pathlib import Path

import cv2
import pytest
from click.testing import CliRunner

from and_cli.blur_cmd import blur
from and_dataset.clips.segment import ClipConfig
from and_dataset.core.atomic import DEMO, in_place
from and_dataset.core.errors import OutputError
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.synthetic import SynthOptions, synthesize
from conftest import ingest_small


class Syscalls:
    """Records fsyncs (inode and time) and renames / unlinks, calling the real ones."""

    def __init__(self, monkeypatch):
        self.synced: dict[tuple[int, int], int] = {}  # (dev, ino) -> time_ns of the last fsync
        self.events: list[tuple] = []
        real_fsync, real_rename, real_replace = os.fsync, os.rename, os.replace
        real_unlink = os.unlink

        def fsync(fd):
            real_fsync(fd)
            st = os.fstat(fd)
            self.synced[(st.st_dev, st.st_ino)] = time.time_ns()
            self.events.append(("fsync", (st.st_dev, st.st_ino)))

        def moved(real):
            def call(src, dst, *a, **k):
                self.before_rename(Path(src), Path(dst))
                real(src, dst, *a, **k)
                self.events.append(("rename", Path(src), Path(dst)))

            return call

        def unlink(path, *a, **k):
            self.before_unlink(Path(path))
            real_unlink(path, *a, **k)
            self.events.append(("unlink", Path(path)))

        monkeypatch.setattr(os, "fsync", fsync)
        monkeypatch.setattr(os, "rename", moved(real_rename))
        monkeypatch.setattr(os, "replace", moved(real_replace))
        monkeypatch.setattr(os, "unlink", unlink)
        self.unsynced_at_rename: dict[Path, list[str]] = {}
        self.unsynced_at_unlink: dict[Path, list[str]] = {}

    def unsynced(self, root: Path) -> list[str]:
        """Files under ``root`` (or ``root`` itself) not flushed since their last change."""
        paths = [root] if root.is_file() else [p for p in root.rglob("*") if p.is_file()]
        late = []
        for p in paths:
            st = os.lstat(p)
            if p.is_symlink():
                continue
            when = self.synced.get((st.st_dev, st.st_ino))
            if when is None or when < st.st_mtime_ns:
                late.append(str(p.relative_to(root.parent)))
        return late

    def before_rename(self, src: Path, dst: Path) -> None:
        if src.exists():
            self.unsynced_at_rename[dst] = self.unsynced(src)

    def before_unlink(self, path: Path) -> None:
        if path.name == ".and-partial":
            self.unsynced_at_unlink[path.parent] = [
                f for f in self.unsynced(path.parent) if not f.endswith(".and-partial")
            ]

    def dir_synced_after(self, event: tuple, folder: Path) -> bool:
        """The folder ``folder`` was flushed after ``event`` (its new name on disk)."""
        st = os.stat(folder)
        later = self.events[self.events.index(event) + 1 :]
        return ("fsync", (st.st_dev, st.st_ino)) in later


@pytest.fixture()
def recording(tmp_path) -> Path:
    return synthesize(
        tmp_path / "rec", SynthOptions(seed=5, duration_s=3.05, image_size=96), progress=False
    ).path


def test_an_ingested_recording_is_on_disk_before_it_is_renamed_into_place(
    recording, tmp_path, monkeypatch
):
    calls = Syscalls(monkeypatch)
    out = ingest_small(recording, tmp_path)
    assert calls.unsynced_at_rename.get(out) == []
    assert len([p for p in out.rglob("*") if p.is_file()]) > 20  # frames, depth, tables
    (renamed,) = [e for e in calls.events if e[0] == "rename" and e[2] == out]
    assert calls.dir_synced_after(renamed, out.parent)


def test_an_output_built_in_place_is_on_disk_before_its_build_mark_goes(tmp_path, monkeypatch):
    """The demos build at their final place and drop their mark last (``in_place``)."""
    calls = Syscalls(monkeypatch)
    out = tmp_path / "demo"
    with in_place(out, DEMO) as folder:
        (folder / "sub").mkdir()
        for name in ("demo.json", "sub/a.bin", "sub/b.bin"):
            (folder / name).write_bytes(os.urandom(4096))
    assert not (out / ".and-partial").exists()
    assert calls.unsynced_at_unlink.get(out) == []
    (mark_gone,) = [e for e in calls.events if e == ("unlink", out / ".and-partial")]
    assert calls.dir_synced_after(mark_gone, out)


def test_a_dataset_is_on_disk_before_it_is_renamed_into_place(recording, tmp_path, monkeypatch):
    work = ingest_small(recording, tmp_path)
    calls = Syscalls(monkeypatch)
    cfg = SegmentConfig(clip=ClipConfig(1, 1, 0.05, 0.05), allow_unblurred=True)
    out = tmp_path / "ds"
    build_dataset([work], out, cfg, progress=False)
    assert (out / "meta" / "info.json").is_file()
    assert calls.unsynced_at_rename.get(out) == []  # every shard and meta file flushed first
    assert len([p for p in out.rglob("*") if p.is_file()]) >= 5
    (renamed,) = [e for e in calls.events if e[0] == "rename" and e[2] == out]
    assert calls.dir_synced_after(renamed, out.parent)


def test_blurred_frames_are_on_disk_before_they_replace_the_frames(
    fixtures_dir, tmp_path, monkeypatch
):
    rec = tmp_path / "work" / "walk"
    (rec / "frames").mkdir(parents=True)
    face = cv2.imread(str(fixtures_dir / "faces" / "one_face.jpg"))
    for i in range(2):
        cv2.imwrite(str(rec / f"frames/{i:06d}.jpg"), face)
    _ingested_tables(rec, 2)
    calls = Syscalls(monkeypatch)
    result = CliRunner().invoke(blur, [str(tmp_path / "work"), "--quiet"])
    assert result.exit_code == 0, result.output
    frames = [rec / f"frames/{i:06d}.jpg" for i in range(2)]
    replaced = [e for e in calls.events if e[0] == "rename" and e[2] in frames]
    assert len(replaced) == 2  # a face in each: each frame was blurred and replaced
    assert all(calls.unsynced_at_rename[f] == [] for f in frames)
    last = max(replaced, key=calls.events.index)
    assert calls.dir_synced_after(last, rec / "frames")


def _ingested_tables(rec: Path, n: int) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    h, w = cv2.imread(str(rec / "frames/000000.jpg")).shape[:2]
    camera = {"width": w, "height": h, "fx": 300.0, "fy": 300.0, "cx": w / 2, "cy": h / 2}
    (rec / "camera.json").write_text(json.dumps(camera))
    table = {
        "frame_index": pa.array(range(n), pa.int64()),
        "t_ns": pa.array([i * 50_000_000 for i in range(n)], pa.int64()),
        "file": pa.array([f"frames/{i:06d}.jpg" for i in range(n)], pa.string()),
        "pose_valid": pa.array([True] * n, pa.bool_()),
    }
    pq.write_table(pa.table(table), rec / "frames.parquet")
    pq.write_table(pa.table({"x": pa.array([], pa.float32())}), rec / "points.parquet")
    (rec / "manifest.json").write_text(json.dumps({"name": rec.name, "complete": True}))


def test_a_write_back_error_at_the_flush_fails_the_build_and_leaves_nothing(
    recording, tmp_path, monkeypatch
):
    """EIO from fsync (a failing disk, or a full one that allocates late) is the build's
    one-line error, and no output is left that a later stage would take for complete."""
    work = ingest_small(recording, tmp_path)
    real = os.fsync

    def failing(fd):
        if os.fstat(fd).st_size > 10_000:  # a shard: the write-back of its bytes fails
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        real(fd)

    monkeypatch.setattr(os, "fsync", failing)
    cfg = SegmentConfig(clip=ClipConfig(1, 1, 0.05, 0.05), allow_unblurred=True)
    out = tmp_path / "ds"
    with pytest.raises(OutputError) as info:
        build_dataset([work], out, cfg, progress=False)
    assert "Input/output error" in str(info.value) and str(out) in str(info.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec", "work"]
