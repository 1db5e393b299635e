"""A run's ``metrics.csv``: one row per log interval (train) and per validation (val),
appended whole; on resume cut back to the checkpoint's step after a check of every row."""

from __future__ import annotations

import contextlib
import csv
import io
import os
import re
from pathlib import Path

from and_dataset.core.errors import InputError
from and_dataset.core.safe_files import open_append, write_atomic
from and_dataset.core.untrusted import read_regular
from and_dataset.lookout.train.curves import draw_curves, writing

METRICS = ("step", "split", "loss", "trans", "rot", "lr", "grad_norm", "steps_per_s", "clips")
HEADER = ",".join(METRICS) + "\n"
STEP = re.compile("[0-9]+")
MAX_BYTES = 2**30  # 1 GiB: millions of rows


class Metrics:
    """Append-only CSV of ``METRICS`` columns (rank 0)."""

    def __init__(self, path: Path):
        self.path = path

    def write(self, row: dict) -> None:
        """Append a row and redraw ``curves.png``; ``RunFileError`` when either cannot be
        written (a full disk), with no part of the row left in the file."""
        buf = io.StringIO()
        csv.DictWriter(buf, METRICS, lineterminator="\n").writerow(
            {k: _fmt(row.get(k, "")) for k in METRICS}
        )
        with writing(self.path, "the run's metrics"), open_append(self.path) as fh:
            _append_whole(fh.fileno(), buf.getvalue().encode())
        curves = self.path.with_name("curves.png")
        with writing(curves, "the run's curves"):
            rows = {split: read_metrics(self.path, split) for split in ("train", "val")}
            draw_curves(rows, curves)

    def truncate_after(self, step: int) -> bool:
        """Drop rows past ``step`` (logged after the checkpoint a run resumes from); a missing
        file is made anew with its header (returns False then: the earlier rows are gone)."""
        with writing(self.path, "the run's metrics"):
            if not self.path.exists() and not self.path.is_symlink():
                write_atomic(self.path, HEADER.encode())
                return False
            rows = [r for r in check_metrics(self.path) if int(r["step"]) <= step]
            buf = io.StringIO()
            w = csv.DictWriter(buf, METRICS, lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
            write_atomic(self.path, buf.getvalue().encode())  # a link there is replaced
        return True


def check_metrics(path: Path) -> list[dict]:
    """Every row of a run's ``metrics.csv`` (a regular file, never read through a link),
    each with a whole-number step and a known split; ``InputError`` naming the file and
    the first line that is not such a row."""
    path = Path(path)
    fix = "restore the file the run wrote, or delete it (a resumed run starts it anew)"
    if path.is_symlink():
        raise InputError(f"is a symlink where the run's metrics belong; not followed: {fix}", path)
    try:
        text = read_regular(path, MAX_BYTES).decode()
    except UnicodeDecodeError as exc:
        raise InputError(
            f"is not a metrics file of and-train fit (not UTF-8); {fix}", path
        ) from exc
    reader = csv.DictReader(io.StringIO(text, newline=""))
    rows = []
    try:
        if tuple(reader.fieldnames or ()) != METRICS:
            raise ValueError(f"the header is not {HEADER.strip()}")
        for row in reader:
            if None in row or None in row.values():
                raise ValueError(f"{len(METRICS)} columns expected")
            if not STEP.fullmatch(row["step"]) or row["split"] not in ("train", "val"):
                raise ValueError(f"step {row['step']!r:.30}, split {row['split']!r:.30}")
            for k in METRICS[2:]:
                if row[k] != "":
                    float(row[k])  # "could not convert string to float: ..."
            rows.append(row)
    except (ValueError, csv.Error) as exc:
        raise InputError(
            f"line {reader.line_num} is not a metrics row ({exc}); {fix}", path
        ) from exc
    return rows


def _append_whole(fd: int, data: bytes) -> None:
    """``data`` at the end of the file, or the file as it was (a write cut short by a full
    disk is taken back: a resumed run appends after whole rows)."""
    end = os.lseek(fd, 0, os.SEEK_END)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
    except OSError:
        with contextlib.suppress(OSError):
            os.ftruncate(fd, end)
        raise


def _fmt(v) -> str:
    return f"{v:.9g}" if isinstance(v, float) else str(v)


def read_metrics(path: Path | str, split: str = "train") -> list[dict]:
    """The rows of one split, numbers as floats (step as int)."""
    with Path(path).open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["split"] == split]
    return [
        {
            k: (int(v) if k == "step" else float(v) if v not in ("", split) else v)
            for k, v in r.items()
        }
        for r in rows
    ]
