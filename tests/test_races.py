"""Two writers, or a writer and a swap, at the same time: one output, one lock, whatever
the spelling of its path; a build or temporary file swapped for a link is never used; a
reader whose input was rebuilt meanwhile refuses; a replacement never takes a folder that
a live command writes in."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from and_dataset.core import replaced
from and_dataset.core.atomic import DATASET, building, check_output
from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.file_outputs import writing_file
from and_dataset.core.locks import hold, lock_path
from and_dataset.core.replaced import DELETING_MARK, aside_path, restore_aside
from and_dataset.core.safe_files import held_name, open_temp
from conftest import ingest_small

HOLD_IN_CHILD = """
import sys
from and_dataset.core.errors import OutputError
from and_dataset.core.locks import hold
try:
    with hold(sys.argv[1]):
        print("took it")
except OutputError as exc:
    print("refused:", exc)
"""


def test_two_spellings_of_one_output_through_a_link_share_one_lock(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "other" / "deep").mkdir(parents=True)
    (tmp_path / "real" / "sub").symlink_to("../other/deep")
    via_link = tmp_path / "real" / "sub" / ".." / "D"  # the kernel: other/D
    direct = tmp_path / "other" / "D"
    assert lock_path(via_link) == lock_path(direct) == tmp_path / "other" / ".D.lock"
    with hold(via_link):
        child = subprocess.run(
            [sys.executable, "-c", HOLD_IN_CHILD, str(direct)],
            capture_output=True,
            text=True,
            check=True,
        )
    assert child.stdout.startswith("refused:") and "is writing this --out now" in child.stdout


def test_a_second_thread_of_one_process_refuses_an_output_the_first_holds(tmp_path):
    out = tmp_path / "D"
    seen: list[BaseException | None] = []
    with hold(out):
        with hold(out):  # the same thread: re-entrant (run locks what its stages lock)
            pass

        def other():
            try:
                with hold(out):
                    seen.append(None)
            except OutputError as exc:
                seen.append(exc)

        t = threading.Thread(target=other)
        t.start()
        t.join()
    (exc,) = seen
    assert isinstance(exc, OutputError) and "another thread of this process" in str(exc)
    with hold(out):  # released by the first: free again
        pass


def test_a_build_folder_swapped_for_a_link_is_never_put_in_place(tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "mine.txt").write_text("keep")
    out = tmp_path / "ds"
    with pytest.raises(OutputError) as info:
        with building(out, DATASET) as tmp:
            (tmp / "meta").mkdir()
            os.rename(tmp, tmp_path / "moved")
            tmp.symlink_to(victim)
    assert "was replaced by a link or another folder" in str(info.value)
    assert not out.exists() and not out.is_symlink()  # nothing took the output's place
    assert (victim / "mine.txt").read_text() == "keep"  # and the link's target was not removed
    assert sorted(p.name for p in victim.iterdir()) == ["mine.txt"]


def test_a_temporary_file_swapped_for_a_link_is_not_written_through(tmp_path):
    canary = tmp_path / "canary.txt"
    canary.write_text("USER CANARY")
    out = tmp_path / "out.bin"
    with pytest.raises(OutputError) as info:
        with writing_file(out) as tmp, open_temp(tmp) as held:
            name = held_name(held, tmp)
            os.unlink(tmp)
            tmp.symlink_to(canary)  # planted while the writer works
            with open(name, "wb") as fh:  # a library that opens by name (the VRS writer)
                fh.write(b"VRS BYTES")
    assert canary.read_text() == "USER CANARY"
    assert not out.exists()
    assert "was replaced by a link or another file" in str(info.value)
    with pytest.raises(OutputError, match="is a symlink or not a regular file"):
        with writing_file(tmp_path / "two.bin") as tmp:
            os.unlink(tmp)
            tmp.symlink_to(canary)
            open_temp(tmp)  # reopening by name refuses the link
    assert canary.read_text() == "USER CANARY"


@pytest.fixture()
def dataset(synthetic_dataset, tmp_path) -> Path:
    ds = tmp_path / "ds"
    shutil.copytree(synthetic_dataset, ds)
    return ds


def test_a_dataset_is_not_replaced_while_a_cache_is_being_built_in_it(dataset):
    (dataset / "features").mkdir()
    lock = dataset / "features" / ".abc123.lock"
    with hold(dataset / "features" / "abc123", "--out"):  # what cache-features holds
        assert lock.is_file()
        with pytest.raises(OutputError) as info:
            check_output(dataset, DATASET, overwrite=True)
        assert "is writing inside it now (features/.abc123.lock)" in str(info.value)
    lock.write_text("")  # a lock a killed cache-features left: nobody holds it
    check_output(dataset, DATASET, overwrite=True)


def test_an_old_output_that_cannot_be_deleted_whole_keeps_its_mark_and_is_named(
    dataset, monkeypatch
):
    old = aside_path(dataset)
    os.rename(dataset, old)  # set aside by an --overwrite whose new output is in place
    shutil.copytree(old, dataset)
    real_unlink = os.unlink
    stuck = old / "meta" / "info.json"

    def unlink(path, *a, **k):
        if Path(path).name == stuck.name:  # rmtree unlinks by name in its folder (dir_fd)
            raise PermissionError(errno.EPERM, os.strerror(errno.EPERM), str(path))
        real_unlink(path, *a, **k)

    monkeypatch.setattr(os, "unlink", unlink)
    failed = replaced.remove_marked(old)
    assert isinstance(failed, PermissionError)
    assert (old / DELETING_MARK).is_file() and stuck.is_file()  # still known as ours, part-deleted
    monkeypatch.undo()
    shutil.rmtree(dataset)  # the user removes the new dataset
    monkeypatch.setattr(os, "unlink", unlink)  # and the old one still cannot be deleted
    with pytest.raises(OutputError) as info:
        restore_aside(dataset, DATASET)
    assert f"{old.name} beside it, an earlier output of this command, cannot be deleted" in str(
        info.value
    )
    assert not dataset.exists()  # the half-deleted folder was not put back as the dataset


def test_segment_refuses_a_recording_rebuilt_while_it_read_it(tmp_path, monkeypatch):
    from and_dataset.clips.segment import ClipConfig
    from and_dataset.shards import writer
    from and_dataset.shards.writer import SegmentConfig, build_dataset
    from and_dataset.synthetic import SynthOptions, synthesize

    rec = synthesize(
        tmp_path / "rec", SynthOptions(seed=4, duration_s=3.05, image_size=96), progress=False
    ).path
    work = ingest_small(rec, tmp_path)
    real = writer.read_depth_files

    def rebuilt_meanwhile(ing, used):  # an ingest --overwrite renames a new build into place
        os.rename(work, tmp_path / "old")
        shutil.copytree(tmp_path / "old", work)
        return real(ing, used)

    monkeypatch.setattr(writer, "read_depth_files", rebuilt_meanwhile)
    cfg = SegmentConfig(clip=ClipConfig(1, 1, 0.05, 0.05), allow_unblurred=True)
    with pytest.raises(InputError) as info:
        build_dataset([work], tmp_path / "ds", cfg, progress=False)
    assert "was replaced while segment read it" in str(info.value) and str(work) in str(info.value)
    assert not (tmp_path / "ds").exists() and not (tmp_path / ".ds.partial").exists()
    monkeypatch.setattr(writer, "read_depth_files", real)
    build_dataset([work], tmp_path / "ds", cfg, progress=False)  # unchanged: it builds
    assert (tmp_path / "ds" / "meta" / "info.json").is_file()


def test_segment_refuses_a_rebuild_whose_folder_has_the_old_inode(tmp_path, monkeypatch):
    """A file system may give a rebuilt folder the inode of the one it replaced: the new
    build's manifest (another inode) still tells them apart."""
    from and_dataset.clips.segment import ClipConfig
    from and_dataset.shards import writer
    from and_dataset.shards.writer import SegmentConfig, build_dataset
    from and_dataset.synthetic import SynthOptions, synthesize

    rec = synthesize(
        tmp_path / "rec", SynthOptions(seed=4, duration_s=3.05, image_size=96), progress=False
    ).path
    work = ingest_small(rec, tmp_path)
    real = writer.read_depth_files
    folder_inode = os.stat(work).st_ino

    def rebuilt_at_the_same_inode(ing, used):
        manifest = work / "manifest.json"
        shutil.copy2(manifest, tmp_path / "manifest.json")  # a new build's manifest
        os.replace(tmp_path / "manifest.json", manifest)
        assert os.stat(work).st_ino == folder_inode
        return real(ing, used)

    monkeypatch.setattr(writer, "read_depth_files", rebuilt_at_the_same_inode)
    cfg = SegmentConfig(clip=ClipConfig(1, 1, 0.05, 0.05), allow_unblurred=True)
    with pytest.raises(InputError, match="was replaced while segment read it"):
        build_dataset([work], tmp_path / "ds", cfg, progress=False)
    assert not (tmp_path / "ds").exists()


