"""``and-build ingest``: one recording or a recordings manifest to ingested folders."""

from __future__ import annotations

import os
import sys
from functools import partial
from pathlib import Path

import click

from and_cli.common import (
    COUNT,
    FINITE,
    LOCATION,
    NON_NEGATIVE,
    POSITIVE,
    FiniteRange,
    check_vrs_mps_order,
    command_line,
    complete_recordings,
    entry_inputs,
    on_interrupt,
    user_errors,
    writes,
)
from and_dataset.blur.centerface import PRECISIONS, CenterFaceSpec, centerface_at
from and_dataset.clips.segment import ClipConfig
from and_dataset.core.atomic import INGESTED, check_container
from and_dataset.core.checks import SPLITS
from and_dataset.core.errors import AndError, InputError
from and_dataset.ingest.frame_pipeline import (
    MIN_FRAMES_FOR_PROCESSES,
    MIN_FUSED_FRAMES_FOR_PROCESSES,
)
from and_dataset.ingest.frame_ranges import RANGE_FRAMES
from and_dataset.ingest.pointcloud import PointFilterConfig
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.sources.manifest import RecordingEntry, read_manifest

D = IngestConfig()
P = PointFilterConfig()


def face_threshold_option(when: str = ""):
    """``--face-threshold`` of the commands that blur with CenterFace's defaults otherwise
    (``ingest --blur``, ``run``, ``demo``); None when not given."""
    return click.option(
        "--face-threshold",
        type=FiniteRange(0, 1, min_open=True),
        default=None,
        help=f"{when}CenterFace's face score threshold [default: "
        f"{CenterFaceSpec.score_threshold}]: lower finds more faces and blurs more that are "
        "not (docs/performance.md).",
    )


def precision_option(when: str = ""):
    """``--precision`` of the commands that blur with CenterFace's defaults otherwise."""
    return click.option(
        "--precision",
        type=click.Choice(list(PRECISIONS)),
        default="auto",
        help=f"{when}CenterFace's precision in OpenVINO: auto (bf16 where the CPU has bf16 "
        "units, else f32), f32 or bf16; f32 blurs the same on every CPU.",
    )


def zoom_check_option(when: str = ""):
    """``--zoom-check/--no-zoom-check`` of the commands that blur with CenterFace's
    defaults otherwise."""
    return click.option(
        "--zoom-check/--no-zoom-check",
        default=True,
        help=f"{when}CenterFace looks again at faces scored from 0.05 up to the threshold, "
        "enlarged (on by default; docs/blur.md).",
    )


# One --every for ``ingest`` and ``run``: by default keep only the frames of the default
# clip step (6th at 20 fps, 9th at 30 fps, 3rd at 10 fps).
EVERY_DEFAULT_S = ClipConfig().step_s
every_option = click.option(
    "--every",
    "every_s",
    default=EVERY_DEFAULT_S,
    type=FINITE,
    help="Keep only the frames of a clip step of this many seconds, chosen from each "
    "recording's measured frame rate; 0 keeps every frame. Segment with the same "
    f"--step. Default {EVERY_DEFAULT_S:g} s (the default clip step).",
)


