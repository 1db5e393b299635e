"""Shared CLI plumbing: project errors become one line on stderr and a non-zero exit."""

from __future__ import annotations

import contextlib
import functools
import math
import os
import shlex
import sys
from collections.abc import Callable
from pathlib import Path

import click

from and_dataset.core.checks import location_problem
from and_dataset.core.errors import AndError, InputError
from and_dataset.core.interrupts import (
    Interrupted,
    exit_code,
    sigterm_as_ctrl_c,
    stop_name,
    terminated,
)

OVERWRITE_HELP = (
    "Replace an existing output of this command (moved aside, deleted only once the new "
    "one is in place); a folder holding anything else is never touched."
)


def user_errors(fn):
    """Turn ``AndError`` into ``error: <message>`` and exit code 1 (no traceback), and
    Ctrl-C or SIGTERM into one line (what is kept, how to go on: ``on_interrupt``) and
    exit 130 or 143."""
    note = getattr(fn, "interrupt_note", None)

    def stopped(kwargs, exc: BaseException):
        kept = exc.kept if isinstance(exc, Interrupted) else None
        line = note(kwargs, kept) if note is not None else kept or f"stopped ({stop_name()})"
        click.echo(f"interrupted: {line}", err=True)
        if isinstance(exc, ImportError):
            # the half-loaded extension's own exit handlers would exit 1 (open3d's
            # leak report): everything of ours is cleaned up by now
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(exit_code())
        sys.exit(exit_code())

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            with sigterm_as_ctrl_c():
                return fn(*args, **kwargs)
        except KeyboardInterrupt as exc:
            stopped(kwargs, exc)
        except Exception as exc:
            # after a SIGTERM to the process group: a worker it ended fails the main process
            if terminated() or (isinstance(exc, ImportError) and interrupted_import(exc)):
                stopped(kwargs, exc)
            if not isinstance(exc, AndError):
                raise
            click.echo(f"error: {exc}", err=True)
            sys.exit(1)

    return wrapper


