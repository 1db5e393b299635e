"""``and-train people``: people annotations (metric depth + person masks) made with models."""

from __future__ import annotations

from pathlib import Path

import click

from and_cli.common import COUNT, dataset_input, overwrite_option, quiet_option, user_errors


@click.command("people")
@dataset_input()
@click.option(
    "--depth-model",
    default=None,
    type=click.Path(path_type=Path),
    help="Local folder of a transformers metric-depth model (Depth Pro or metric Depth "
    "Anything). Default: none, the depth the dataset stores (synth, import-release).",
)
@click.option(
    "--seg-model",
    required=True,
    type=click.Path(path_type=Path),
    help="Local folder of a transformers Mask2Former segmentation model.",
)
@click.option("--person-label", default="person", help="The segmentation class of people.")
@click.option(
    "--split", default=None, help="Only the frames of this split's clips (default: every frame)."
)
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Output folder.")
@overwrite_option()
@click.option("--batch", type=COUNT, default=8, help="Frames per model call.")
@click.option("--device", default="cpu", help="torch device (cpu, cuda, cuda:1, ...).")
@click.option(
    "--allow-unblurred", is_flag=True, help="Read a dataset built with --allow-unblurred."
)
@quiet_option("No progress bar.")
@user_errors
def people(
    dataset,
    depth_model,
    seg_model,
    person_label,
    split,
    out,
    overwrite,
    batch,
    device,
    allow_unblurred,
    quiet,
):
    """Run a segmentation model (and a depth model, unless the dataset stores depth) over
    the dataset's frames and write the depth-mask layout (and-train eval --people
    depth-mask:OUT reads it)."""
    from and_dataset.lookout.deploy.inputs import check_device
    from and_dataset.lookout.evaluate.people_models import (
        TransformersPeople,
        annotate_people,
        check_people_output,
        model_info,
    )

    check_people_output(out, overwrite, [p for p in (dataset, depth_model, seg_model) if p])
    check_device(device)  # named as the device's problem, before any model is read
    if quiet:
        from transformers.utils import logging as hf_logging

        hf_logging.disable_progress_bar()  # its "Loading weights" bar
    models = TransformersPeople(depth_model, seg_model, person_label, device)
    info = model_info(depth_model, seg_model, person_label)
    meta = annotate_people(
        dataset, models, out, split, overwrite, batch, allow_unblurred, info, not quiet
    )
    click.echo(f"{meta['frames']} frames annotated in {out}")
