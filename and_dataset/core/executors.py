"""Where the per-recording stages run: in this process (local) or as Ray tasks.

One interface: ``Executor.map(fn, items)`` returns one :class:`Outcome` per item, in the
items' order; ``as_completed`` yields them as they finish; ``share(obj)`` gives what items
may carry instead of a large object that many tasks use (``resolve`` in the task).
A project error (:class:`AndError`) raised by ``fn`` for one item becomes that item's
``Outcome.error``; the other items still run. Any other exception is a bug and is
raised, as it would be without an executor.
"""

from __future__ import annotations

import logging
import os
import re
import socket
import sys
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from and_dataset.core.errors import AndError, InputError

RAY_MISSING = "--executor ray needs Ray: pip install 'and-toolkit[ray]' (ray>=2.9)"
RAY_CONNECT_TIMEOUT_S = 60.0  # a cluster that does not answer fails after this long


@dataclass(frozen=True)
class Outcome:
    """What ``fn(item)`` returned, or the one-line message of the project error it raised."""

    value: Any = None
    error: str | None = None


def call(fn: Callable[[Any], Any], item: Any) -> Outcome:
    """``fn(item)`` with a project error turned into the item's outcome."""
    try:
        return Outcome(fn(item))
    except AndError as exc:
        return Outcome(error=str(exc))


class Executor(Protocol):
    name: str
    remote: bool  # tasks run in other processes: no progress bars, no nested process pools

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Outcome]: ...

    def as_completed(
        self, fn: Callable[[Any], Any], items: Iterable[Any]
    ) -> Iterator[tuple[int, Outcome]]: ...

    def share(self, obj: Any) -> Any: ...

    def __enter__(self) -> Executor: ...

    def __exit__(self, *exc) -> None: ...


def in_order(completed: Iterable[tuple[int, Outcome]], n: int) -> list[Outcome]:
    """The outcomes ``as_completed`` yields, put back in the items' order."""
    outcomes: list[Any] = [None] * n
    for k, outcome in completed:
        outcomes[k] = outcome
    return outcomes


class LocalExecutor:
    """Each item in turn, in this process (what ``and-build run`` always did)."""

    name = "local"
    remote = False

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Outcome]:
        return [call(fn, item) for item in items]

    def as_completed(self, fn: Callable[[Any], Any], items: Iterable[Any]):
        """``(position, outcome)`` of each item, in order (one at a time here; ``items``
        may be a generator, each item taken when the one before is done)."""
        for n, item in enumerate(items):
            yield n, call(fn, item)

    def share(self, obj: Any) -> Any:
        return obj

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc) -> None:
        close_resources()


