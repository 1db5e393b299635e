"""``and-build synth``: write a synthetic Aria recording (frames + MPS outputs + ground truth)."""

from __future__ import annotations

from pathlib import Path

import click

from and_cli.common import (
    COUNT,
    FINITE,
    NON_NEGATIVE,
    NON_NEGATIVE_INT,
    POSITIVE,
    WORKERS,
    FiniteRange,
    overwrite_option,
    user_errors,
    writes,
)
from and_dataset.core.atomic import SYNTHETIC, check_container
from and_dataset.core.errors import printable
from and_dataset.synthetic import (
    PointOptions,
    SceneOptions,
    SynthOptions,
    WalkOptions,
    replace,
    synthesize,
)
from and_dataset.synthetic.presets import PRESETS, with_preset
from and_dataset.synthetic.scene import LAYOUTS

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
@click.option(
    "--seed",
    type=NON_NEGATIVE_INT,
    default=D.seed,
    help="Random seed: the same options give the same bytes.",
)
@click.option("--duration", type=FINITE, default=D.duration_s, help="Recording length, s.")
@click.option(
    "--fps",
    type=POSITIVE,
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
    type=COUNT,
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
@click.option(
    "--preset",
    type=click.Choice(sorted(PRESETS)),
    default=None,
    help="Named street (default: none): sight = people on and across the walker's path that "
    "it must react to, planters and awnings (docs/results.md); sight-junctions = the same "
    "on the junctions layout; human = the walker calibrated against people; "
    "human-junctions, human-corners = it on those layouts. Options given explicitly "
    "override the preset's values.",
)
@click.option(
    "--layout",
    type=click.Choice(LAYOUTS),
    default=S.layout,
    help="straight: one walkway with road crossings and U-turns at the end walls; "
    "junctions: side streets the walker turns into, other facades and obstacles (a street "
    "family for testing on streets unlike the training ones); corners: the same side "
    "streets and turns with the straight family's look (a family for training).",
)
@click.option("--length", type=POSITIVE, default=S.length_m, help="Walkway length, m.")
@click.option("--walkway-width", type=POSITIVE, default=S.walkway_width_m, help="Walkway width, m.")
@click.option(
    "--block", type=POSITIVE, default=S.block_m, help="Distance between cross streets, m."
)
@click.option(
    "--crowd", type=NON_NEGATIVE, default=S.crowd_per_100m2, help="People per 100 m^2 of walkway."
)
@click.option(
    "--planters",
    type=NON_NEGATIVE,
    default=S.planters_per_100m,
    help="Obstacles in the lanes per 100 m.",
)
@click.option(
    "--overhangs",
    type=NON_NEGATIVE,
    default=S.overhangs_per_100m,
    help="Awnings hanging across the walkway per 100 m, undersides 1.9-2.1 m up (default: "
    "none; a tighter scene for Col_stt).",
)
@click.option(
    "--lane-walkers",
    type=NON_NEGATIVE,
    default=S.lane_walkers_per_100m,
    help="People walking the walker's own lanes end to end, per 100 m (default: none).",
)
@click.option(
    "--timed-crossers",
    type=NON_NEGATIVE,
    default=S.timed_crossers,
    help="Share (0-1) of the walker's passes (one per 8 m) met by a crosser 2.5-4 m ahead "
    "(default: none).",
)
@click.option(
    "--give-way",
    type=NON_NEGATIVE,
    default=S.give_way_m,
    help="People step aside for the walker when it comes towards them, keeping this gap "
    "(m) between the bodies (default: none: they walk their paths whatever it does).",
)
@click.option(
    "--personal-space",
    type=NON_NEGATIVE,
    default=W.personal_space_m,
    help="Gap the walker keeps between its body and a person's before it reacts, m.",
)
@click.option(
    "--pass-gap",
    default=None,
    type=NON_NEGATIVE,
    help="Gap between the bodies when the walker passes or stops for a person, m "
    "(default: personal space + 0.1).",
)
@click.option(
    "--lookahead",
    type=POSITIVE,
    default=W.lookahead_s,
    help="How far ahead the walker predicts people's paths, s.",
)
@click.option(
    "--eye-height",
    default=None,
    type=POSITIVE,
    help="Walker's eye height, m (default: drawn in 1.55-1.75 with the seed).",
)
@click.option(
    "--speed",
    default=None,
    type=POSITIVE,
    help="Walker's preferred speed, m/s (default: drawn in 1.15-1.45 with the seed).",
)
@click.option(
    "--look/--no-look",
    default=W.look_before_crossing,
    help="Stop and look left and right before crossing a road.",
)
@click.option(
    "--points-per-s",
    type=NON_NEGATIVE,
    default=P.per_second,
    help="Semidense points per second: drawn at pixels of static surface within 15 m, one a "
    "pixel at most (so at most width x height x fps / frame-stride; a frame showing fewer "
    "such pixels than its share draws fewer, and the output line says how many did).",
)
@click.option(
    "--outlier-share",
    type=FiniteRange(0, 1, max_open=True),
    default=P.outlier_share,
    help="Share of injected outliers.",
)
@click.option(
    "--workers",
    default=1,
    type=WORKERS,
    help="Processes rendering frames (no more start than there are chunks of 8 frames).",
)
@overwrite_option("Rebuild OUT/<name> when it is a synthetic recording made with other options.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@user_errors
@writes("out")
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
    layout,
    length,
    walkway_width,
    block,
    crowd,
    planters,
    overhangs,
    preset,
    lane_walkers,
    timed_crossers,
    give_way,
    personal_space,
    pass_gap,
    lookahead,
    eye_height,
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
    fields = {  # CLI parameter -> (option path, value)
        "layout": ("scene__layout", layout),
        "length": ("scene__length_m", length),
        "walkway_width": ("scene__walkway_width_m", walkway_width),
        "block": ("scene__block_m", block),
        "crowd": ("scene__crowd_per_100m2", crowd),
        "planters": ("scene__planters_per_100m", planters),
        "overhangs": ("scene__overhangs_per_100m", overhangs),
        "lane_walkers": ("scene__lane_walkers_per_100m", lane_walkers),
        "timed_crossers": ("scene__timed_crossers", timed_crossers),
        "give_way": ("scene__give_way_m", give_way),
        "personal_space": ("walker__personal_space_m", personal_space),
        "pass_gap": ("walker__pass_gap_m", pass_gap),
        "lookahead": ("walker__lookahead_s", lookahead),
        "eye_height": ("walker__eye_height_m", eye_height),
        "speed": ("walker__speed_mps", speed),
        "look": ("walker__look_before_crossing", look),
        "points_per_s": ("points__per_second", points_per_s),
        "outlier_share": ("points__outlier_share", outlier_share),
    }
    ctx = click.get_current_context()
    given = {  # a preset's value stands unless the option was given on the command line
        key: value
        for param, (key, value) in fields.items()
        if preset is None
        or key not in PRESETS[preset]
        or ctx.get_parameter_source(param) == click.core.ParameterSource.COMMANDLINE
    }
    opts = replace(
        with_preset(SynthOptions(), preset),
        seed=seed,
        duration_s=duration,
        fps=fps,
        camera=camera,
        image_size=size,
        frame_stride=frame_stride,
        antialias=antialias,
        image_format=image_format,
        **given,
    )
    result = synthesize(
        Path(out), opts, name=name, workers=workers, progress=not quiet, overwrite=overwrite
    )
    path = printable(str(result.path))  # a name cannot start a line of its own
    if result.status == "skipped":
        click.echo(f"skipped {path} ({result.frames} frames, made earlier)")
    else:
        took = f"run time {result.seconds:.1f} s"
        click.echo(f"{result.status} {path} ({result.frames} frames, {took})")
    if result.short_of_points:
        click.echo(
            f"note: {result.short_of_points} of {result.frames} frames show fewer pixels of "
            "static surface within 15 m than the points asked of them (--points-per-s): "
            "each holds a point at every such pixel, fewer than asked"
        )
