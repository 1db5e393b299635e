"""``and-build``: the dataset side (ingest, blur, segment, demo, ...)."""

from __future__ import annotations

import click

from and_cli.starting import quiet_start
from and_dataset import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"], "show_default": True})
@click.version_option(__version__, prog_name="and-build")
def main() -> None:
    """Turn Project Aria recordings (VRS + MPS) into the Aria Navigation Dataset."""


def _register() -> None:
    # One line per command module; keep the imports here so `--help` lists them all.
    from and_cli.ingest_cmd import ingest

    main.add_command(ingest)
    from and_cli.segment_cmd import export, info, segment, validate

    for command in (segment, info, validate, export):
        main.add_command(command)
    from and_cli.demo_cmd import demo
    from and_cli.run_cmd import run

    main.add_command(demo)
    main.add_command(run)
    # -- commands of other stages register below this line --
    from and_cli.blur_cmd import blur, blur_vrs

    main.add_command(blur)
    main.add_command(blur_vrs)
    from and_cli.synth_cmd import synth

    main.add_command(synth)
    from and_cli.viz_cmd import viz

    main.add_command(viz)
    from and_cli.check_cmd import check

    main.add_command(check)
    from and_cli.release_cmd import import_release

    main.add_command(import_release)


with quiet_start():  # Ctrl-C while the commands import: one line
    _register()
