"""``and-train``: the reference LookOut trainer and evaluator (needs the ``train`` extra)."""

from __future__ import annotations

import click

from and_cli.starting import quiet_start
from and_dataset import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"], "show_default": True})
@click.version_option(__version__, prog_name="and-train")
def main() -> None:
    """Train and evaluate the reference LookOut model on AND shards."""


def _register() -> None:
    # One line per command module; keep the imports here so `--help` lists them all.
    from and_cli.train_fit import fit

    main.add_command(fit)
    from and_cli.train_cache import cache_features

    main.add_command(cache_features)
    from and_cli.train_pretrain import pretrain_backbone

    main.add_command(pretrain_backbone)
    from and_cli.eval_cmd import eval_

    main.add_command(eval_)
    from and_cli.train_demo import demo

    main.add_command(demo)
    from and_cli.train_predict import predict

    main.add_command(predict)
    from and_cli.train_viz import viz

    main.add_command(viz)
    from and_cli.train_people import people

    main.add_command(people)


with quiet_start():  # Ctrl-C while the commands import: one line
    _register()
