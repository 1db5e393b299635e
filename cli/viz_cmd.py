"""``and-build viz``: a Rerun recording (.rrd) of an ingested recording, clips or predictions."""

from __future__ import annotations

from pathlib import Path

import click

from and_cli.common import overwrite_option, quiet_option, user_errors
from and_dataset.core.errors import InputError


def _kind(source: Path) -> str:
    if (source / "manifest.json").is_file():
        return "ingested"
    if (source / "meta" / "info.json").is_file():
        return "dataset"
    if (source / "results.json").is_file():
        return "eval"
    raise InputError(
        "not an ingested recording, a dataset or an evaluation output (no manifest.json, "
        "meta/info.json or results.json)",
        source,
    )


@click.command()
@click.argument("source", type=click.Path(path_type=Path, exists=True, file_okay=False))
@click.option(
    "--rerun",
    "out",
    required=True,
    type=click.Path(path_type=Path),
    help="The .rrd file to write (open it with `rerun OUT.rrd`).",
)
@click.option("--clips", "limit", default=20, type=click.IntRange(min=1),
              help="Clips to show from a dataset (the first ones) or an evaluation (the "
                   "first of the split it evaluated).")  # fmt: skip
@click.option("--clip", "clip_ids", multiple=True, help="Show this clip id (repeatable).")
@click.option(
    "--dataset",
    type=click.Path(path_type=Path, exists=True, file_okay=False),
    help="The dataset of an evaluation; by default the one its results.json names.",
)
@click.option(
    "--allow-unblurred",
    is_flag=True,
    help="Read a recording not blurred or a dataset built with --allow-unblurred.",
)
@overwrite_option("Replace an .rrd file that an earlier and-build viz wrote (nothing else).")
@quiet_option()
@user_errors
def viz(source, out, limit, clip_ids, dataset, allow_unblurred, overwrite, quiet):
    """Write a Rerun view of SOURCE: an ingested recording, a dataset, or an evaluation."""
    from and_dataset.interop import rerun_view

    kind = _kind(source)
    if kind == "ingested":
        counts = rerun_view.view_ingested(source, out, overwrite, allow_unblurred)
    else:
        preds, split = None, None
        if kind == "eval":
            named, split, preds = rerun_view.read_predictions(source)
            dataset = dataset or (Path(named) if named else None)
            if dataset is None:
                raise InputError("results.json names no dataset; give --dataset", source)
        else:
            dataset = source
        counts = rerun_view.view_clips(
            dataset, out, list(clip_ids) or None, limit, preds, overwrite, split,
            allow_unblurred, inputs=(source,),
        )  # fmt: skip
    shown = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in counts.items())
    click.echo(f"wrote {out} ({shown}); open it with: rerun {out}")