def interrupted_import(exc: BaseException) -> bool:
    """Whether Ctrl-C caused ``exc``: a C extension's initialisation (open3d's pybind11
    module) turns it into ``ImportError: initialization failed`` with the interrupt as
    its cause."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def writes(*params: str):
    """Hold the lock (``and_dataset.core.locks``) of each output or work folder named by these
    command parameters (``"out"``, or ``"work:WORK"`` for an argument shown as WORK) while
    the command runs: a second writer refuses at once. Goes below ``@user_errors``. Under
    ``torchrun`` only rank 0 writes, so only it locks."""

    def wrap(fn):
        @functools.wraps(fn)
        def locked(*args, **kwargs):
            from and_dataset.core.atomic import refuse_special
            from and_dataset.core.locks import hold

            with contextlib.ExitStack() as stack:
                if os.environ.get("RANK", "0") == "0":
                    for param in params:
                        name, _, option = param.partition(":")
                        option = option or "--" + name.replace("_", "-")
                        if kwargs.get(name) is not None:
                            refuse_special(kwargs[name], option)
                            stack.enter_context(hold(kwargs[name], option))
                return fn(*args, **kwargs)

        return locked

    return wrap


def on_interrupt(note: Callable[[dict, str | None], str]):
    """Give a command its Ctrl-C line: ``note(params, kept)``, where ``kept`` is what the
    command said it kept (``Interrupted``), else None. Goes below ``@user_errors``."""

    def mark(fn):
        fn.interrupt_note = note
        return fn

    return mark


def complete_recordings(work: Path) -> int:
    """How many complete ingested recordings ``work`` holds (0 when unreadable)."""
    from and_dataset.ingest.ingested import find_recordings

    try:
        return len(find_recordings(work)[0])
    except (AndError, OSError):
        return 0


def command_line() -> str:
    """The command line that was run, to repeat (``the same command`` when unknown)."""
    prog = Path(sys.argv[0]).name
    if prog in ("and-build", "and-train"):
        return shlex.join([prog, *sys.argv[1:]])
    return "the same command"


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


def check_vrs_mps_order(vrs: Path, mps: Path | None) -> None:
    """Refuse a ``VRS MPS`` pair given the wrong way round (or one path twice) with a line
    that says the order, before either is opened. ``mps`` None: a VRS alone."""
    order = "give the VRS file first, then the MPS folder (VRS MPS)"
    if mps is None:
        if Path(vrs).is_dir():
            raise InputError(f"is a folder, not a VRS file; {order}", vrs)
        return
    if Path(vrs).is_dir() and Path(mps).is_file():
        raise InputError(f"is a folder and {mps} a file: swapped? {order}", vrs)
    if Path(mps).is_file():
        raise InputError(f"is a file, not an MPS folder (slam/, eye_gaze/); {order}", mps)
    if Path(vrs).is_dir():
        raise InputError(f"is a folder, not a VRS file; {order}", vrs)


def dataset_input(name: str = "dataset", help_text: str = "AND dataset folder."):
    """The dataset a command reads, as an argument (``DATASET``) or as ``--data DATASET``:
    either spelling, the command receives it as ``name``. Goes right below
    ``@click.command``; giving none, or two different ones, is a usage error."""

    def wrap(fn):
        @functools.wraps(fn)
        def merged(*args, **kwargs):
            given = kwargs.pop("dataset_argument"), kwargs.pop("dataset_option")
            if given[0] is not None and given[1] is not None and given[0] != given[1]:
                raise click.UsageError(
                    f"two datasets given ({given[0]} and --data {given[1]}); give one"
                )
            if given[0] is None and given[1] is None:
                raise click.UsageError("give the dataset: DATASET or --data DATASET")
            kwargs[name] = given[0] if given[0] is not None else given[1]
            return fn(*args, **kwargs)

        path = click.Path(path_type=Path)
        merged = click.option(
            "--data",
            "dataset_option",
            type=path,
            help=f"{help_text.rstrip('.')}, instead of the DATASET argument.",
        )(merged)
        return click.argument("dataset_argument", metavar="DATASET", required=False, type=path)(
            merged
        )

    return wrap


def plural(n: int, word: str, words: str | None = None) -> str:
    """``1 session``, ``2 sessions`` (``words``: an irregular plural)."""
    return f"{n} {word if n == 1 else words or word + 's'}"


class FiniteRange(click.FloatRange):
    """A ``click.FloatRange`` that also refuses NaN and infinities (a FloatRange lets NaN
    through: it fails no comparison) as the command line is read. It is shown as a plain
    ``FLOAT`` (its bounds, if any, in the help's brackets)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.name = "float"  # click's "'abc' is not a valid float range." reads oddly

    def _describe_range(self) -> str:
        if self.min is None and self.max is None:
            return ""  # no range to show (click's own text would be "x<=None")
        return super()._describe_range()

    def convert(self, value, param, ctx):
        rv = super().convert(value, param, ctx)
        if not math.isfinite(rv):
            self.fail(f"{value!r} is not a finite number.", param, ctx)
        return rv


# Ranges of numeric options, checked as the command line is read (before any work).
FINITE = FiniteRange()  # every float option: NaN and infinities are no values
POSITIVE = FiniteRange(min=0, min_open=True)
NON_NEGATIVE = FiniteRange(min=0)
FRACTION = FiniteRange(0, 1)
COUNT = click.IntRange(min=1)
BATCH = click.IntRange(1, 4096)  # samples per model call: a typo (10**9) allocates no batch
NON_NEGATIVE_INT = click.IntRange(min=0)
WORKERS = click.IntRange(1, 256)  # processes to start: a typo (1000 for 10) forks no bomb
JPEG_QUALITY = click.IntRange(1, 100)
SCORE = FiniteRange(0, 1, min_open=True)  # a detector score or IoU threshold, (0, 1]


class LocationName(click.ParamType):
    """A location name as ``validate`` accepts it in meta/recordings.json, checked as the
    command line is read ("" is no location)."""

    name = "text"

    def convert(self, value, param, ctx):
        if (problem := location_problem(value)) is not None:
            self.fail(problem, param, ctx)
        return value


LOCATION = LocationName()
