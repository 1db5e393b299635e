"""An old output set aside by ``--overwrite`` (``.<name>.replaced``) while the new one takes
its place: put back, or deleted, after a crash in between; never a folder of the user's."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from and_dataset.core.errors import OutputError
from and_dataset.core.locks import hold


def aside_path(final: Path) -> Path:
    """Where ``--overwrite`` keeps the old output while the new one takes its place."""
    return final.parent / f".{final.name}.replaced"


def restore_aside(final: Path, kind) -> None:  # kind: a core.atomic.OutputKind
    """Finish a replacement a crash interrupted: put the old output back if the new one
    never arrived, or delete it if the new one is complete (under ``final``'s lock: a
    replacement another process is making now is left to it)."""
    old = aside_path(final)
    if not old.exists() and not old.is_symlink():
        return
    if not old.is_dir() or old.is_symlink() or not kind.owns(old):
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
    if not final.exists():
        os.rename(old, final)
    elif kind.owns(final):
        shutil.rmtree(old, ignore_errors=True)
    else:
        raise OutputError(
            f"an interrupted replacement left the earlier output at {old.name} beside an "
            "incomplete new one; delete the one you do not want",
            final,
        )
