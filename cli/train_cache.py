"""``and-train cache-features``: a frozen backbone's features of every stored frame."""

from __future__ import annotations

import json
from pathlib import Path

import click

from and_cli.common import BATCH, command_line, dataset_input, on_interrupt, user_errors


@click.command("cache-features")
@dataset_input()
@click.option(
    "--backbone",
    type=click.Choice(["dinov2", "rgb", "cnn", "synthetic-pretrained"]),
    help="model.backbone [default: the config's, else dinov2]",
)
@click.option(
    "--backbone-path",
    help="model.backbone_path: dinov2 weights or 'random', or the synthetic-pretrained "
    "weights file (a CPU stand-in for DINOv2) [default: the config's].",
)
@click.option(
    "--config",
    type=click.Path(path_type=Path),
    help="The run's TOML config [default: the built-in defaults].",
)
@click.option("--set", "sets", multiple=True, metavar="SECTION.KEY=VALUE", help="Override a key.")
@click.option(
    "--out",
    "-o",
    type=click.Path(path_type=Path),
    help="Parent folder of the cache: a folder of yours, not inside another output of this "
    "toolkit [default: DATASET/features].",
)
@click.option(
    "--batch", type=BATCH, default=32, show_default=True, help="Frames per backbone call."
)
@click.option("--device", default="cpu", show_default=True, help="cpu, cuda, cuda:N.")
@click.option("--overwrite", is_flag=True, help="Rebuild an existing cache of this backbone.")
@click.option("--allow-unblurred", is_flag=True, help="Also frames without a blur record.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@user_errors
@on_interrupt(
    lambda p, kept: (
        "no feature cache was written (its partial folder is removed); build it "
        f"with: {command_line()}"
    )
)
def cache_features(
    dataset,
    backbone,
    backbone_path,
    config,
    sets,
    out,
    batch,
    device,
    overwrite,
    allow_unblurred,
    quiet,
):
    """Compute each stored frame's feature map once (fp16) for frozen-backbone training.

    The backbone is built as `and-train fit` builds it from the same --config / --set
    (the same train.seed for random-init weights), so fit finds the cache by its
    feature id.
    """
    import torch

    from and_dataset.lookout.model.network import build_model
    from and_dataset.lookout.train.cache import build_cache, refuse_link_out
    from and_dataset.lookout.train.config import load
    from and_dataset.shards.privacy import check_blurred

    sets = list(sets)
    if backbone:
        sets.append(f"model.backbone={backbone}")
    if backbone_path:
        sets.append(f"model.backbone_path={json.dumps(backbone_path)}")
    if out is not None:
        refuse_link_out(Path(out))  # before the backbone is built (seconds for a ViT)
    train, model_cfg = load(config, sets)
    check_blurred(dataset, allow_unblurred or train.allow_unblurred, "--allow-unblurred")
    torch.manual_seed(train.seed)
    model = build_model(model_cfg)
    folder = build_cache(
        dataset,
        model,
        out,
        batch=batch,
        device=device,
        allow_unblurred=allow_unblurred or train.allow_unblurred,
        overwrite=overwrite,
        progress=not quiet,
    )
    click.echo(f"features: {folder}")
