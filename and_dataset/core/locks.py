"""One writer per output: a lock beside each output or work folder a command writes.

``.<name>.lock`` beside the folder holds an exclusive ``flock`` for as long as the command
runs, and says who holds it (pid, host, command, start time). The kernel drops the lock
of a process that dies, so a lock file left by a killed command is stale by itself: the
next command takes it over. A second command on the same output refuses at once, naming
the holder. (Beside, not inside: outputs appear by renaming a finished build into place.)
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import socket
import stat
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from and_dataset.core.errors import OutputError


def lock_path(folder: Path | str) -> Path:
    """Where the lock of ``folder`` lives: ``.<name>.lock`` in its parent, the parent taken
    as the kernel finds it (links and ``..`` resolved, as the writes beside it resolve
    them), so every spelling of one output shares one lock."""
    folder = Path(folder)  # as the writes take it: a folder named "~" is one
    return Path(os.path.realpath(folder.parent)) / f".{folder.name}.lock"


HOLDER_WAIT_S = 0.5  # a holder writes who it is right after it takes the lock


def _holder(path: Path) -> str:
    """Who holds the lock at ``path``, read again for up to ``HOLDER_WAIT_S`` while the
    file is still empty or half written (the holder has the lock, not yet its line)."""
    deadline = time.monotonic() + HOLDER_WAIT_S
    while True:
        try:
            info = json.loads(path.read_text())
            return (
                f"{info['command']} (pid {info['pid']} on {info['host']}, since "
                f"{time.strftime('%H:%M:%S', time.localtime(info['started']))})"
            )
        except (OSError, ValueError, KeyError, TypeError):
            if time.monotonic() > deadline:
                return "another command (its lock file is being written)"
            time.sleep(0.01)


def _command() -> str:
    """The holder's command as its user typed it (``and-build segment``)."""
    import click

    ctx = click.get_current_context(silent=True)
    if ctx is not None:
        return ctx.command_path
    prog = sys.argv[0] if sys.argv else ""
    return "python" if prog in ("", "-c") else Path(prog).name


@contextlib.contextmanager
def hold(folder: Path | str, option: str = "--out") -> Iterator[Path]:
    """Hold the lock of ``folder`` while the block runs; ``OutputError`` naming the holder
    when another process holds it. Re-entrant within one thread (``run`` locks what its
    stages lock again); another thread refuses, as another process would. Missing folders
    above ``folder`` are made, and removed again on exit while they are empty (a start
    that wrote nothing leaves nothing)."""
    path = lock_path(folder)
    owner = _HELD.get(path)
    if owner == threading.get_ident():
        yield path
        return
    if owner is not None:
        raise OutputError(
            f"another thread of this process is writing this {option} now; one writer at a "
            f"time (its lock: {path})",
            folder,
        )
    made: list[Path] = []
    try:
        try:
            made = _make_parents(path.parent, folder, option)
            fd = _acquire(path, folder, option)
        except OSError as exc:
            # the lock beside the output cannot be made: neither could the output
            raise OutputError(f"output folder is not writable ({exc.strerror})", folder) from exc
    except BaseException:
        _remove_empty(made)
        raise
    _HELD[path] = threading.get_ident()
    try:
        yield path
    finally:
        del _HELD[path]
        with contextlib.suppress(OSError):
            path.unlink()  # before the unlock: a newcomer finds no file or its own
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
        _remove_empty(made)


def refuse_held_locks(locks: Iterable[Path], folder, option: str) -> None:
    """Refuse to replace ``folder`` while a command holds one of the ``locks`` inside it
    (a cache-features building in a dataset): its output would go with the old folder."""
    for path in locks:
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
        except OSError:
            continue  # gone meanwhile, or not a lock file: the kind's own check names it
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            raise OutputError(
                f"{_holder(path)} is writing inside it now ({path.relative_to(folder)}); "
                f"wait for it to finish or stop it before replacing this {option}",
                folder,
            ) from None
        finally:
            os.close(fd)


