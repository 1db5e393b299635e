"""Capture what native libraries (projectaria-tools, VRS) print on file descriptors 1 and 2.

Their loggers write straight to the fds, bypassing Python. We keep that text out of the
user's terminal and put what matters (errors, truncation warnings) into our own messages.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


@dataclass
class Captured:
    text: str = ""

    def lines(self, *needles: str) -> list[str]:
        """Lines that contain any of ``needles`` (all lines when none are given)."""
        out = [ln.strip() for ln in self.text.splitlines() if ln.strip()]
        return [ln for ln in out if not needles or any(n in ln for n in needles)]


@contextlib.contextmanager
def capture_native_stderr() -> Iterator[Captured]:
    """Redirect fds 1 and 2 to a temporary file for the block; the text is in ``.text`` after."""
    captured = Captured()
    sys.stdout.flush()
    sys.stderr.flush()
    saved = (os.dup(1), os.dup(2))
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 1)
        os.dup2(tmp.fileno(), 2)
        try:
            yield captured
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            for fd, dup in zip((1, 2), saved, strict=True):
                os.dup2(dup, fd)
                os.close(dup)
            tmp.seek(0)
            captured.text = _ANSI.sub("", tmp.read().decode("utf-8", "replace"))