class ProcessExecutor:
    """Items on ``workers`` spawned processes kept for the whole run (``and-build run
    --frame-workers N``): every recording's frame ranges share one pool, so process
    start-up (imports, detector compile: ~2.3 s) is paid once, not per recording.

    The pool starts once the items given reach ``start_at`` in ``weight`` (start-up
    only pays off above that much work); a run that ends below it runs its items here,
    one after the other, as ``LocalExecutor`` would.
    """

    name = "local"
    remote = False  # items run here until the pool starts: progress bars are fine

    def __init__(self, workers: int, start_at: float = 0, weight=lambda item: 1):
        self.workers, self.start_at, self.weight = workers, start_at, weight
        self._pool = None

    def __enter__(self) -> ProcessExecutor:
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=exc[0] is not None)
            self._pool = None
        close_resources()

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Outcome]:
        return in_order(self.as_completed(fn, items), len(items))

    def as_completed(self, fn: Callable[[Any], Any], items: Iterable[Any]):
        """``(position, outcome)`` as items finish; every item is submitted (``items`` may
        be a generator) before the first outcome is awaited."""
        import concurrent.futures as cf

        held, total, futures = [], 0.0, {}
        for item in items:
            held.append(item)
            if self._pool is None:
                total += self.weight(item)
                if total < self.start_at:
                    continue
                self._pool = self._start()
            for it in held:
                futures[self._pool.submit(call, fn, it)] = len(futures)
            held.clear()
        if self._pool is None:  # too little work for the pool: here, in order
            for n, item in enumerate(held):
                yield n, call(fn, item)
            return
        for future in cf.as_completed(futures):
            yield futures[future], future.result()

    def share(self, obj: Any) -> Any:
        return obj  # pickled with each range (the undistortion map is a few MB)

    def _start(self):
        threads = max(1, (os.cpu_count() or 1) // self.workers)
        return start_pool(self.workers, _init_pool_worker, (threads,))


def start_pool(workers: int, initializer: Callable[..., None], initargs: tuple = ()):
    """A ``ProcessPoolExecutor`` of ``workers`` spawned processes (a forked child would
    share this process's decoders), all started now inside ``sigint_held``: a Ctrl-C while
    they import leaves no traceback. ``initializer`` must call ``ignore_sigint`` first."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from and_dataset.core.interrupts import sigint_held

    with sigint_held():
        pool = ProcessPoolExecutor(
            workers, mp_context=mp.get_context("spawn"), initializer=initializer, initargs=initargs
        )
        for _ in range(workers):  # a task given to a pool with no idle process starts one
            pool.submit(int)
    return pool


POOL_THREADS = 0  # in a ProcessExecutor worker: the threads each task may use (0: any)


def _init_pool_worker(threads: int) -> None:
    from and_dataset.core.interrupts import ignore_sigint

    ignore_sigint()  # first (before the slow imports): the main process handles Ctrl-C
    import cv2

    global POOL_THREADS
    POOL_THREADS = threads
    cv2.setNumThreads(threads)


def import_ray():
    try:
        import ray
    except ImportError as exc:
        raise InputError(RAY_MISSING) from exc
    return ray


def connect_timeout_s() -> float:
    """Seconds ``--ray-address`` waits for the cluster (``$AND_RAY_CONNECT_TIMEOUT_S``,
    default 60)."""
    text = os.environ.get("AND_RAY_CONNECT_TIMEOUT_S", "")
    try:
        value = float(text) if text else RAY_CONNECT_TIMEOUT_S
    except ValueError:
        value = -1.0
    if not 0 < value < float("inf"):
        raise InputError(
            f"AND_RAY_CONNECT_TIMEOUT_S must be a positive number of seconds, got {text!r}"
        )
    return value


def _not_main_thread_warning(record: logging.LogRecord) -> bool:
    """False for Ray's warning that a connection made off the main thread sets no SIGTERM
    handler (this toolkit's own handles SIGTERM)."""
    return "SIGTERM handler is not set" not in record.getMessage()


_ADDRESS = re.compile(r"(?:ray://)?(\[[0-9a-fA-F:.]+\]|[^:/\[\]]+):(\d{1,5})")


def probe(address: str, seconds: float) -> None:
    """A ``host:port`` (or ``ray://host:port``) address that takes no TCP connection
    within ``seconds`` is refused in one line (``auto`` and other forms go to Ray as given)."""
    found = _ADDRESS.fullmatch(address.strip())
    if found is None:
        return
    host, port = found.group(1).strip("[]"), int(found.group(2))
    try:
        socket.create_connection((host, port), timeout=seconds).close()
    except TimeoutError as exc:
        why = f"no answer within {seconds:g} s ($AND_RAY_CONNECT_TIMEOUT_S)"
        raise InputError(f"cannot connect to Ray at {address}: {why}") from exc
    except OSError as exc:
        why = exc.strerror or str(exc) or type(exc).__name__
        raise InputError(f"cannot connect to Ray at {address}: {why}") from exc


def within(fn: Callable[[], Any], seconds: float, failed: str) -> Any:
    """``fn()`` run on a daemon thread; still running after ``seconds``, it is left
    behind and ``failed`` is raised (with the wait) as a one-line error."""
    box: dict = {}

    def run() -> None:
        try:
            box["value"] = fn()
        except BaseException as exc:  # handed to the caller
            box["error"] = exc

    thread = threading.Thread(target=run, name="and-ray-connect", daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        raise InputError(f"{failed}: no answer within {seconds:g} s ($AND_RAY_CONNECT_TIMEOUT_S)")
    if "error" in box:
        raise box["error"]
    return box.get("value")


class RayExecutor:
    """Each item as a Ray task of one CPU, on a cluster (``address``) or a local instance.

    A local instance this executor starts is shut down on exit; one already running in
    this process (``ray.init`` called before) is used and left running. A cluster that
    takes no connection within ``$AND_RAY_CONNECT_TIMEOUT_S`` (60 s) fails in one line.
    """

    name = "ray"
    remote = True

    def __init__(self, address: str | None = None, num_cpus: int | None = None):
        self.address = address
        self.num_cpus = num_cpus
        self._started = False
        self._ray = None

    def __enter__(self) -> RayExecutor:
        ray = self._ray = import_ray()
        if not ray.is_initialized():
            init = lambda: ray.init(  # noqa: E731
                # "local": a new instance, never a cluster a stale /tmp/ray file names
                address=self.address or "local",
                num_cpus=self.num_cpus if self.address is None else None,
                include_dashboard=False,
                configure_logging=False,
                log_to_driver=True,
            )
            try:
                if self.address is None:
                    init()
                else:  # Ray retries an unreachable cluster without end
                    wait = connect_timeout_s()
                    probe(self.address, wait)
                    log = logging.getLogger("ray._private.worker")
                    log.addFilter(_not_main_thread_warning)  # the connection's own thread
                    try:
                        within(init, wait, f"cannot connect to Ray at {self.address}")
                    finally:
                        log.removeFilter(_not_main_thread_warning)
            except ConnectionError as exc:
                where = self.address or "a local Ray instance"
                raise InputError(f"cannot connect to Ray at {where} ({exc})") from exc
            self._started = True
        return self

    def __exit__(self, *exc) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Outcome]:
        return in_order(self.as_completed(fn, items), len(items))

    def as_completed(self, fn: Callable[[Any], Any], items: Iterable[Any]):
        """``(position, outcome)`` of each item as its task finishes; every item is
        submitted (``items`` may be a generator) before the first outcome is awaited."""
        ray = self._ray
        if ray is None:
            raise RuntimeError("RayExecutor used outside its `with` block")
        task = ray.remote(num_cpus=1, max_retries=0)(call)
        submitted, refs = [], []
        for item in items:  # a generator's next item is made while this one runs
            submitted.append(item)
            refs.append(task.remote(fn, item))
        position = {ref: n for n, ref in enumerate(refs)}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            n = position[ready[0]]
            try:
                yield n, ray.get(ready[0])
            except ray.exceptions.RayTaskError as exc:  # a bug in fn: raised as locally
                raise exc.as_instanceof_cause() from None
            except ray.exceptions.RayError as exc:  # the worker died (killed, out of memory)
                lines = str(exc).strip().splitlines() or [type(exc).__name__]
                name = getattr(submitted[n], "name", submitted[n])
                yield n, Outcome(error=f"{name}: the Ray task failed: {lines[0]}")

    def share(self, obj: Any) -> Any:
        """A reference to ``obj`` in Ray's object store (put once, fetched once per worker)."""
        return self._ray.put(obj)


_CLOSERS: list[Callable[[], None]] = []  # what tasks started in this process, to stop


def on_close(fn: Callable[[], None]) -> None:
    """Have ``fn`` called when an executor of this process closes (a task's kept detector
    processes, for one: ``blur.task``)."""
    if fn not in _CLOSERS:
        _CLOSERS.append(fn)


def close_resources() -> None:
    """Stop what tasks run in this process started and kept (``on_close``)."""
    for fn in _CLOSERS:
        fn()


def make_executor(kind: str, ray_address: str | None = None) -> Executor:
    """``local`` or ``ray`` (``ray_address``: a cluster to join; none starts one here)."""
    if kind == "local":
        if ray_address is not None:
            raise InputError("--ray-address needs --executor ray")
        return LocalExecutor()
    if kind == "ray":
        import_ray()  # fail before any work, with the install line
        return RayExecutor(ray_address)
    raise InputError(f"unknown executor {kind!r} (local or ray)")


_SHARED: OrderedDict[str, Any] = OrderedDict()  # shared objects fetched in this worker
_SHARED_KEPT = 4  # the last few recordings' frame sources and undistortion maps


def resolve(obj: Any) -> Any:
    """``obj`` itself, or the object a Ray ``share`` reference stands for (fetched and
    unpickled once per worker process, then kept for the next tasks)."""
    ray = sys.modules.get("ray")
    if ray is None or not isinstance(obj, ray.ObjectRef):
        return obj
    key = obj.hex()
    if key not in _SHARED:
        _SHARED[key] = ray.get(obj)
        while len(_SHARED) > _SHARED_KEPT:
            _SHARED.popitem(last=False)
    _SHARED.move_to_end(key)
    return _SHARED[key]