def _make_parents(parent: Path, folder, option: str) -> list[Path]:
    """Make ``parent`` and the folders above it that are missing; the ones made, outermost
    first. A file where a folder must be is refused by name."""
    missing = []
    while not os.path.lexists(parent) and parent != parent.parent:
        missing.append(parent)
        parent = parent.parent
    if parent.is_file():  # named as the user wrote the path
        shown = parent if Path(folder).expanduser().is_absolute() else os.path.relpath(parent)
        raise OutputError(f"is a file, not a folder; {option} {folder} cannot be made in it", shown)
    made = []
    try:
        for path in reversed(missing):
            try:
                path.mkdir()
            except FileExistsError:
                if not path.is_dir():
                    raise
                continue  # made by another process meanwhile: not ours to remove
            made.append(path)
    except BaseException:
        _remove_empty(made)
        raise
    return made


def _remove_empty(made: list[Path]) -> None:
    """Remove the folders ``_make_parents`` made, innermost first, while they are empty."""
    for path in reversed(made):
        try:
            path.rmdir()
        except OSError:
            return  # not empty (an output in it) or gone: the ones above stay too


_HELD: dict[Path, int] = {}  # the locks this process holds, by the thread holding each


def open_lock_file(path: Path, folder, option: str) -> int:
    """``path`` opened for writing without following a link: created with ``O_EXCL`` when
    absent, else the existing regular file (a lock a killed command left). A symlink, FIFO
    or anything else at that name is refused by name, its target untouched."""
    flags = os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK
    for _ in range(100):
        try:
            return os.open(path, flags | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            pass
        try:
            fd = os.open(path, flags)
        except FileNotFoundError:
            continue  # its holder removed it meanwhile: create it
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise OutputError(
                    f"is a symlink where the lock of this {option} belongs; not followed: "
                    "remove it",
                    path,
                ) from None
            if _special(path):  # a folder (EISDIR), a socket (ENXIO), ...
                raise _not_regular(path, option) from None
            raise
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise _not_regular(path, option)
        return fd
    raise OutputError(f"cannot create the lock of this {option}", path)


def _special(path: Path) -> bool:
    """Whether something other than a regular file is at ``path``."""
    try:
        return not stat.S_ISREG(os.lstat(path).st_mode)
    except OSError:
        return False


def _not_regular(path: Path, option: str) -> OutputError:
    return OutputError(
        f"is not a regular file where the lock of this {option} belongs; not opened: remove it",
        path,
    )


def _left_lock(fd: int) -> bool:
    """Whether the open file is a lock a command of this toolkit left (empty: killed before
    it wrote its line; or its holder line), with no other name (a hard link to a user's
    file is not a lock, whatever it holds)."""
    if os.fstat(fd).st_nlink != 1:
        return False
    data = os.pread(fd, 4097, 0)
    if not data.strip():
        return True
    try:
        info = json.loads(data)
    except ValueError:
        return False
    return isinstance(info, dict) and {"command", "pid", "host", "started"} <= set(info)


def _acquire(path: Path, folder, option: str) -> int:
    """The open, locked lock file (checked to still be the file at ``path``)."""
    while True:
        fd = open_lock_file(path, folder, option)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise OutputError(
                f"{_holder(path)} is writing this {option} now; wait for it to finish or "
                f"stop it (its lock: {path})",
                folder,
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.lstat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:  # not a file its holder unlinked while we opened it
            break
        os.close(fd)
    if not _left_lock(fd):  # checked under the flock: no holder is writing its line now
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
        raise OutputError(
            f"is a file of yours where the lock of this {option} belongs (not a lock this "
            "toolkit left); not changed: move it away",
            path,
        )
    info = {
        "command": _command(),
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": time.time(),
    }
    line = (json.dumps(info) + "\n").encode()
    try:
        os.ftruncate(fd, 0)
        while line:
            line = line[os.write(fd, line) :]
    except BaseException:  # a full disk: no empty lock file left behind
        with contextlib.suppress(OSError):
            path.unlink()  # under the flock, as on a normal exit
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
        raise
    return fd