@click.command()
@click.argument("vrs", required=False, type=click.Path(path_type=Path))
@click.argument("mps", required=False, type=click.Path(path_type=Path))
@click.option(
    "--manifest",
    type=click.Path(path_type=Path),
    multiple=True,  # so that a second one is refused, not silently taken instead
    help="Recordings manifest (.toml or .csv) instead of VRS MPS; once.",
)
@click.option(
    "--folder",
    type=click.Path(path_type=Path),
    multiple=True,  # so that a second one is refused, not silently taken instead
    help="A frame-folder recording (rgb/ + mps/, as `and-build synth` writes) instead of VRS "
    "MPS; one (several recordings: list them in --manifest).",
)
@click.option(
    "--out",
    "-o",
    required=True,
    type=click.Path(path_type=Path),
    help="Work folder; each recording goes to OUT/<name>/.",
)
@click.option(
    "--on-device",
    is_flag=True,
    help="Aria Gen2 VRS without MPS: poses from the glasses' own VIO and gaze from their "
    "eye tracking (open loop, no point cloud). Default: off (VRS MPS).",
)
@click.option("--name", help="Recording name (default: the VRS file or folder name).")
@click.option(
    "--location", type=LOCATION, default="", help="Location name (splits are by location)."
)
@click.option(
    "--split",
    type=click.Choice(SPLITS),
    default=None,
    help="Split to record for this recording (default: none; segment then chooses it "
    "from the location).",
)
@every_option
@click.option("--width", default=D.width, help="Stored (upright) frame width, px.")
@click.option("--height", type=COUNT, default=D.height, help="Stored (upright) frame height, px.")
@click.option(
    "--focal",
    type=FINITE,
    default=D.focal,
    help="Pinhole focal length, px (243: the released dataset's 512 px camera; 150: the "
    "wider view of earlier versions, partly outside the fisheye).",
)
@click.option("--jpeg-quality", default=D.jpeg_quality, help="JPEG quality of stored frames.")
@click.option(
    "--calibration",
    type=click.Choice(["factory", "online"]),
    default=D.calibration,
    help="Fisheye calibration: VRS factory, or MPS online (nearest the middle).",
)
@click.option(
    "--rounding",
    type=click.Choice(["floor", "nearest"]),
    default=D.rounding,
    help="floor matches projectaria-tools distort_by_calibration; nearest is faster.",
)
@click.option(
    "--decoder",
    type=click.Choice(["auto", "jpeg", "projectaria"]),
    default=D.decoder,
    help="auto: jpeg for JPEG streams (Aria Gen1), projectaria for video (Gen2 H.265), "
    "said in the log and camera.json; jpeg: the RGB payload read raw and decoded by "
    "libjpeg-turbo, DCT-scaled when the output allows (same pixels at scale 1; JPEG "
    "streams only); projectaria: projectaria-tools' decoder, full size (the bit-faithful "
    f"reference, and its video decoder). Default {D.decoder}.",
)
@click.option(
    "--decode-scale",
    type=click.Choice(["auto", "1", "2", "4", "8"]),
    default="auto",
    help="Decode at 1/N size (jpeg); auto: the largest N that keeps the decoded frame at "
    "least as dense as the output everywhere.",
)
@click.option(
    "--max-pose-gap-ms",
    type=FINITE,
    default=D.max_pose_gap_ms,
    help="Frames between trajectory samples further apart get pose_valid false.",
)
@click.option(
    "--min-quality",
    type=NON_NEGATIVE,
    default=D.min_quality,
    help="Frames where trajectory quality_score is below this get pose_valid false.",
)
@click.option(
    "--max-inv-dist-std", type=POSITIVE, default=P.max_inv_dist_std, help="Point filter threshold."
)
@click.option(
    "--max-dist-std", type=POSITIVE, default=P.max_dist_std, help="Point filter threshold, m."
)
@click.option(
    "--sor-neighbors",
    default=P.sor_neighbors,
    help="Statistical outlier removal neighbours (0: off).",
)
@click.option(
    "--sor-std-ratio",
    type=POSITIVE,
    default=P.sor_std_ratio,
    help="Statistical outlier removal ratio.",
)
@click.option(
    "--voxel", type=FINITE, default=P.voxel_m, help="Voxel down-sampling size, m (0: off)."
)
@click.option(
    "--workers",
    default=1,
    type=click.IntRange(min=1),
    help="Recordings ingested in parallel (manifest runs).",
)
@click.option(
    "--frame-workers",
    default=min(os.cpu_count() or 1, 4),
    type=click.IntRange(min=1),
    help="Frame worker processes, one pool for the whole run: every recording's frame "
    "ranges (--range-frames of `run`) go to it (1: all in this process; the pool starts "
    f"once the run has {MIN_FRAMES_FOR_PROCESSES} frames, {MIN_FUSED_FRAMES_FOR_PROCESSES} "
    "with --blur; only when --workers is 1).",
)
@click.option(
    "--blur",
    is_flag=True,
    help="Detect and blur faces (CenterFace, the defaults of `and-build blur`) in each frame "
    "before it is encoded, writing the blur log: unblurred pixels never reach disk.",
)
@face_threshold_option("With --blur: ")
@zoom_check_option("With --blur: ")
@precision_option("With --blur: ")
@click.option(
    "--plates",
    is_flag=True,
    help="With --blur: blur licence plates too (platedet model, licence AGPL-3.0; "
    "pip install 'and-toolkit[plates]').",
)
@click.option(
    "--overwrite",
    is_flag=True,
    help="Rebuild recordings already complete in OUT (the old one is deleted once the "
    "new one is in place).",
)
@click.option("--quiet", is_flag=True, help="No progress bars.")
@user_errors
@writes("out")
@on_interrupt(
    lambda p, kept: (
        f"{complete_recordings(p['out'])} complete recording(s) in {p['out']} are "
        "kept, an unfinished one is removed; go on with the same command (it skips complete "
        f"ones): {command_line()}"
    )
)
def ingest(
    vrs,
    mps,
    manifest,
    folder,
    out,
    on_device,
    name,
    location,
    split,
    every_s,
    width,
    height,
    focal,
    jpeg_quality,
    calibration,
    rounding,
    decoder,
    decode_scale,
    max_pose_gap_ms,
    min_quality,
    max_inv_dist_std,
    max_dist_std,
    sor_neighbors,
    sor_std_ratio,
    voxel,
    workers,
    frame_workers,
    blur,
    face_threshold,
    zoom_check,
    precision,
    plates,
    overwrite,
    quiet,
):
    """Decode, undistort (upright pinhole), pose and filter recordings into OUT.

    Give VRS and MPS (one recording), --folder (a frame-folder recording), or --manifest
    (many). A rerun skips complete recordings and redoes incomplete ones.
    """
    manifest, folder = _one_of(manifest, "--manifest"), _one_of(folder, "--folder")
    if plates and not blur:
        raise InputError("--plates needs --blur (plates are blurred with the faces)")
    if face_threshold is not None and not blur:
        raise InputError("--face-threshold needs --blur (ingest blurs only with --blur)")
    if not zoom_check and not blur:
        raise InputError("--no-zoom-check needs --blur (ingest blurs only with --blur)")
    if precision != "auto" and not blur:
        raise InputError("--precision needs --blur (ingest blurs only with --blur)")
    fused = fused_blur(plates, face_threshold, zoom_check, precision) if blur else None
    cfg = IngestConfig(
        width=width,
        height=height,
        focal=focal,
        every_s=every_s,
        jpeg_quality=jpeg_quality,
        calibration=calibration,
        rounding=rounding,
        decoder=decoder,
        decode_scale=0 if decode_scale == "auto" else int(decode_scale),
        max_pose_gap_ms=max_pose_gap_ms,
        min_quality=min_quality,
        points=PointFilterConfig(
            max_inv_dist_std, max_dist_std, sor_neighbors, sor_std_ratio, voxel
        ),
    )
    cfg.check()
    given = sum(x is not None for x in (manifest, folder, vrs))
    if on_device and (vrs is None or mps is not None or given != 1):
        raise click.UsageError("--on-device takes a VRS alone (no MPS, --folder or --manifest)")
    if given != 1 or (not on_device and (vrs is not None) != (mps is not None)):
        raise click.UsageError("give either VRS MPS, --folder DIR, or --manifest FILE")
    if manifest is not None:
        entries = read_manifest(manifest)
    elif folder is not None:
        entries = [RecordingEntry(name or folder.name, location, split, folder=folder)]
    else:
        check_vrs_mps_order(vrs, mps)
        entries = [
            RecordingEntry(name or vrs.stem, location, split, vrs=vrs, mps=mps, on_device=on_device)
        ]
    check_container(out, INGESTED, entry_inputs(entries))
    failures = run_ingest(entries, out, cfg, workers, overwrite, not quiet, frame_workers, fused)
    if failures:
        sys.exit(1)


