"""Ctrl-C while a command line's modules import (about a second, before any command
runs): one line and exit status 130, as a command's own Ctrl-C, not a traceback of
whichever module was importing. Nothing has been read or written yet."""

from __future__ import annotations

import os
import signal
import threading
from contextlib import contextmanager

LINE = "interrupted: stopped (Ctrl-C) before the command began; nothing was written"


def _stop(signum, frame) -> None:
    os.write(2, (LINE + "\n").encode())
    os._exit(128 + signal.SIGINT)


@contextmanager
def quiet_start():
    """Ctrl-C ends the process with ``LINE`` while the block runs, unless SIGINT is not
    Python's default (ignored in a background job, or set by whoever imports us)."""
    mine = threading.current_thread() is threading.main_thread() and (
        signal.getsignal(signal.SIGINT) is signal.default_int_handler
    )
    if mine:
        signal.signal(signal.SIGINT, _stop)
    try:
        yield
    finally:
        if mine and signal.getsignal(signal.SIGINT) is _stop:
            signal.signal(signal.SIGINT, signal.default_int_handler)
