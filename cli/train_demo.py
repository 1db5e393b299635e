"""``and-train demo``: synthetic data -> short training -> evaluation table, in minutes."""

from __future__ import annotations

from pathlib import Path

import click

from and_cli.common import WORKERS, FiniteRange, overwrite_option, quiet_option, user_errors
from and_dataset.lookout.train.config import MAXIMA
from and_dataset.synthetic.options import MAX_DURATION_S


def _fills_a_batch(ctx, param, value):
    """The shortest street the demo can train on (library.demo.size_problem's bound),
    refused as the command line is read, before any street is rendered."""
    from and_dataset.lookout.train.demo import size_problem

    problem = size_problem(value, 1)
    if problem:
        raise click.BadParameter(problem.removeprefix("--duration "), ctx, param)
    return value


@click.command("demo")
@click.option(
    "--out",
    "-o",
    default=Path("train-demo-output"),
    type=click.Path(path_type=Path),
    help="Output folder: data/, runs/, eval/, pictures/, train_demo.json.",
)
@click.option(
    "--duration",
    type=FiniteRange(min=0, min_open=True, max=MAX_DURATION_S),
    default=40.0,
    callback=_fills_a_batch,
    help="Length of each synthetic street walk, s (long enough for one batch of clips).",
)
@click.option(
    "--steps",
    type=click.IntRange(1, MAXIMA["steps"]),
    default=400,
    help="Optimiser steps of each training run.",
)
@click.option(
    "--threads", type=WORKERS, default=1, help="CPU threads per process (and render processes)."
)
@overwrite_option("Replace an earlier and-train demo output in --out.")
@quiet_option("Accepted by every command; the demo's own steps already run without bars.")
@user_errors
def demo(out, duration, steps, threads, overwrite, quiet):
    """The training loop end to end, small: two synthetic streets (one held out), LookOut
    and the EgoCast-style baseline trained briefly, the paper's metrics table for them and
    the baselines with the streets' exact people, and `and-train viz` pictures
    (deterministic; 44 s of wall time on an idle 2-core machine, README)."""
    import time

    from and_dataset.lookout.train.demo import DemoSize, run_train_demo

    t = time.perf_counter()
    size = DemoSize(duration_s=duration, steps=steps, threads=threads)
    result = run_train_demo(out, size, overwrite=overwrite, say=click.echo)
    times = ", ".join(f"{k} {v:.0f} s" for k, v in result.seconds.items())
    click.echo(f"demo: {time.perf_counter() - t:.0f} s in all ({times}); output {result.out}")