def test_a_folder_put_at_the_build_folders_name_is_not_deleted(tmp_path):
    out = tmp_path / "ds"
    with pytest.raises(OutputError, match="was replaced by a link or another folder"):
        with building(out, DATASET) as tmp:
            os.rename(tmp, tmp_path / "moved")
            tmp.mkdir()  # someone else's folder at that name now
            (tmp / "theirs.txt").write_text("keep")
    assert (tmp_path / f".{out.name}.partial" / "theirs.txt").read_text() == "keep"
    assert not out.exists()


def test_a_cache_started_while_the_new_dataset_is_flushed_stops_the_replacement(
    dataset, monkeypatch
):
    """The last check of the old output comes after the (long) flush of the new one, right
    before the rename: a cache-features that began meanwhile is not deleted with it."""
    from and_dataset.core import atomic

    real = atomic.finish_build
    held = []

    def flush_then_a_cache_starts(folder, ino):
        real(folder, ino)
        (dataset / "features").mkdir(exist_ok=True)
        lock = hold(dataset / "features" / "abc123")
        lock.__enter__()
        held.append(lock)

    monkeypatch.setattr(atomic, "finish_build", flush_then_a_cache_starts)
    try:
        with pytest.raises(OutputError, match="is writing inside it now"):
            with building(dataset, DATASET, overwrite=True) as tmp:
                (tmp / "meta").mkdir()
        assert (dataset / "meta" / "info.json").is_file()  # the old dataset, untouched
        assert not (dataset.parent / f".{dataset.name}.partial").exists()
    finally:
        for lock in held:
            lock.__exit__(None, None, None)


def test_a_folder_that_may_be_written_but_not_read_takes_outputs(dataset, monkeypatch, tmp_path):
    """A drop folder (mode 1733) cannot be opened to flush its entries: the output is
    still written (as root the mode itself does not stop a read, so the refusal is made)."""
    real = os.open
    drop = tmp_path / "drop"
    drop.mkdir()

    def no_read(path, flags, *a, **k):
        if Path(path) == drop and flags & os.O_DIRECTORY:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return real(path, flags, *a, **k)

    monkeypatch.setattr(os, "open", no_read)
    with building(drop / "ds", DATASET) as tmp:
        shutil.copytree(dataset, tmp, dirs_exist_ok=True)
    assert (drop / "ds" / "meta" / "info.json").is_file()


def test_a_folder_named_tilde_is_locked_where_it_is_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert lock_path("~/D") == tmp_path / "~" / ".D.lock"  # no expansion: the writes make none