def _one_of(values: tuple, option: str):
    """The one value of a repeatable ``option`` (None when not given); a second refused:
    ingest takes one recording, or one manifest of many."""
    if len(values) > 1:
        raise click.UsageError(
            f"{option} given {len(values)} times; ingest takes one recording (VRS MPS or "
            "--folder DIR) or one --manifest FILE: list several recordings in a manifest"
        )
    return values[0] if values else None


def fused_blur(
    plates: bool = False,
    face_threshold: float | None = None,
    zoom: bool = True,
    precision: str = "auto",
):
    """The ``FusedBlur`` of ``--blur``: CenterFace with ``and-build blur``'s defaults, its
    score threshold ``face_threshold`` where given, without the zoom check for ``zoom``
    False, at ``precision`` (and the plate detector's defaults, with ``plates``); the
    model and runtime are checked here."""
    from and_dataset.blur.engine import Engine
    from and_dataset.blur.fused import FusedBlur

    fused = FusedBlur(spec=centerface_at(face_threshold, zoom, precision))
    if plates:
        from and_dataset.blur.plates import FacesAndPlatesSpec

        fused = FusedBlur(spec=FacesAndPlatesSpec(fused.spec))
    Engine(fused.spec)._check_spec()  # a missing model or runtime fails here, once
    return fused


