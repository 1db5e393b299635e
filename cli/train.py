"""``and-train``: the reference LookOut trainer and evaluator (needs the ``train`` extra)."""

from __future__ import annotations

import click

from and_dataset import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"], "show_default": True})
@click.version_option(__version__, prog_name="and-train")
def main() -> None:
    """Train and evaluate the reference LookOut model on AND shards (not built yet)."""
