"""``and-build check``: recordings against the paper's profile and their MPS outputs."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from and_cli.common import check_vrs_mps_order, quiet_option, user_errors
from and_dataset.recording_check import CheckConfig, check_entry, format_report
from and_dataset.sources.manifest import RecordingEntry, read_manifest

D = CheckConfig()


def entries_from(paths, manifest, folders) -> list[RecordingEntry]:
    """Manifest entries from ``VRS MPS`` pairs, ``--folder`` recordings or a manifest."""
    if len(paths) % 2:
        raise click.UsageError("give recordings as VRS MPS pairs")
    if not paths and manifest is None and not folders:
        raise click.UsageError("give VRS MPS pairs, --folder DIR or --manifest FILE")
    entries = read_manifest(manifest) if manifest is not None else []
    for vrs, mps in zip(paths[::2], paths[1::2], strict=True):
        check_vrs_mps_order(vrs, mps)
        entries.append(RecordingEntry(Path(vrs).stem, "", None, vrs=Path(vrs), mps=Path(mps)))
    entries += [RecordingEntry(f.name, "", None, folder=f) for f in folders]
    return entries


@click.command()
@click.argument("paths", nargs=-1, type=click.Path(path_type=Path), metavar="[VRS MPS]...")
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
    default=D.min_coverage,
    help="Fail below this share of RGB frames inside the trajectory's time span.",
)
@click.option(
    "--min-valid-poses",
    default=D.min_valid_poses,
    help="Fail below this share of RGB frames with a valid pose (ingest's gap rule).",
)
@quiet_option()
@user_errors
def check(paths, manifest, folders, min_coverage, min_valid_poses, quiet):
    """Check recordings before a build: VRS streams against the paper's recording profile
    (RGB 20 fps, SLAM, eye tracking, IMU), MPS summary.json, trajectory coverage of the
    RGB frames, valid poses, graph_uid changes. Prints a table per recording; exits 1
    when any recording fails (warnings do not fail)."""
    cfg = CheckConfig(min_coverage=min_coverage, min_valid_poses=min_valid_poses)
    cfg.check()
    reports = [check_entry(e, cfg) for e in entries_from(paths, manifest, folders)]
    for report in reports:
        click.echo(format_report(report))
    failed = [r.name for r in reports if not r.passed]
    if len(reports) > 1:
        click.echo(
            f"summary: {len(reports) - len(failed)} of {len(reports)} recordings pass"
            + (f"; failed: {', '.join(failed)}" if failed else "")
        )
    if failed:
        sys.exit(1)
