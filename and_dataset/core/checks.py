"""Option checks that run before any work: clip sizes, splits, locations, shard sizes.

Messages name the command-line option, so the CLI can print them as they are.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import fields

import numpy as np

from and_dataset.core.errors import AndError, InputError

SPLITS = ("train", "val", "test")  # a recording's own split, when it has one
# UTF-8 bytes: file systems allow 255 a name, and outputs add up to 55 around it
# (``.<name>.partial``, ``<name>.parquet``)
MAX_NAME = 200


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot name a recording (None: it can). Names become file and folder
    names inside outputs (``points/<name>.parquet``, ``<work>/<name>/``), so a name is one
    path component that cannot climb out of its folder or hide as a build's own file, and
    printable text, since progress lines print it as it is."""
    if not name:
        return "is empty"
    if any(c in name for c in "/\\\0"):
        return "holds a path separator or NUL; a recording name is one folder name"
    if name.startswith("."):
        return "starts with '.' (names beginning so are the toolkit's own files)"
    try:
        size = len(name.encode("utf-8"))
    except UnicodeEncodeError:  # a file name's undecodable bytes (surrogate escapes)
        return "is not valid UTF-8 (a file name's undecodable bytes); rename it"
    if size > MAX_NAME:
        return f"is {size} bytes long in UTF-8, more than {MAX_NAME}; shorten it"
    if not all(c.isprintable() or c == " " for c in name):  # it is printed on lines of its own
        return "holds a control or invisible character (shown escaped); rename it"
    return None


def location_problem(location) -> str | None:
    """Why ``location`` cannot be a recording's location (None: it can; "" is none): what
    ``validate`` accepts in meta/recordings.json, printable text of at most MAX_NAME
    characters that no ``..`` step or leading ``/`` turns into a path out of a folder."""
    text = isinstance(location, str) and all(c.isprintable() for c in location)
    if text and len(location) <= MAX_NAME:
        steps = location.replace("\\", "/").split("/")
        if not location.startswith(("/", "\\")) and ".." not in steps:
            return None
    return (
        f"{location!r:.60} is not a location name (printable text of at most {MAX_NAME} "
        "characters without '..' steps or a leading '/')"
    )


def split_problem(split) -> str | None:
    """Why ``split`` cannot be a recording's own split (None: it can; None is no split)."""
    if split is None or split in SPLITS:
        return None
    return f"must be one of {', '.join(SPLITS)}, got {split!r}"


COUNTS = ("past", "future")  # T1, T2: frames, at least 1 each
CLIP_OPTIONS = {"step_s": "--step", "stride_s": "--stride", "tolerance": "--step-tolerance"}


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def check_clip(clip) -> None:
    """T1, T2 >= 1; every other clip parameter (steps, strides, tolerances) > 0; the step
    tolerance below 1 (a fraction of the step)."""
    for f in fields(clip):
        value = getattr(clip, f.name)
        option = CLIP_OPTIONS.get(f.name, _option(f.name))
        if f.name in COUNTS:
            if int(value) != value or value < 1:
                raise AndError(f"{option} must be at least 1 frame, got {value}")
        elif isinstance(value, int | float) and not value > 0:
            raise AndError(f"{option} must be positive, got {value}")
    if not clip.tolerance < 1:
        raise AndError(f"--step-tolerance must be below 1, got {clip.tolerance}")


def check_split(split) -> None:
    """Held-out share in [0, 1]; no location both in val and in test."""
    if not 0.0 <= split.heldout_fraction <= 1.0:
        raise AndError(f"--heldout-fraction must be in [0, 1], got {split.heldout_fraction}")
    both = sorted(set(split.val_locations) & set(split.test_locations))
    if both:
        raise AndError(f"location {', '.join(both)} given both in --val- and --test-locations")


def check_locations(split, known: Iterable[str], where=None) -> None:
    """Every location named in ``--val/--test-locations`` is one of the recordings'."""
    known = sorted(set(known))
    for option, names in (
        ("--val-locations", split.val_locations),
        ("--test-locations", split.test_locations),
    ):
        unknown = [n for n in names if n not in known]
        if unknown:
            raise InputError(
                f"{option}: unknown location {', '.join(unknown)} "
                f"(known: {', '.join(known) or 'none'})",
                where,
            )


def check_segment(cfg) -> None:
    """Every check of a ``SegmentConfig`` that needs no recording."""
    check_clip(cfg.clip)
    check_split(cfg.split)
    if cfg.shard_bytes < 1:
        raise AndError(f"--shard-mb must be at least 1, got {cfg.shard_bytes >> 20}")


def describe_drops(drops: dict) -> str:
    """``pose_invalid 3, time_gap 1``: drop counts for a person, zeros left out."""
    return ", ".join(f"{k} {v}" for k, v in sorted(drops.items()) if v) or "none"


# A stream's frame counter cannot run faster than this against its capture clock (Aria
# cameras record at most 30 fps; this leaves room for any camera): a frame number far
# ahead of its time (6e8 after 0.1 s) is a damaged file, and would make later stages
# walk every number in between.
MAX_FRAMES_PER_S = 1000.0
MAX_FRAME_INDEX = 2**31 - 1
MAX_T_NS = 2**62  # 146 years of nanoseconds: any capture clock


def check_frame_clock(index, t_ns, source) -> None:
    """Refuse frame numbers and capture times outside their ranges: numbers in
    [0, 2**31), times in [0, 2**62) ns, both increasing, and no gap of more numbers than
    MAX_FRAMES_PER_S frames fit in the time between the two frames."""
    try:
        idx = np.asarray(index, dtype=np.int64)
        t = np.asarray(t_ns, dtype=np.int64)
    except (OverflowError, ValueError, TypeError) as exc:
        raise InputError(f"frame numbers or times are not 64-bit integers ({exc})", source) from exc
    if len(idx) and (idx.min() < 0 or idx.max() > MAX_FRAME_INDEX):
        bad = int(idx[(idx < 0) | (idx > MAX_FRAME_INDEX)][0])
        raise InputError(f"frame number {bad} is outside 0..{MAX_FRAME_INDEX}", source)
    if len(t) and (t.min() < 0 or t.max() > MAX_T_NS):
        bad = int(t[(t < 0) | (t > MAX_T_NS)][0])
        raise InputError(f"capture time {bad} ns is outside 0..{MAX_T_NS} ns", source)
    if len(idx) < 2:
        return
    d_idx, d_t = np.diff(idx), np.diff(t)
    if np.any(d_idx <= 0) or np.any(d_t <= 0):
        return  # the caller says which of the two does not increase
    allowed = np.floor(d_t.astype(np.float64) * 1e-9 * MAX_FRAMES_PER_S) + 1
    fast = np.flatnonzero(d_idx > allowed)
    if len(fast):
        k = int(fast[0])
        raise InputError(
            f"frame number jumps from {int(idx[k])} to {int(idx[k + 1])} in "
            f"{d_t[k] / 1e9:.3g} s, more than {MAX_FRAMES_PER_S:g} frames a second; the "
            "frame numbers are damaged",
            source,
        )
