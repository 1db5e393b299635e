"""``and-build synth``: write a synthetic Aria recording (frames + MPS outputs + ground truth)."""

from __future__ import annotations

from pathlib import Path

import click

from and_cli.common import overwrite_option, user_errors
from and_dataset.atomic import SYNTHETIC, check_container
from and_dataset.synthetic import (
    PointOptions,
    SceneOptions,
    SynthOptions,
    WalkOptions,
    replace,
    synthesize,
)

D, S, W, P = SynthOptions(), SceneOptions(), WalkOptions(), PointOptions()


@click.command()
@click.option(
    "--out",
    "-o",
    required=True,
    type=click.Path(path_type=Path),
    help="Folder to write into; the recording goes to OUT/<name>/.",
)
@click.option("--name", help="Recording name (default: synth_seed<SEED>).")
@click.option("--seed", default=D.seed, help="Random seed: the same options give the same bytes.")
@click.option("--duration", default=D.duration_s, help="Recording length, s.")
@click.option(
    "--fps",
    default=D.fps,
    show_default=True,
    help="RGB stream rate, frames per second (Aria profiles record 10, 20 or 30).",
)
@click.option(
    "--camera",
    type=click.Choice(["gen1", "gen2"]),
    default=D.camera,
    show_default=True,
    help="Device whose factory RGB calibration frames are rendered through: gen1 "
    "(1408x1408 stream, sensor mounted sideways) or gen2 (2016x1512, sensor upright).",
)
@click.option(
    "--size",
    default=D.image_size,
    help="RGB frame width, px: the camera's factory calibration rescaled (gen1 square, "
    "gen2 4:3, a multiple of 4).",
)
@click.option(
    "--frame-stride",
    default=D.frame_stride,
    help="Render every N-th frame of the stream only (6 = the frames of dilation-6 clips "
    "at 20 fps).",
)
@click.option("--antialias", default=D.antialias, help="Sub-samples per pixel side (1-4).")
@click.option(
    "--format",
    "image_format",
    type=click.Choice(["jpg", "png"]),
    default=D.image_format,
    help="Frame files: JPEG quality 95, or PNG.",
)
@click.option("--length", default=S.length_m, help="Walkway length, m.")
@click.option("--walkway-width", default=S.walkway_width_m, help="Walkway width, m.")
@click.option("--block", default=S.block_m, help="Distance between cross streets, m.")
@click.option("--crowd", default=S.crowd_per_100m2, help="People per 100 m^2 of walkway.")
@click.option("--planters", default=S.planters_per_100m, help="Obstacles in the lanes per 100 m.")
@click.option(
    "--overhangs",
    default=S.overhangs_per_100m,
    help="Awnings hanging across the walkway per 100 m, undersides 1.9-2.1 m up (default: "
    "none; a tighter scene for Col_stt).",
)
@click.option(
    "--speed",
    default=None,
    type=float,
    help="Walker's preferred speed, m/s (default: drawn in 1.15-1.45 with the seed).",
)
@click.option(
    "--look/--no-look",
    default=W.look_before_crossing,
    help="Stop and look left and right before crossing a road.",
)
@click.option("--points-per-s", default=P.per_second, help="Semidense points per second.")
@click.option("--outlier-share", default=P.outlier_share, help="Share of injected outliers.")
@click.option(
    "--workers", default=1, type=click.IntRange(min=1), help="Processes rendering frames."
)
@overwrite_option("Rebuild OUT/<name> when it is a synthetic recording made with other options.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@user_errors
def synth(
    out,
    name,
    seed,
    duration,
    fps,
    camera,
    size,
    frame_stride,
    antialias,
    image_format,
    length,
    walkway_width,
    block,
    crowd,
    planters,
    overhangs,
    speed,
    look,
    points_per_s,
    outlier_share,
    workers,
    overwrite,
    quiet,
):
    """Synthesise an Aria-like recording: a street scene with people, a walker's 1 kHz head
    trajectory, fisheye RGB frames rendered through a factory calibration, MPS trajectory
    and semidense points, and exact per-frame ground truth. `and-build ingest --folder`
    reads the result like any recording."""
    check_container(out, SYNTHETIC)
    opts = replace(
        SynthOptions(),
        seed=seed,
        duration_s=duration,
        fps=fps,
        camera=camera,
        image_size=size,
        frame_stride=frame_stride,
        antialias=antialias,
        image_format=image_format,
        scene__length_m=length,
        scene__walkway_width_m=walkway_width,
        scene__block_m=block,
        scene__crowd_per_100m2=crowd,
        scene__planters_per_100m=planters,
        scene__overhangs_per_100m=overhangs,
        walker__speed_mps=speed,
        walker__look_before_crossing=look,
        points__per_second=points_per_s,
        points__outlier_share=outlier_share,
    )
    result = synthesize(
        Path(out), opts, name=name, workers=workers, progress=not quiet, overwrite=overwrite
    )
    if result.status == "skipped":
        click.echo(f"skipped {result.path} ({result.frames} frames, made earlier)")
    else:
        took = f"run time {result.seconds:.1f} s"
        click.echo(f"{result.status} {result.path} ({result.frames} frames, {took})")
