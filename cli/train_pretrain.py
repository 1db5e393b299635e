"""``and-train pretrain-backbone``: the synthetic-pretrained backbone's weights file."""

from __future__ import annotations

import json
from pathlib import Path

import click

from and_cli.common import BATCH, POSITIVE, FiniteRange, user_errors
from and_dataset.lookout.train.pipeline import SynthDatasetConfig

_BENCH = SynthDatasetConfig(locations=())
# The options' ranges (pretrain_backbone.MAXIMA, synthetic_backbone.ARCH_MAXIMA): far
# beyond the defaults, within a machine's memory.
FRAMES = click.IntRange(1, 2**20)
SEED = click.IntRange(0, 2**32 - 1)


@click.command("pretrain-backbone")
@click.option(
    "--out",
    "-o",
    type=click.Path(path_type=Path),
    required=True,
    help="The weights file to write (e.g. backbone.pt).",
)
@click.option(
    "--frames", type=FRAMES, default=512, show_default=True, help="Training frames to render."
)
@click.option(
    "--val-frames",
    type=FRAMES,
    default=128,
    show_default=True,
    help="Held-out frames (other streets).",
)
@click.option(
    "--frames-per-street",
    type=click.IntRange(1, 10**4),
    default=32,
    show_default=True,
    help="Frames from each street, 0.4 s apart.",
)
@click.option(
    "--steps",
    type=click.IntRange(1, 10**8),
    default=1500,
    show_default=True,
    help="Optimiser steps.",
)
@click.option("--batch", type=BATCH, default=16, show_default=True, help="Frames per step.")
@click.option(
    "--lr",
    type=FiniteRange(0, 10, min_open=True),
    default=2e-3,
    show_default=True,
    help="Peak learning rate (5 % warm-up, then cosine).",
)
@click.option(
    "--seed",
    type=SEED,
    default=0,
    show_default=True,
    help="Streets, initial weights, batches.",
)
@click.option(
    "--image-size",
    type=click.IntRange(1, 4096),
    default=64,
    show_default=True,
    help="Frame side S (px); must equal the model's model.image_size.",
)
@click.option(
    "--feature-size",
    type=click.IntRange(1, 1024),
    default=16,
    show_default=True,
    help="Feature grid side g (S / g must be even).",
)
@click.option(
    "--dim", type=click.IntRange(1, 4096), default=32, show_default=True, help="Feature channels."
)
@click.option(
    "--focal",
    type=POSITIVE,
    help="Pinhole focal (px at --image-size) of the rendered frames; match the dataset's "
    f"camera, within image size/1000..image size*1000 [default: the synthetic benchmark's, "
    f"{_BENCH.focal_px * 64 / _BENCH.frame_px:g} px at 64].",
)
@click.option(
    "--layouts",
    default="straight",
    show_default=True,
    help="Street layouts to render, comma-separated, street by street in turn (straight, "
    "junctions, corners: synthetic.scene.LAYOUTS): the variety of places the backbone sees, "
    "as DINOv2 saw many.",
)
@click.option(
    "--threads",
    type=click.IntRange(1, 1024),
    default=1,
    show_default=True,
    help="torch CPU threads (at most 1024).",
)
@click.option("--overwrite", is_flag=True, help="Replace an earlier weights file of this command.")
@click.option("--quiet", is_flag=True, help="No progress bars.")
@user_errors
def pretrain_backbone(
    out,
    frames,
    val_frames,
    frames_per_street,
    steps,
    batch,
    lr,
    seed,
    image_size,
    feature_size,
    dim,
    focal,
    layouts,
    threads,
    overwrite,
    quiet,
):
    """Pretrain the synthetic-pretrained backbone: a CPU stand-in for DINOv2.

    Renders synthetic street frames with their exact per-pixel class (sky, ground,
    facade, obstacle, person) and depth, trains a small CNN to predict them from the
    RGB, and writes its weights. Use them with `--set model.backbone=synthetic-pretrained
    --set model.backbone_path=OUT` (fit, cache-features). These are not DINOv2 features:
    DINOv2 stays the default and the backbone for real data. The same options and seed
    give the same weights.
    """
    from and_dataset.core.errors import InputError
    from and_dataset.lookout.model import synthetic_backbone as sb
    from and_dataset.lookout.train import pretrain_backbone as pb

    sb.check_output(out, overwrite)
    try:
        arch = sb.Arch(image_size=image_size, feature_size=feature_size, dim=dim)
        cfg = pb.PretrainConfig(
            frames=frames,
            val_frames=val_frames,
            frames_per_street=frames_per_street,
            steps=steps,
            batch=batch,
            lr=lr,
            seed=seed,
            focal_px=focal,
            threads=threads,
            layouts=tuple(x.strip() for x in layouts.split(",") if x.strip()),
        )
        pb.check_sizes(arch, cfg)
    except ValueError as exc:
        raise InputError(f"pretrain-backbone: {exc}") from exc
    weights, summary = pb.pretrain(arch, cfg, progress=not quiet)
    sb.save_weights(weights, out, overwrite)
    click.echo(json.dumps(summary, indent=1))
    click.echo(f"weights: {out} ({sb.STAND_IN})")
