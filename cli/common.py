"""Shared CLI plumbing: project errors become one line on stderr and a non-zero exit."""

from __future__ import annotations

import functools
import sys

import click

from and_dataset.errors import AndError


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
