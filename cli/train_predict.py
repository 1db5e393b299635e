"""``and-train predict``: a trained run over an ingested recording, frame by frame, as a
deployed model sees it; future head poses and controller commands to a CSV."""

from __future__ import annotations

import math
from pathlib import Path

import click

from and_cli.common import BATCH, COUNT, FiniteRange, overwrite_option, user_errors

MAX_STEP_S = 3600  # deploy.inputs.MAX_STEP_S (not imported here: it loads torch)
MAX_GOAL_M = 1e6  # deploy.inputs' bound of world coordinates (MPS's)
MAX_THREADS = 1024  # torch CPU threads: more than any machine has cores


@click.command("predict")
@click.argument("run", type=click.Path(path_type=Path))
@click.argument("recording", type=click.Path(path_type=Path))
@click.option(
    "--out", "-o", required=True, type=click.Path(path_type=Path), help="CSV file to write."
)
@overwrite_option("Replace an existing CSV at --out.")
@click.option(
    "--step-s",
    type=FiniteRange(min=0, min_open=True, max=MAX_STEP_S),
    default=None,
    help="Time between clip frames, s (at most 3600). Default: that of the run's training dataset.",
)
@click.option(
    "--command-steps", type=COUNT, default=1, help="Future steps the commands average over."
)
@click.option(
    "--goal",
    default=None,
    help="Goal-conditioned models: world x,y,z in metres (needed by them; default: none).",
)
@click.option("--device", default="cpu", help="torch device.")
@click.option(
    "--batch",
    "batch_size",
    type=BATCH,
    default=8,
    show_default=True,
    help="Clips per model call (the recording is replayed; the predictions do not change).",
)
@click.option(
    "--threads",
    type=click.IntRange(0, MAX_THREADS),
    default=0,
    show_default=True,
    help=f"torch CPU threads (0: torch's default; at most {MAX_THREADS}).",
)
@click.option("--quiet", is_flag=True, help="No progress bar.")
@user_errors
def predict(
    run, recording, out, overwrite, step_s, command_steps, goal, device, batch_size, threads, quiet
):
    """Run the model of RUN (a run folder of and-train fit, or a checkpoint in its
    checkpoints/) over the ingested RECORDING as frames arrive and write, per frame that
    completes a clip, the future head poses and the velocity commands."""
    from and_dataset.ingest.ingested import read_ingested
    from and_dataset.lookout.deploy.predict_csv import predict_recording

    if threads:
        import torch

        torch.set_num_threads(threads)
    ing = read_ingested(recording)
    n, step = predict_recording(
        run, ing, out, step_s, command_steps, _goal(goal), device, overwrite, quiet, batch_size
    )
    click.echo(f"written {out}: {n} predictions (clip step {step:.3f} s)")


def _goal(text: str | None):
    if text is None:
        return None
    from and_dataset.core.errors import AndError

    try:
        xyz = [float(v) for v in text.split(",")]
    except ValueError:
        xyz = []
    if len(xyz) != 3 or not all(math.isfinite(v) and abs(v) <= MAX_GOAL_M for v in xyz):
        raise AndError(
            f"--goal {text!r}: expected x,y,z in metres, finite and within {MAX_GOAL_M:g} m "
            "of the origin"
        )
    return xyz
