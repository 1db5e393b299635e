"""``and-build check``: recordings against the paper's profile and their MPS outputs."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from and_cli.common import FRACTION, check_vrs_mps_order, quiet_option, user_errors
from and_dataset.core.errors import printable
from and_dataset.ingest.check import PROFILES, CheckConfig, check_entry, format_report
from and_dataset.sources.manifest import RecordingEntry, read_manifest

D = CheckConfig()


def profile_words() -> str:
    """Each generation's stream profile in words, from ``PROFILES`` (the help's)."""

    def one(p) -> str:
        fps = "/".join(f"{f:g}" for f in p.rgb_fps)
        sizes = " or ".join(f"{w}x{h}" for w, h in p.rgb_sizes)
        return f"{p.generation}: RGB {fps} fps at {sizes}, SLAM x{len(p.slam)}, ET x{len(p.et)}"

    return "; ".join(one(p) for p in PROFILES.values()) + "; IMU"


def health_options(f):
    """``--health/--no-health``, ``--health-config``, ``--require-health`` (check and run)."""
    f = click.option(
        "--require-health",
        is_flag=True,
        help="A recording that fails Meta's VRS health check fails the check (run leaves "
        "it out). Default: off (its verdict is shown as a warning).",
    )(f)
    f = click.option(
        "--health-config",
        default="",
        show_default=False,
        help="Configuration of Meta's VRS health check (AriaGen1_Default, AriaGen1_Location, "
        "AriaGen2_Default, AriaGen2_Location, ...). Default: Aria<generation>_Default of "
        "each recording.",
    )(f)
    return click.option(
        "--health/--no-health",
        default=True,
        help="Run Meta's VRS health check (projectaria-vrs-health-check) on each VRS. Default: on.",
    )(f)


def entries_from(paths, manifest, folders) -> list[RecordingEntry]:
    """Manifest entries from ``VRS [MPS]`` arguments (a VRS followed by a folder is a
    pair; a VRS alone is checked without MPS), ``--folder`` recordings or a manifest."""
    if not paths and manifest is None and not folders:
        raise click.UsageError("give VRS [MPS] recordings, --folder DIR or --manifest FILE")
    entries = read_manifest(manifest) if manifest is not None else []
    paths = [Path(p) for p in paths]
    i = 0
    while i < len(paths):
        vrs = paths[i]
        # the next path is this VRS's MPS folder unless it is another VRS (a VRS alone);
        # after a folder it is taken as a pair, so that swapped arguments are named
        nxt = paths[i + 1] if i + 1 < len(paths) else None
        mps = nxt if nxt is not None and (vrs.is_dir() or nxt.suffix != ".vrs") else None
        check_vrs_mps_order(vrs, mps)
        entries.append(RecordingEntry(vrs.stem, "", None, vrs=vrs, mps=mps))
        i += 2 if mps is not None else 1
    entries += [RecordingEntry(f.name, "", None, folder=f) for f in folders]
    return entries


@click.command(
    help="Check recordings before a build: the VRS stream table against its device "
    f"generation's profile ({profile_words()}), Meta's VRS health check, every VRS record "
    "read once (a frame folder: every listed frame file), and where an MPS folder follows "
    "the VRS: summary.json, trajectory coverage of the RGB frames, valid poses, graph_uid "
    "changes, the point cloud and eye gaze read as ingest reads them. Prints a table per "
    "recording; exits 1 when any recording fails (warnings do not fail)."
)
@click.argument("paths", nargs=-1, type=click.Path(path_type=Path), metavar="[VRS [MPS]]...")
@click.option(
    "--manifest",
    type=click.Path(path_type=Path),
    help="Recordings manifest (default: none; the recordings given as arguments or --folder).",
)
@click.option(
    "--folder",
    "folders",
    multiple=True,
    type=click.Path(path_type=Path),
    help="A frame-folder recording (rgb/ + mps/); repeatable (default: none).",
)
@click.option(
    "--min-coverage",
    type=FRACTION,
    default=D.min_coverage,
    help="Fail below this share of RGB frames inside the trajectory's time span.",
)
@click.option(
    "--min-valid-poses",
    type=FRACTION,
    default=D.min_valid_poses,
    help="Fail below this share of RGB frames with a valid pose (ingest's gap rule).",
)
@health_options
@quiet_option()
@user_errors
def check(
    paths,
    manifest,
    folders,
    min_coverage,
    min_valid_poses,
    health,
    health_config,
    require_health,
    quiet,
):
    """Check recordings before a build (the help above: the profiles from PROFILES)."""
    cfg = CheckConfig(
        min_coverage=min_coverage,
        min_valid_poses=min_valid_poses,
        health=health,
        health_config=health_config,
        require_health=require_health,
    )
    cfg.check()
    reports = [check_entry(e, cfg) for e in entries_from(paths, manifest, folders)]
    for report in reports:
        click.echo(format_report(report, streams=True))
    failed = [r.name for r in reports if not r.passed]
    if len(reports) > 1:
        click.echo(
            f"summary: {len(reports) - len(failed)} of {len(reports)} recordings pass"
            + (f"; failed: {printable(', '.join(failed))}" if failed else "")
        )
    if failed:
        sys.exit(1)
