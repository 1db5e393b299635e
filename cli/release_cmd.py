"""``and-build import-release``: the released Aria Navigation Dataset to ingested recordings."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from and_cli.common import (
    JPEG_QUALITY,
    LOCATION,
    POSITIVE,
    overwrite_option,
    user_errors,
    writes,
)
from and_dataset.core.atomic import INGESTED, check_container
from and_dataset.core.checks import SPLITS
from and_dataset.core.errors import AndError, InputError, printable
from and_dataset.interop.release_import import ImportConfig

D = ImportConfig()


@click.command("import-release")
@click.argument("root", type=click.Path(path_type=Path))
@click.option(
    "--out",
    "-o",
    required=True,
    type=click.Path(path_type=Path),
    help="Work folder; each session goes to OUT/<session>/, as `ingest` writes one.",
)
@click.option(
    "--location",
    type=LOCATION,
    default=None,
    help="Location of every session (default: each session's name without its date "
    "suffix, Mainquad_jan10 -> Mainquad).",
)
@click.option(
    "--split",
    type=click.Choice(SPLITS),
    default=None,
    help="Split of every session (default: none; segment then chooses it from the location).",
)
@click.option(
    "--manifest",
    type=click.Path(path_type=Path),
    help="CSV (session,location[,split]) or TOML ([[session]] name, location, split): "
    "location and split per session; only the sessions it lists are imported (default: "
    "every session, located by --location or its name).",
)
@click.option(
    "--turn",
    type=click.Choice(["0", "90", "180", "270"]),
    default=None,
    help="Turn the frames clockwise by this many degrees on import (default: none, and "
    "frames whose image-down axis does not point down are refused).",
)
@click.option(
    "--jpeg-quality",
    type=JPEG_QUALITY,
    default=D.jpeg_quality,
    help="JPEG quality of stored frames.",
)
@click.option(
    "--max-pose-gap-ms",
    type=POSITIVE,
    default=D.max_pose_gap_ms,
    help="Larger gaps between trajectory samples mark a frame's pose invalid.",
)
@click.option(
    "--blur",
    is_flag=True,
    help="Also run our face detector (CenterFace, `and-build blur`'s defaults) over the "
    "frames, which the release's authors blurred already.",
)
@click.option(
    "--threads",
    default=min(4, os.cpu_count() or 1),
    type=click.IntRange(1),
    help="Frames decoded and encoded at a time (not with --blur); the output is the same "
    "bytes for any number. Default: the cores, up to 4.",
)
@overwrite_option()
@click.option("--quiet", is_flag=True, help="No progress bars.")
@user_errors
@writes("out")
def import_release(
    root,
    out,
    location,
    split,
    manifest,
    turn,
    jpeg_quality,
    max_pose_gap_ms,
    blur,
    threads,
    overwrite,
    quiet,
):
    """Import sessions of the released dataset (ROOT: aria_navigation_blurred/ or one
    session folder) as ingested recordings; `segment` then reads them (docs/release.md)."""
    from and_dataset.interop.release import (
        check_session_path,
        find_sessions,
        location_of,
        read_session,
    )
    from and_dataset.interop.release_import import import_session, read_session_manifest

    cfg = ImportConfig(
        jpeg_quality=jpeg_quality,
        max_pose_gap_ms=max_pose_gap_ms,
        turn=None if turn is None else int(turn),
    )
    cfg.check()
    if location == "":  # not a location, and not the name's either: say which is meant
        raise click.UsageError(
            "--location is empty; leave it out to take each session's location from its name"
        )
    if manifest is not None and (location is not None or split is not None):
        raise click.UsageError("give --manifest or --location/--split, not both")
    hidden: list[Path] = []
    sessions = find_sessions(root, hidden)
    for path in hidden:
        click.echo(
            printable(
                f"note: {path.name}: not imported: its folder name starts with '.' (a hidden "
                "folder); rename it to import it"
            )
        )
    check_container(out, INGESTED, [root])
    places = read_session_manifest(manifest) if manifest is not None else None
    if places is not None:
        unknown = sorted(set(places) - {s.name for s in sessions})
        if unknown:
            raise InputError(f"lists sessions not in {root}: {', '.join(unknown)}", manifest)
        sessions = [s for s in sessions if s.name in places]
    fused = None
    if blur:
        from and_cli.ingest_cmd import fused_blur

        fused = fused_blur()
    failures = []
    for path in sessions:
        where, what = places[path.name] if places else (location or location_of(path.name), split)
        name = printable(path.name)  # a name cannot forge lines of its own
        try:
            check_session_path(root, path)
            session = read_session(path, cfg.turn)
            for note in session.notes:
                click.echo(printable(f"note: {session.name}: {note}"))
            res = import_session(
                session, out, where, what, cfg, overwrite, fused, not quiet, threads
            )
        except AndError as exc:
            click.echo(f"error: {exc}", err=True)
            failures.append(name)
            continue
        except Exception as exc:  # a bug, or an input no check knows yet: the others go on
            why = printable(str(exc).splitlines()[0][:200] if str(exc) else "")
            click.echo(
                f"error: {printable(str(path))}: unexpected {type(exc).__name__} ({why}); "
                "the session is not imported (please report this with the session)",
                err=True,
            )
            failures.append(name)
            continue
        for note in res.notes:
            click.echo(printable(f"note: {session.name}: {note}"))
        if res.status == "skipped":
            click.echo(
                printable(
                    f"skipped   {res.name}: {res.frames} frames already imported -> {res.path}"
                )
            )
        else:
            click.echo(
                printable(
                    f"imported  {res.name} ({where}): {res.frames} frames, {res.pose_valid} "
                    f"posed, {res.depth} with depth, {res.seconds:.1f} s -> {res.path}"
                )
            )
    if len(sessions) > 1:
        failed = f"; failed: {', '.join(failures)}" if failures else ""
        click.echo(
            f"summary: {len(sessions) - len(failures)} of {len(sessions)} sessions imported "
            f"or complete{failed}"
        )
    if failures:
        sys.exit(1)