def _one(
    entry: RecordingEntry,
    out: Path,
    cfg: IngestConfig,
    overwrite: bool,
    progress: bool,
    frame_workers: int = 1,
    blur=None,
):
    try:
        rec = entry.open(online_calibration=cfg.calibration == "online")
        res = ingest_recording(
            rec,
            out,
            cfg,
            progress=progress,
            overwrite=overwrite,
            frame_workers=frame_workers,
            blur=blur,
        )
        return entry.name, res, None
    except AndError as exc:
        return entry.name, None, str(exc)


def run_ingest(
    entries,
    out,
    cfg,
    workers=1,
    overwrite=False,
    progress=True,
    frame_workers=1,
    blur=None,
    executor=None,
    range_frames: int = RANGE_FRAMES,
) -> list[tuple[str, str]]:
    """Ingest every entry; a failing recording is reported and the others carry on.

    With a remote ``executor`` (Ray) each range of ``range_frames`` kept frames of each
    recording is one of its tasks; with ``frame_workers`` >= 2 those ranges run on one pool
    of that many processes for the whole run (started once there is enough work for it);
    otherwise each recording is one task of ``executor`` (or of a pool of ``workers``)."""
    results = []
    if executor is not None and executor.remote:
        from and_dataset.ingest.ranged import ingest_in_ranges

        results = ingest_in_ranges(
            entries, out, cfg, executor, range_frames, overwrite, blur, progress
        )
    elif frame_workers > 1 and workers <= 1:  # one pool of frame workers for every recording
        from and_dataset.core.executors import ProcessExecutor
        from and_dataset.ingest.frame_pipeline import min_frames_for_processes
        from and_dataset.ingest.ranged import ingest_in_ranges

        start_at = min_frames_for_processes(blur is not None)
        pool = ProcessExecutor(frame_workers, start_at, weight=lambda r: len(r.indices))
        with pool:
            results = ingest_in_ranges(
                entries, out, cfg, pool, range_frames, overwrite, blur, progress
            )
    elif executor is not None:
        task = partial(_one, out=out, cfg=cfg, overwrite=overwrite, progress=progress, blur=blur)
        task = partial(task, frame_workers=frame_workers)
        outcomes = executor.map(task, entries)
        results = [
            o.value if o.error is None else (e.name, None, o.error)
            for e, o in zip(entries, outcomes, strict=True)
        ]
    elif workers > 1 and len(entries) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_one, e, out, cfg, overwrite, False, 1, blur) for e in entries]
            results = [f.result() for f in futures]
    else:
        results = [_one(e, out, cfg, overwrite, progress, frame_workers, blur) for e in entries]
    failures = [(name, err) for name, _, err in results if err is not None]
    for name, res, err in results:
        if err is not None:
            click.echo(f"error: {err}", err=True)
        elif res.status == "skipped":
            click.echo(f"skipped   {name}: {res.frames} frames already ingested -> {res.path}")
        else:
            note = f" ({res.note})" if res.note else ""
            click.echo(
                f"{res.status:9s} {name}: {res.frames} frames, {res.pose_valid} posed, "
                f"run time {res.seconds:.1f} s -> {res.path}{note}"
            )
    if len(entries) > 1:  # each failure was printed once above; the summary names them
        ok = len(entries) - len(failures)
        failed = f"; failed: {', '.join(n for n, _ in failures)}" if failures else ""
        click.echo(f"summary: {ok} of {len(entries)} recordings ingested or complete{failed}")
    return failures
