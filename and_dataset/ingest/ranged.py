"""Ingest many recordings as frame ranges on an executor (``and-build run --executor ray``).

Every recording is planned here (``ingest.plan_ingest``, cheap) and its ranges
(``frame_ranges``) submitted at once, before the next recording is planned; all ranges of
all recordings are submitted before any result is awaited, and each recording is finished
here as soon as its last range is done. A range that fails fails its recording only (its build
folder is removed once its other ranges have stopped writing into it); the others finish.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from and_dataset.core.errors import AndError
from and_dataset.ingest.frame_ranges import (
    RANGE_FRAMES,
    FrameRange,
    RangeDone,
    plan_ranges,
    run_range,
    stop_build,
)
from and_dataset.ingest.recording import (
    IngestConfig,
    IngestPlan,
    IngestResult,
    abort_build,
    finish_build,
    plan_ingest,
    start_build,
)

Result = tuple[str, IngestResult | None, str | None]  # (name, result, error), as run_ingest


@dataclass
class _Build:
    """A recording whose frames are being written: its plan, build folder and ranges."""

    plan: IngestPlan
    context: object  # atomic.building, entered
    tmp: Path
    ranges: int
    started: float = field(default_factory=time.perf_counter)
    done: list[RangeDone] = field(default_factory=list)
    error: str | None = None
    left: int = 0

    def __post_init__(self) -> None:
        self.left = self.ranges


def ingest_in_ranges(
    entries,
    out: Path,
    cfg: IngestConfig,
    executor,
    range_frames: int = RANGE_FRAMES,
    overwrite: bool = False,
    blur=None,
    progress: bool = False,
) -> list[Result]:
    """Ingest every entry (``sources.manifest.RecordingEntry``) into ``out``, frame ranges
    of at most ``range_frames`` kept frames as tasks of ``executor``; one result per entry,
    in order (an error string for the failed ones)."""
    results: dict[int, Result] = {}
    builds: dict[int, _Build] = {}
    tasks: list[FrameRange] = []  # in the order they were submitted
    bar = None  # made with the first planned frames: no bar is shown before an error

    def planned():
        """Each recording's ranges right after its plan: the first ones run while the next
        recordings are planned."""
        for k, entry in enumerate(entries):
            try:
                rec = entry.open(online_calibration=cfg.calibration == "online")
                plan = plan_ingest(rec, out, cfg, overwrite, blur)
                if isinstance(plan, IngestResult):
                    results[k] = (entry.name, plan, None)
                    continue
                context, tmp = start_build(plan)
            except AndError as exc:
                results[k] = (entry.name, None, str(exc))
                continue
            ranges = plan_ranges(plan, tmp, k, range_frames, executor.share, executor.remote)
            builds[k] = _Build(plan, context, tmp, len(ranges))
            nonlocal bar
            if bar is None:
                bar = tqdm(total=0, desc="ingest", unit="frame", disable=not progress)
            bar.total += len(plan.keep)
            bar.refresh()
            tasks.extend(ranges)
            yield from ranges

    try:
        for n, outcome in executor.as_completed(run_range, planned()):
            bar.update(len(tasks[n].indices))
            done = _range_done(builds, tasks[n], outcome)
            if done is not None:
                results[tasks[n].recording] = done
    except BaseException:  # an interrupt or a bug: the ranges still writing stop first
        _stop(builds, executor, sys.exc_info())
        raise
    finally:  # no build folder is left behind
        if bar is not None:
            bar.close()
        why = sys.exc_info()[1] or AndError("stopped")
        for b in builds.values():
            if b.context is not None:
                abort_build(b.context, why)
    return [results[k] for k in range(len(entries))]


def _stop(builds: dict[int, _Build], executor, exc_info) -> None:
    """Stop every range still writing into a build folder before the folders are removed:
    each folder is marked stopped (its ranges end before their next frame) and the executor
    closed (a local pool drops the ranges not started and waits for the running ones)."""
    for b in builds.values():
        if b.context is not None:
            stop_build(b.tmp)
    executor.__exit__(*exc_info)


def _range_done(builds: dict[int, _Build], r, outcome) -> Result | None:
    """Note one range's outcome; the recording's result once it was its last range."""
    b = builds[r.recording]
    b.left -= 1
    if outcome.error is not None and b.error is None:
        b.error = f"{r.label}: {outcome.error}"
        stop_build(b.tmp)  # its other ranges need not finish: the recording has failed
    elif outcome.error is None:
        b.done.append(outcome.value)
    if b.left > 0:
        return None
    name = b.plan.rec.name
    context, b.context = b.context, None
    if b.error is not None:
        abort_build(context, AndError(b.error))
        return name, None, b.error
    frames = [f for d in sorted(b.done, key=lambda d: d.first) for f in d.frames]
    seconds = time.perf_counter() - b.started
    try:
        return name, finish_build(context, b.plan, b.tmp, frames, seconds), None
    except AndError as exc:
        return name, None, str(exc)
