"""Ctrl-C, or SIGTERM, as a clean stop: one line saying what is kept and how to go on, and
exit status 128 + the signal (130 for Ctrl-C, 143 for SIGTERM: ``docker stop``, a batch
scheduler's pre-emption, ``kill PID``).

Code that can keep something on an interrupt (``and-train fit``: a checkpoint) raises
``Interrupted`` with that line; it derives from ``KeyboardInterrupt`` so that every cleanup
path written for a plain interrupt (partial folders removed, old outputs restored) runs
unchanged. ``sigterm_as_ctrl_c`` makes SIGTERM raise that same ``KeyboardInterrupt`` in a
command's process; ``SigintFlag`` lets a loop finish its current step before it stops.
Worker processes ignore Ctrl-C (the main process stops them) and end at once on SIGTERM
(``ignore_sigint``); they are started inside ``sigint_held`` so that a Ctrl-C while they
start (a spawned worker imports the main script, the whole CLI, before its initializer
runs) cannot interrupt them either.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_NAMES = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}
_received: list[int] = []  # the stop signals this command received, in order


class Interrupted(KeyboardInterrupt):
    """An interrupt after which ``kept`` says what stays (``"the checkpoint of step 40 ..."``)."""

    def __init__(self, kept: str):
        super().__init__(kept)
        self.kept = kept


def exit_code() -> int:
    """The exit status of a command stopped by an interrupt: 128 + its signal."""
    return 128 + (_received[-1] if _received else signal.SIGINT)


def stop_name() -> str:
    """``Ctrl-C`` or ``SIGTERM``: what stopped the command."""
    return _NAMES[_received[-1] if _received else signal.SIGINT]


def terminated() -> bool:
    """Whether a SIGTERM came while the command ran: sent to a whole process group (a
    batch scheduler's stop), it ends the worker processes at once too, and the error that
    follows in the main process is a consequence of the stop."""
    return signal.SIGTERM in _received


def _as_default(signum: int, frame) -> None:
    """What ``signum`` does in a process without our handlers (a forked worker inherits
    them): SIGINT raises ``KeyboardInterrupt``, SIGTERM ends the process at once."""
    if signum == signal.SIGINT:
        signal.default_int_handler(signum, frame)
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


@contextlib.contextmanager
def sigterm_as_ctrl_c() -> Iterator[None]:
    """While the block runs, SIGTERM to this process raises ``KeyboardInterrupt`` as Ctrl-C
    does (outside the main thread: nothing changes). ``exit_code`` then gives 143."""
    _received.clear()
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pid = os.getpid()

    def handle(signum, frame):
        if os.getpid() != pid:
            _as_default(signum, frame)
        _received.append(signum)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handle)
    try:
        yield
    finally:
        if previous is not None:  # None: a handler set outside Python, left as it is
            signal.signal(signal.SIGTERM, previous)


class SigintFlag:
    """The first SIGINT or SIGTERM sets ``set`` for a loop to check between steps; a second
    one raises ``KeyboardInterrupt`` at once. Outside the main thread it never sets."""

    def __init__(self) -> None:
        self.set = False
        self._previous: dict[int, object] = {}
        self._pid = os.getpid()

    @classmethod
    def install(cls) -> SigintFlag:
        flag = cls()
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                flag._previous[signum] = signal.signal(signum, flag._handle)
        return flag

    def _handle(self, signum, frame) -> None:
        if os.getpid() != self._pid:
            _as_default(signum, frame)
        _received.append(signum)
        if self.set:
            raise KeyboardInterrupt
        self.set = True

    def restore(self) -> None:
        """Put back the handlers that were there before ``install``."""
        for signum, previous in self._previous.items():
            if previous is not None:
                signal.signal(signum, previous)
        self._previous = {}


def ignore_sigint() -> None:
    """For worker processes: Ctrl-C reaches the whole process group, and the main process
    alone decides what to stop and clean up (no traceback per worker). SIGTERM keeps its
    default: a worker ends at once when its pool (or anyone) terminates it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # drops a Ctrl-C held since the start
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by sigint_held
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextlib.contextmanager
def sigint_held() -> Iterator[None]:
    """Start worker processes inside this block: SIGINT is blocked in this thread, so each
    process started here (and each thread: a pool's own) begins with it blocked, and a
    Ctrl-C while a worker imports, before its initializer calls ``ignore_sigint``, leaves
    it alone. This process still gets that Ctrl-C: through another of its threads, or when
    the block ends."""
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()  # starting it unblocks SIGINT: before the block
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
