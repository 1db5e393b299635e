"""Ctrl-C as a clean stop: exit 130 and one line saying what is kept and how to go on.

Code that can keep something on an interrupt (``and-train fit``: a checkpoint) raises
``Interrupted`` with that line; it derives from ``KeyboardInterrupt`` so that every cleanup
path written for a plain interrupt (partial folders removed, old outputs restored) runs
unchanged. ``SigintFlag`` lets a loop finish its current step before it stops.
"""

from __future__ import annotations

import signal
import threading

EXIT_CODE = 130  # 128 + SIGINT, what a shell reports for a process stopped by Ctrl-C


class Interrupted(KeyboardInterrupt):
    """An interrupt after which ``kept`` says what stays (``"the checkpoint of step 40 ..."``)."""

    def __init__(self, kept: str):
        super().__init__(kept)
        self.kept = kept


class SigintFlag:
    """The first SIGINT sets ``set`` for a loop to check between steps; a second one
    raises ``KeyboardInterrupt`` at once. Outside the main thread it never sets."""

    def __init__(self) -> None:
        self.set = False
        self._previous = None

    @classmethod
    def install(cls) -> SigintFlag:
        flag = cls()
        if threading.current_thread() is threading.main_thread():
            flag._previous = signal.signal(signal.SIGINT, flag._handle)
        return flag

    def _handle(self, signum, frame) -> None:
        if self.set:
            raise KeyboardInterrupt
        self.set = True

    def restore(self) -> None:
        """Put back the handler that was there before ``install``."""
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


def ignore_sigint() -> None:
    """For worker processes: Ctrl-C reaches the whole process group, and the main process
    alone decides what to stop and clean up (no traceback per worker)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
