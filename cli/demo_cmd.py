"""``and-build demo``: synthesise a recording and run every stage on it."""

from __future__ import annotations

from pathlib import Path

import click

from and_cli.common import (
    NON_NEGATIVE_INT,
    WORKERS,
    FiniteRange,
    overwrite_option,
    user_errors,
)
from and_cli.ingest_cmd import face_threshold_option, precision_option, zoom_check_option


@click.command()
@click.option(
    "--out",
    "-o",
    default=Path("demo-output"),
    type=click.Path(path_type=Path),
    help="Folder for everything the demo writes.",
)
@click.option(
    "--duration",
    default=60.0,
    type=FiniteRange(min=0, min_open=True, max=3600),
    help="Length of the synthetic walk, s.",
)
@click.option(
    "--seed", type=NON_NEGATIVE_INT, default=0, help="Seed of the synthetic scene and walk."
)
@click.option(
    "--workers",
    default=2,
    type=WORKERS,
    help="Processes for rendering and ingest (no more than there is work for).",
)
@face_threshold_option()
@zoom_check_option()
@precision_option()
@overwrite_option("Replace the output of an earlier demo at OUT.")
@click.option("--quiet", is_flag=True, help="No progress bars.")
@user_errors
def demo(out, duration, seed, workers, face_threshold, zoom_check, precision, overwrite, quiet):
    """Synthesise a walk (no device, no download), ingest, blur, segment; print a summary."""
    from and_cli.segment_cmd import print_info
    from and_dataset.run.demo import run_demo
    from and_dataset.run.face_recall import MIN_WIDTH_PX

    r = run_demo(
        out,
        duration,
        seed,
        workers,
        progress=not quiet,
        overwrite=overwrite,
        face_threshold=face_threshold,
        zoom_check=zoom_check,
        precision=precision,
    )
    click.echo("")
    click.echo(
        f"demo: {r.frames} frames ingested, {sum(r.clips.values())} clips, "
        f"{r.faces_blurred} face regions blurred"
    )
    click.echo(
        f"blur: {r.face_recall.line}; face score threshold {r.face_threshold:g} ({r.face_runtime})"
    )
    shown, missed = r.sheet_faces.visible, r.sheet_faces.visible - r.sheet_faces.found
    if not shown:
        click.echo(f"contact sheet: no face >= {MIN_WIDTH_PX} px on its frames")
    else:
        click.echo(
            f"contact sheet: {shown} faces >= {MIN_WIDTH_PX} px on its frames, "
            + ("every one blurred" if not missed else f"{missed} of them not blurred")
        )
    click.echo(
        "time per stage: "
        + ", ".join(f"{k} {v:.1f} s" for k, v in r.seconds.items())
        + f" (total {sum(r.seconds.values()):.1f} s)"
    )
    click.echo(f"output: {r.out}/ (recordings/, work/, dataset/)")
    for p in r.pictures:
        click.echo(f"picture: {p}")
    click.echo("")
    print_info(r.dataset)
