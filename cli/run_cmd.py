"""``and-build run``: every stage for a recordings manifest, resumable."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import click

from and_cli.common import (
    command_line,
    complete_recordings,
    entry_inputs,
    on_interrupt,
    overwrite_option,
    user_errors,
    writes,
)
from and_cli.ingest_cmd import (
    every_option,
    face_threshold_option,
    precision_option,
    run_ingest,
    zoom_check_option,
)
from and_cli.ingest_cmd import fused_blur as make_fused_blur
from and_cli.segment_cmd import _csv, print_info
from and_dataset.blur.task import BlurTask
from and_dataset.clips.segment import SplitConfig
from and_dataset.core.atomic import DATASET, INGESTED, check_container, check_output
from and_dataset.core.checks import check_locations, check_split
from and_dataset.core.errors import InputError
from and_dataset.core.executors import make_executor
from and_dataset.ingest.check import WARN, CheckConfig, check_entry
from and_dataset.ingest.frame_pipeline import (
    MIN_FRAMES_FOR_PROCESSES,
    MIN_FUSED_FRAMES_FOR_PROCESSES,
)
from and_dataset.ingest.frame_ranges import RANGE_FRAMES
from and_dataset.ingest.ingested import is_complete
from and_dataset.ingest.recording import IngestConfig
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.manifest import read_manifest


@click.command()
@click.option(
    "--manifest",
    required=True,
    type=click.Path(path_type=Path),
    help="Recordings manifest (.toml or .csv).",
)
@click.option(
    "--work",
    required=True,
    type=click.Path(path_type=Path),
    help="Folder for the ingested (and blurred) recordings.",
)
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Dataset folder.")
@every_option
@click.option(
    "--frame-workers",
    default=min(os.cpu_count() or 1, 4),
    type=click.IntRange(min=1),
    help="Frame worker processes of ingest (--executor local), one pool for the whole "
    "run that every recording's frame ranges go to (1: all in this process; the pool "
    f"starts once the run has {MIN_FRAMES_FOR_PROCESSES} frames, "
    f"{MIN_FUSED_FRAMES_FOR_PROCESSES} with fused blur).",
)
@click.option(
    "--blur-workers", default=1, type=click.IntRange(min=1), help="Detector processes in blur."
)
@click.option("--val-locations", default="", help="Comma-separated locations for val.")
@click.option("--test-locations", default="", help="Comma-separated held-out test locations.")
@overwrite_option(
    "Replace an existing dataset at OUT (recordings already ingested and blurred in WORK "
    "with the same parameters are kept)."
)
@click.option(
    "--fused-blur/--separate-blur",
    default=True,
    help="Blur faces inside ingest, before each frame is encoded (unblurred pixels never "
    "reach disk); --separate-blur ingests first and blurs the stored frames after.",
)
@face_threshold_option()
@zoom_check_option()
@precision_option()
@click.option(
    "--plates",
    is_flag=True,
    help="Blur licence plates too, with the faces (platedet model, licence AGPL-3.0; "
    "pip install 'and-toolkit[plates]').",
)
@click.option(
    "--check/--no-check",
    default=True,
    help="First check every recording (as `and-build check`) and leave out those that fail.",
)
@click.option(
    "--require-health",
    is_flag=True,
    help="Also leave out recordings that fail Meta's VRS health check (as `and-build "
    "check --require-health`). Default: off (its verdict is a warning).",
)
@click.option(
    "--executor",
    type=click.Choice(["local", "ray"]),
    default="local",
    help="Where the per-recording stages (ingest, blur) run: in this process, or as Ray "
    "tasks (pip install 'and-toolkit[ray]'): ingest one task per frame range (see "
    "--range-frames), blur one per recording; segment runs here either way.",
)
@click.option(
    "--range-frames",
    default=RANGE_FRAMES,
    show_default=True,
    type=click.IntRange(min=1),
    help="Each recording's kept frames are ingested in ranges of at most this many "
    "frames, each one task (a Ray task of one CPU, or one job of the local frame "
    "workers); all recordings' ranges are submitted at once.",
)
@click.option(
    "--ray-address",
    default=None,
    help="Ray cluster to join (e.g. ray://head:10001 or auto), waited for "
    "$AND_RAY_CONNECT_TIMEOUT_S seconds (default 60); default: start a local one.",
)
@click.option("--quiet", is_flag=True, help="No progress bars.")
@user_errors
@writes("work", "out")
@on_interrupt(
    lambda p, kept: (
        f"{complete_recordings(p['work'])} complete recording(s) in {p['work']} "
        f"are kept (ingested, blurred where that finished), {p['out']} is not written; go on "
        f"with the same command (it skips what is complete): {command_line()}"
    )
)
def run(
    manifest,
    work,
    out,
    every_s,
    frame_workers,
    blur_workers,
    val_locations,
    test_locations,
    overwrite,
    fused_blur,
    face_threshold,
    zoom_check,
    precision,
    plates,
    check,
    require_health,
    executor,
    ray_address,
    range_frames,
    quiet,
):
    """Ingest, blur (CenterFace; --plates: and platedet) and segment (default clips)
    every recording of MANIFEST.

    Each stage skips what is already complete, so a rerun picks up where one stopped.
    A recording that fails is listed and left out; the others go on to the dataset.
    """
    if plates:  # the plate model missing: say how to get it, before any work
        from and_dataset.blur.centerface import CenterFaceSpec
        from and_dataset.blur.engine import check_spec
        from and_dataset.blur.plates import FacesAndPlatesSpec

        check_spec(FacesAndPlatesSpec(CenterFaceSpec()))
    entries = read_manifest(manifest)
    inputs = [manifest, *entry_inputs(entries)]
    check_container(work, INGESTED, inputs, option="--work")
    check_output(out, DATASET, overwrite, inputs=[*inputs, work])
    split = SplitConfig(_csv(val_locations), _csv(test_locations))
    check_split(split)
    check_locations(split, [e.location for e in entries], manifest)
    runner = make_executor(executor, ray_address)  # Ray missing: fail before any work
    progress = not quiet
    seconds = {}
    t = time.perf_counter()
    check_cfg = CheckConfig(require_health=require_health, read_points=False)
    entries, failures = check_recordings(entries, check_cfg) if check else (entries, [])
    seconds["check"] = time.perf_counter() - t
    t = time.perf_counter()
    faces = (face_threshold, zoom_check, precision)
    fused = make_fused_blur(plates, *faces) if fused_blur else None
    with runner as ex:
        if ex.remote:  # Ray workers may not share this process's current folder
            work = work.absolute()
        cfg = IngestConfig(every_s=every_s)
        failures += run_ingest(
            entries, work, cfg, 1, False, progress, frame_workers, fused, ex, range_frames
        )
        seconds["ingest"] = time.perf_counter() - t
        failed = {name for name, _ in failures}
        ready = [
            work / e.name for e in entries if e.name not in failed and is_complete(work / e.name)
        ]
        if not ready:
            raise InputError("no recording of the manifest passed the checks and ingest", manifest)
        t = time.perf_counter()
        failures += blur_stage(ready, blur_workers, progress, ex, plates, *faces)
    ready = [rec for rec in ready if rec.name not in {name for name, _ in failures}]
    seconds["blur"] = time.perf_counter() - t
    t = time.perf_counter()
    cfg = SegmentConfig(split=split)
    left: list[tuple[str, str]] = []
    summary = build_dataset(ready, out, cfg, progress=progress, overwrite=overwrite, left_out=left)
    for _, why in left:
        click.echo(f"error: {why}; left out of the dataset", err=True)
    failures += left
    for why in summary.unreadable:
        click.echo(f"warning: {why}; its clips are dropped (frame_unreadable)", err=True)
    seconds["segment"] = time.perf_counter() - t
    click.echo("time per stage: " + ", ".join(f"{k} {v:.1f} s" for k, v in seconds.items()))
    print_info(summary.path)
    if failures:  # their errors were printed by ingest; name them once more, briefly
        names = ", ".join(name for name, _ in failures)
        click.echo(f"left out of the dataset ({len(failures)}, see above): {names}", err=True)
        sys.exit(1)


def blur_stage(
    ready: list[Path],
    workers: int,
    progress: bool,
    ex,
    plates: bool = False,
    face_threshold: float | None = None,
    zoom_check: bool = True,
    precision: str = "auto",
) -> list[tuple[str, str]]:
    """Blur what ingest left unblurred (``--separate-blur``, or recordings ingested
    before), each recording one task of ``ex``, CenterFace at ``face_threshold`` where
    given (its zoom check unless ``zoom_check`` is False; at ``precision``); the detector
    starts only when some frame needs it. Returns (name, error) of the recordings whose
    blur failed."""
    import json

    from and_dataset.blur.records import summary_path, unblurred_frames

    # a build killed after the last frame was blurred but before the summary was written
    # leaves every frame blurred and no summary: blur it again (it detects nothing, and
    # writes the summary)
    todo = [rec for rec in ready if unblurred_frames(rec) or not summary_path(rec).is_file()]
    for rec in ready:
        if rec not in todo:
            summary = json.loads(summary_path(rec).read_text())
            click.echo(
                f"blurred   {rec.name}: 0 frames checked, {summary['frames']} already "
                f"blurred, {summary['boxes']} boxes"
            )
    failures = []
    local = not ex.remote  # a Ray task: one detector process, no progress bar
    task = BlurTask(
        workers if local else 1, progress and local, plates, face_threshold, zoom_check, precision
    )
    for rec, o in zip(todo, ex.map(task, todo) if todo else [], strict=True):
        if o.error is not None:
            click.echo(f"error: {o.error}", err=True)
            failures.append((rec.name, o.error))
            continue
        r = o.value
        click.echo(
            f"blurred   {r.name}: {r.checked} frames checked, {r.skipped} already "
            f"blurred, {r.boxes} boxes"
        )
    return failures


def check_recordings(entries, cfg: CheckConfig | None = None) -> tuple[list, list[tuple[str, str]]]:
    """The entries that pass ``and-build check``, and (name, reason) of those that fail."""
    passed, failures = [], []
    for entry in entries:
        report = check_entry(entry, cfg)
        warns = [f"{f.check} ({f.detail})" for f in report.findings if f.result == WARN]
        if report.passed:
            passed.append(entry)
            note = f"; warnings: {'; '.join(warns)}" if warns else ""
            click.echo(f"checked   {entry.name}: pass{note}")
        else:
            reason = "; ".join(report.reasons)
            message = f"error: {entry.name}: fails the recording check, left out: {reason}"
            click.echo(message, err=True)
            failures.append((entry.name, reason))
    return passed, failures
