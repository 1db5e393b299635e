"""Shared CLI plumbing: project errors become one line on stderr and a non-zero exit."""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import click

from and_dataset.errors import AndError, InputError

OVERWRITE_HELP = (
    "Replace an existing output of this command (moved aside, deleted only once the new "
    "one is in place); a folder holding anything else is never touched."
)


def user_errors(fn):
    """Turn ``AndError`` into ``error: <message>`` and exit code 1 (no traceback)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except AndError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(1)

    return wrapper


NO_BARS_HELP = "Accepted by every command for scripts; this one shows no progress bar."


def quiet_option(help_text: str = NO_BARS_HELP):
    """``--quiet``: every command takes it (no progress bars where the command has any)."""
    return click.option("--quiet", is_flag=True, help=help_text)


def overwrite_option(help_text: str = OVERWRITE_HELP):
    """``--overwrite``: the one name every writing command uses to replace its own output."""
    return click.option("--overwrite", is_flag=True, help=help_text)


def entry_inputs(entries) -> list[Path]:
    """Every input file or folder a list of ``RecordingEntry`` names."""
    return [p for e in entries for p in (e.vrs, e.mps, e.folder) if p is not None]


def check_vrs_mps_order(vrs: Path, mps: Path) -> None:
    """Refuse a ``VRS MPS`` pair given the wrong way round (or one path twice) with a line
    that says the order, before either is opened."""
    order = "give the VRS file first, then the MPS folder (VRS MPS)"
    if Path(vrs).is_dir() and Path(mps).is_file():
        raise InputError(f"is a folder and {mps} a file: swapped? {order}", vrs)
    if Path(mps).is_file():
        raise InputError(f"is a file, not an MPS folder (slam/, eye_gaze/); {order}", mps)
    if Path(vrs).is_dir():
        raise InputError(f"is a folder, not a VRS file; {order}", vrs)
