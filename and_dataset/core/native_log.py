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
import threading
from collections.abc import Iterator
from dataclasses import dataclass

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


class _Files:
    """One capture at a time in a process (the fds are the process's: two threads at once
    would leave fd 2 on a temporary file for good); the outermost capture reuses one file
    (a capture per decoded depth PNG must be cheap), a nested one has its own."""

    def __init__(self):
        self.lock, self.spare, self.depth = threading.RLock(), None, 0


_FILES = _Files()
os.register_at_fork(after_in_child=lambda: globals().update(_FILES=_Files()))  # not shared


@dataclass
class Captured:
    text: str = ""

    def lines(self, *needles: str) -> list[str]:
        """Lines that contain any of ``needles`` (all lines when none are given)."""
        out = [ln.strip() for ln in self.text.splitlines() if ln.strip()]
        return [ln for ln in out if not needles or any(n in ln for n in needles)]


@contextlib.contextmanager
def capture_native_stderr() -> Iterator[Captured]:
    """Redirect fds 1 and 2 to a temporary file for the block; the text is in ``.text`` after
    (a nested block keeps its own text)."""
    files = _FILES
    with files.lock:
        if files.depth == 0 and files.spare is None:
            files.spare = tempfile.TemporaryFile(buffering=0)
        tmp = files.spare if files.depth == 0 else tempfile.TemporaryFile(buffering=0)
        files.depth += 1
        try:
            with _redirected(tmp) as captured:
                yield captured
        finally:
            files.depth -= 1
            if tmp is not files.spare:
                tmp.close()


@contextlib.contextmanager
def _redirected(tmp) -> Iterator[Captured]:
    captured = Captured()
    sys.stdout.flush()
    sys.stderr.flush()
    saved = (os.dup(1), os.dup(2))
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
        tmp.seek(0)
        tmp.truncate()
