"""Files written whole, on disk, and never through a link.

Every file a command writes is first written to a temporary name beside it, created with
``O_CREAT | O_EXCL | O_NOFOLLOW`` (a new inode of our own, whatever was planted at that
name), then renamed onto its final name (a rename replaces a link there, never its
target). A regular file left at the temporary name by a killed run is removed first (its
output's lock is held, so no live writer owns it); a symlink, FIFO or anything else there
is refused by name and left alone.

A rename is atomic but not durable by itself: after a power cut, a file renamed into
place can come back empty if its bytes had not reached the disk yet. So a file's bytes
are flushed (``fsync``) before its rename, and the folder holding the new name after it;
a folder built whole is flushed file by file (``sync_tree``) before it is marked complete.
A write-back error (EIO, or ENOSPC on a file system that allocates late) surfaces there
as the writer's error instead of as a complete output with missing bytes.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from and_dataset.core.errors import OutputError

NEW_FILE = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC


def refuse_link(path: Path, what: str = "a file") -> OutputError:
    return OutputError(
        f"is a symlink or not a regular file where this command writes {what}; not "
        "followed: remove it",
        path,
    )


def create_exclusive(path: Path, what: str = "a temporary file") -> int:
    """A descriptor of a new, empty regular file at ``path`` made by this call."""
    path = Path(path)
    for _ in range(10):
        try:
            return os.open(path, NEW_FILE, 0o644)
        except FileExistsError:
            pass
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            continue
        if not stat.S_ISREG(st.st_mode):
            raise refuse_link(path, what)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)  # a killed run's temporary (removing a name, not its data)
    raise OutputError(f"cannot create {what} here: the name keeps reappearing", path)


def temp_name(final: Path) -> Path:
    final = Path(final)
    return final.with_name(f".{final.name}.tmp")


def _discard(tmp: Path, ino: int) -> None:
    """Remove ``tmp`` if it is still the file this process created (inode ``ino``)."""
    with contextlib.suppress(OSError):
        if os.lstat(tmp).st_ino == ino:
            os.unlink(tmp)


@contextlib.contextmanager
def temp_path(final: Path, what: str = "a temporary file") -> Iterator[Path]:
    """For writers that take a path: an empty file of our own beside ``final``; renamed
    onto ``final`` when the block ends, removed if it raises."""
    final = Path(final)
    tmp = temp_name(final)
    fd = create_exclusive(tmp, what)
    ino = os.fstat(fd).st_ino
    os.close(fd)
    try:
        yield tmp
        if not still_ours(tmp, ino, stat.S_ISREG):
            raise OutputError(
                "was replaced by a link or another file while this command wrote it; not "
                "used: nothing else may write beside the output meanwhile",
                tmp,
            )
        sync_file(tmp)
        os.replace(tmp, final)
        sync_dir(final.parent)
    except BaseException:
        _discard(tmp, ino)
        raise


def still_ours(path: Path, ino: int, is_kind) -> bool:
    """Whether ``path`` (not followed) is still the file or folder this command made,
    inode ``ino`` of the kind ``is_kind`` (``stat.S_ISREG``, ``stat.S_ISDIR``) tests."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return False
    return is_kind(st.st_mode) and st.st_ino == ino


def held_name(held, path: Path) -> Path:
    """A name for a library that opens files by name, for ``path`` already open as
    ``held``: on Linux the descriptor itself (``/proc/self/fd/N``), so a link planted at
    ``path`` meanwhile is never written through; elsewhere ``path`` (``temp_path`` then
    refuses a file swapped at that name when the block ends)."""
    proc = Path(f"/proc/self/fd/{held.fileno()}")
    return proc if proc.exists() else path


def open_temp(tmp: Path, mode: str = "wb", **kwargs):
    """The temporary file of ``temp_path`` opened again to write (truncated), never
    through a link planted at its name meanwhile (refused by name)."""
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise refuse_link(Path(tmp), "a temporary file") from None
        raise
    return os.fdopen(fd, mode, **kwargs)


@contextlib.contextmanager
def new_file(final: Path, what: str = "a temporary file") -> Iterator[BinaryIO]:
    """A binary file object on a temporary file of our own; it becomes ``final`` when the
    block ends, and is removed if the block raises."""
    final = Path(final)
    tmp = temp_name(final)
    fd = create_exclusive(tmp, what)
    ino = os.fstat(fd).st_ino
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, final)
        sync_dir(final.parent)
    except BaseException:
        _discard(tmp, ino)
        raise


def write_atomic(final: Path, data: bytes) -> None:
    """``final`` holds ``data`` whole, or keeps what it held (see ``new_file``)."""
    with new_file(final) as fh:
        fh.write(data)


def link_atomic(src: Path, final: Path) -> None:
    """``final`` becomes a second name of ``src`` (same bytes, no second write), or a copy
    where the file system has no hard links; a link or other file planted at the
    temporary name is refused as ``create_exclusive`` does."""
    tmp = temp_name(final)
    for _ in range(10):
        try:
            os.link(src, tmp, follow_symlinks=False)
            break
        except FileExistsError:
            fd = create_exclusive(tmp)  # refuses a link; removes a leftover of ours
            os.close(fd)
            os.unlink(tmp)
        except OSError:  # no hard links here
            with new_file(final) as fh, open(src, "rb") as data:
                shutil.copyfileobj(data, fh, 1 << 22)
            return
    else:
        raise OutputError("cannot create the link here: the name keeps reappearing", tmp)
    os.replace(tmp, final)
    sync_dir(final.parent)


def open_regular(path: Path, flags: int, what: str = "a file") -> int | None:
    """A descriptor of the regular file ``path`` opened with ``flags``, never through a
    link and never blocking on a FIFO; None when it is absent (and ``flags`` do not create
    it). A link, FIFO, folder or device there is refused by name."""
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC, 0o644)
    except FileNotFoundError:
        return None
    except OSError as exc:  # ENXIO: a FIFO nobody reads; EISDIR: a folder
        if exc.errno in (errno.ELOOP, errno.ENXIO, errno.EISDIR):
            raise refuse_link(Path(path), what) from None
        raise
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise refuse_link(Path(path), what)
    return fd


def open_append(path: Path, create: bool = False, what: str = "a file") -> BinaryIO:
    """``path`` (a regular file; made if absent, with ``create``) opened to append, never
    through a link (``open_regular``)."""
    flags = os.O_WRONLY | os.O_APPEND | (os.O_CREAT if create else 0)
    fd = open_regular(path, flags, what)
    if fd is None:
        raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), str(path))
    return os.fdopen(fd, "ab")


def sync_file(path: Path) -> None:
    """Flush the bytes of the regular file ``path`` (never through a link) to disk."""
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        if stat.S_ISREG(os.fstat(fd).st_mode):
            os.fsync(fd)
    finally:
        os.close(fd)


def sync_dir(folder: Path) -> None:
    """Flush ``folder``'s own entries (the names renamed into it or removed) to disk. A
    folder this process may write but not read (a drop folder, mode 1733) cannot be
    opened to flush: its entries are left to the file system's own schedule."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except PermissionError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def sync_tree(folder: Path) -> None:
    """Flush every regular file under ``folder``, and every folder in it, to disk (links
    are not followed: they hold no bytes of the output)."""
    for root, _dirs, files in os.walk(folder):
        for name in files:
            try:
                sync_file(Path(root, name))
            except OSError as exc:
                if exc.errno != errno.ELOOP:
                    raise
        sync_dir(Path(root))
