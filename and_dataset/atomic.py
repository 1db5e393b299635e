"""Outputs that appear whole or not at all: build beside the final place, then rename."""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from and_dataset.errors import OutputError


@contextlib.contextmanager
def building(final: Path) -> Iterator[Path]:
    """Yield an empty ``.<name>.partial`` folder beside ``final``; on success it replaces
    ``final``, on any error it is removed, so a later stage never sees a half-built one."""
    final = Path(final)
    tmp = final.parent / f".{final.name}.partial"
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
    except OSError as exc:
        raise OutputError(f"output folder is not writable ({exc.strerror})", final.parent) from exc
    try:
        yield tmp
        if final.exists():
            shutil.rmtree(final)
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
