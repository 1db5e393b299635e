"""``and-train viz``: pictures of predictions (bird's-eye views, frames, grid, MP4)."""

from __future__ import annotations

from pathlib import Path

import click

from and_cli.common import COUNT, dataset_input, overwrite_option, quiet_option, user_errors
from and_dataset.core.errors import AndError


@click.command("viz")
@dataset_input("data", "Dataset folder")
@click.option("--split", default="test", help="Split the predictions are of.")
@click.option(
    "--predictions",
    type=click.Path(path_type=Path),
    help="predictions/<method>.parquet of an and-train eval output, or the output folder "
    "itself with --method naming one of its methods (without it, --method is computed).",
)
@click.option(
    "--method",
    default=None,
    help="Compute a method now instead of --predictions: const_vel, lin_ext, run:RUN_DIR, ...",
)
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Output folder.")
@overwrite_option()
@click.option(
    "--clips", type=COUNT, default=8, help="Example clips (evenly spread over the split)."
)
@click.option(
    "--video",
    default="",
    show_default=False,
    help="Recording to roll out as an MP4 (default: the first example's; 'none': no video).",
)
@click.option(
    "--people",
    default=None,
    help="People to draw: synthetic:RECORDINGS_DIR or depth-mask:DIR (as in and-train "
    "eval); without it none.",
)
@click.option(
    "--allow-unblurred", is_flag=True, help="Read a dataset built with --allow-unblurred."
)
@quiet_option()
@user_errors
def viz(
    data, split, predictions, method, out, overwrite, clips, video, people, allow_unblurred, quiet
):
    """Draw predictions over the dataset: past (white), ground truth and prediction
    (colour by time) from above and on the last past frame, and a roll-out video."""
    from and_dataset.core.atomic import check_output
    from and_dataset.lookout.evaluate.people import people_provider
    from and_dataset.shards.privacy import check_blurred
    from and_dataset.viz.predictions import (
        VIZ,
        Scene,
        eval_predictions_file,
        method_predictions,
        pick_clips,
        read_predictions,
        rows_needed,
        write_viz,
    )

    if predictions is None and method is None:
        raise AndError("give --predictions (an eval output) or --method NAME (or both)")
    if predictions is not None and predictions.is_dir():
        predictions = eval_predictions_file(predictions, method)
    elif predictions is not None and method is not None:
        raise AndError("--method with --predictions FILE: give the eval folder, or one alone")
    check_blurred(data, allow_unblurred, "--allow-unblurred")
    inputs = [data] + ([predictions] if predictions is not None else [])
    check_output(out, VIZ, overwrite, inputs=inputs)
    scene = Scene.open(data, split, allow_unblurred)
    examples = None
    if predictions is not None:
        preds = read_predictions(predictions, scene.evalset.ds)  # of this dataset's recordings
        name = method or predictions.stem
    else:
        examples = pick_clips(scene.evalset, dict.fromkeys(scene.evalset.clip_id), clips)
        rows = rows_needed(scene.evalset, clips, None if video == "none" else video)
        preds, name = method_predictions(scene, method, rows), method
    info = write_viz(
        scene,
        preds,
        name,
        out,
        clips=clips,
        video=None if video == "none" else video,
        people=people_provider(people, scene.evalset),
        overwrite=overwrite,
        examples=examples,
    )
    video_note = f", {info['video']['file']}" if "video" in info else ""
    click.echo(f"written {out}: {len(info['clips'])} clips, grid.png{video_note}")
