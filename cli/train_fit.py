"""``and-train fit``: train LookOut on an AND dataset into a run folder."""

from __future__ import annotations

import functools
from pathlib import Path

import click

from and_cli.common import COUNT, dataset_input, on_interrupt, user_errors, writes


def _interrupted(params: dict, kept: str | None) -> str:
    """What a stopped fit keeps, and the command that continues it."""
    import shlex

    from and_dataset.lookout.train.runs import RunFolder

    out, data = params["out"], params["data"]
    resume = shlex.join(["and-train", "fit", "--data", str(data), "--out", str(out), "--resume"])
    last = RunFolder(out).last
    if kept is None and last.is_file():
        kept = f"the last checkpoint is kept ({last})"
    if kept is None:
        return "no checkpoint was written yet; start the run again with the same command"
    return f"{kept}; continue with: {resume}"


def _apart_from_data(fn):
    """Refuse a run folder equal to, inside or holding the dataset, before its lock (made
    beside the run folder) is written: goes above ``@writes``."""

    @functools.wraps(fn)
    def checked(*args, **kwargs):
        from and_dataset.core.atomic import refuse_overlap

        refuse_overlap(kwargs["out"], [kwargs["data"]])
        return fn(*args, **kwargs)

    return checked


def _epilog() -> str:
    from and_dataset.lookout.train.config import options_help

    return (
        "Every key below is a TOML key of its section in --config FILE and a --set "
        "SECTION.KEY=VALUE override (values are TOML literals: 100, 3e-4, true, [96, 32, 96], "
        "cnn).\n\n\b\n" + options_help()
    )


@click.command(epilog=_epilog())
@dataset_input("data")
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Run folder.")
@click.option(
    "--config",
    type=click.Path(path_type=Path),
    help="TOML with [train] and [model] [default: the built-in defaults].",
)
@click.option("--set", "sets", multiple=True, metavar="SECTION.KEY=VALUE", help="Override a key.")
@click.option(
    "--rot-loss",
    type=click.Choice(["transpose", "paper-literal"]),
    help="Rotation term: |R^T R_hat - I|_1, or the paper's printed |R R_hat - I|_1 "
    "[default: train.rot_loss of the config, transpose].",
)
@click.option(
    "--model",
    "kind",
    type=click.Choice(["lookout", "egocast"]),
    help="Model to train (model.kind): LookOut, or the EgoCast-style baseline (default: "
    "the model.kind of --config and --set, else lookout).",
)
@click.option("--resume", is_flag=True, help="Continue the run in --out exactly where it stopped.")
@click.option("--overwrite", is_flag=True, help="Replace an earlier run's files in --out.")
@click.option(
    "--stop-after",
    type=COUNT,
    help="End after this many steps in all (checkpointed; continue with --resume).",
)
@click.option("--quiet", is_flag=True, help="No progress bar.")
@user_errors
@_apart_from_data
@writes("out")
@on_interrupt(_interrupted)
def fit(data, out, config, sets, rot_loss, kind, resume, overwrite, stop_after, quiet):
    """Train the reference LookOut model, or with --model egocast the EgoCast-style
    baseline (one process, or DDP under torchrun)."""
    from and_dataset.core.errors import InputError
    from and_dataset.lookout.train.config import load
    from and_dataset.lookout.train.fit import fit as run_fit
    from and_dataset.lookout.train.fit_start import resolve_resume
    from and_dataset.lookout.train.runs import RunFileError
    from and_dataset.shards.reader import AndDataset

    AndDataset(data)  # a missing or unfinished dataset is named before any config problem
    sets = list(sets) + ([f"train.rot_loss={rot_loss}"] if rot_loss else [])
    sets += [f"model.kind={kind}"] if kind else []
    if resume:
        if config is not None:
            raise InputError("--resume reads the run's own config.toml; drop --config")
        train, model = resolve_resume(out, sets)
    else:
        train, model = load(config, sets)
    try:
        result = run_fit(
            data,
            train,
            model,
            out,
            resume=resume,
            overwrite=overwrite,
            progress=not quiet,
            say=click.echo,
            stop_after=stop_after,
        )
    except RunFileError as exc:  # a full disk mid-run: what is kept, and how to go on
        raise RunFileError(f"{exc}; {_interrupted({'out': out, 'data': data}, None)}") from exc
    if not result.main:
        return
    last = f", train loss {result.train[-1][1]:.4f}" if result.train else ""
    click.echo(f"fit: {result.step} steps{last}; run folder {result.out}")
