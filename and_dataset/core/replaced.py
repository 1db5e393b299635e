"""An old output set aside by ``--overwrite`` (``.<name>.replaced``) while the new one takes
its place: put back, or deleted, after a crash in between; never a folder of the user's.

A folder of ours is deleted with a mark in it that goes last (``remove_marked``), so one a
crash left half deleted is still known as ours by the next run, which finishes the job:
without it, a half-deleted old output (its own marker file gone first) would look like a
user's folder and block every later write."""

from __future__ import annotations

import contextlib
import os
import shutil
import stat
import sys
from collections.abc import Callable
from pathlib import Path

from and_dataset.core.errors import OutputError
from and_dataset.core.locks import hold
from and_dataset.core.safe_files import still_ours, sync_dir, sync_tree

PARTIAL_MARK = ".and-partial"  # inside a build folder while it is being built
DELETING_MARK = ".and-deleting"  # inside an old output of ours while it is being deleted


def remove_marked(folder: Path, mark: str = DELETING_MARK) -> OSError | None:
    """Delete ``folder`` (ours) with ``mark`` in it first and removed last: a crash part-way
    leaves the mark among what is left, so it is still recognised (``is_marked``). The mark
    is an empty file: it needs no space on a full disk. Returns the first error of a
    deletion that left something behind (the mark stays then), else None."""
    folder = Path(folder)
    if folder.is_symlink() or not folder.is_dir():
        return None
    keep = folder / mark
    with contextlib.suppress(OSError):
        keep.touch()
    errors: list[OSError] = []
    for child in folder.iterdir():
        if child.name == mark:
            continue
        try:
            if child.is_dir() and not child.is_symlink():
                _rmtree(child, errors)
            else:
                child.unlink()
        except OSError as exc:
            errors.append(exc)
    if errors:
        return errors[0]  # not all of it went: the mark stays, so it is never taken for whole
    with contextlib.suppress(OSError):
        keep.unlink()
    try:
        folder.rmdir()
    except OSError as exc:
        return exc
    return None


def _rmtree(folder: Path, errors: list[OSError]) -> None:
    if sys.version_info >= (3, 12):
        shutil.rmtree(folder, onexc=lambda _f, _p, exc: errors.append(exc))
    else:
        shutil.rmtree(folder, onerror=lambda _f, _p, info: errors.append(info[1]))


def remove_own(folder: Path, ino: int, mark: str = PARTIAL_MARK) -> None:
    """``remove_marked`` for a build this command made, only while ``folder`` is still
    that folder (inode ``ino``): a folder or link put at its name meanwhile is left alone."""
    if still_ours(folder, ino, stat.S_ISDIR):
        remove_marked(folder, mark)


def remove_aside(old: Path) -> None:
    """Delete an earlier output set aside once its replacement is in place; one that
    cannot be deleted whole is left, marked, with a warning line naming it."""
    failed = remove_marked(old)
    if failed is not None:
        why = failed.strerror or str(failed)
        sys.stderr.write(
            f"warning: {old}: the earlier output set aside could not be deleted ({why}); "
            "delete it yourself\n"
        )


def finish_build(folder: Path, ino: int) -> None:
    """Mark a build folder complete: still the folder (inode ``ino``) this command made,
    every file of it on disk, then its ``PARTIAL_MARK`` removed, and that removal on disk."""
    if not still_ours(folder, ino, stat.S_ISDIR):
        raise OutputError(
            "was replaced by a link or another folder while this command built it; not "
            "used: nothing else may write beside the output meanwhile",
            folder,
        )
    sync_tree(folder)
    (folder / PARTIAL_MARK).unlink()
    sync_dir(folder)


def is_marked(folder: Path, mark: str = DELETING_MARK) -> bool:
    """A real folder holding ``mark``, or an empty one: what ``remove_marked`` leaves when
    a crash stops it (an empty folder holds nothing to lose)."""
    folder = Path(folder)
    try:
        if folder.is_symlink() or not folder.is_dir():
            return False
        return (folder / mark).is_file() or not any(folder.iterdir())
    except OSError as exc:  # a name too long for the file system, a folder it cannot list
        raise OutputError(f"cannot look into it ({exc.strerror or exc})", folder) from exc


def aside_path(final: Path) -> Path:
    """Where ``--overwrite`` keeps the old output while the new one takes its place."""
    return final.parent / f".{final.name}.replaced"


BUILDING_IN_PLACE: set[Path] = set()  # ``in_place`` builds this process is making now


def clear_stopped_build(out: Path, only_own: Callable[[Path], bool]) -> None:
    """Delete an ``in_place`` build at ``out`` that a crash stopped: its mark still in it,
    nothing in it that ``only_own`` does not call the kind's own, no process building it
    (this one included: under its lock, its own build is not a stopped one)."""

    def stopped() -> bool:
        mark = out / PARTIAL_MARK
        return is_marked(out, PARTIAL_MARK) and mark.is_file() and not mark.is_symlink()

    if stopped() and Path(out).absolute() not in BUILDING_IN_PLACE and only_own(out):
        with hold(out):
            if stopped() and only_own(out):  # not finished by its holder meanwhile
                remove_marked(out, PARTIAL_MARK)


def restore_aside(final: Path, kind) -> None:  # kind: a core.atomic.OutputKind
    """Finish a replacement a crash interrupted: put the old output back if the new one
    never arrived, or delete it if the new one is complete (under ``final``'s lock: a
    replacement another process is making now is left to it)."""
    old = aside_path(final)
    if not old.exists() and not old.is_symlink():
        return
    if not old.is_dir() or old.is_symlink() or not (kind.owns(old) or is_marked(old)):
        raise OutputError(
            f"{old.name} beside it is not an earlier output this toolkit set aside; not "
            "removed: move it away or choose another output",
            final,
        )
    with hold(final):
        _finish_aside(final, old, kind)


def _finish_aside(final: Path, old: Path, kind) -> None:
    if not old.is_dir() or old.is_symlink():
        return  # the process that held the lock finished it
    if is_marked(old) or (final.exists() and kind.owns(final)):
        failed = remove_marked(old)  # a deletion under way: never put back half of it
        if failed is not None:
            raise OutputError(
                f"{old.name} beside it, an earlier output of this command, cannot be deleted "
                f"({failed.strerror or failed}); delete it yourself",
                final,
            )
    elif not final.exists():
        os.rename(old, final)
    else:
        raise OutputError(
            f"an interrupted replacement left the earlier output at {old.name} beside an "
            "incomplete new one; delete the one you do not want",
            final,
        )


def clear_partial(tmp: Path, final: Path, kind) -> None:  # kind: a core.atomic.OutputKind
    """Remove ``tmp`` if it is a build of ours a killed run left (marked, or complete, or
    empty: killed between its mkdir and its mark; ``rmdir`` removes no file); anything else
    at that name is refused and left alone."""
    if not tmp.exists() and not tmp.is_symlink():
        return
    ours = tmp.is_dir() and not tmp.is_symlink()
    if ours:
        with contextlib.suppress(OSError):  # not empty (or gone): the checks below decide
            os.rmdir(tmp)
            return
    if ours and not (tmp / PARTIAL_MARK).is_file() and not kind.owns(tmp):
        ours = False
    if not ours:
        raise OutputError(
            f"{tmp.name} beside it is not a build folder of this toolkit; not removed: "
            "delete it or choose another output",
            final,
        )
    remove_marked(tmp, PARTIAL_MARK)
