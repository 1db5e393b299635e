"""Option checks that run before any work: clip sizes, splits, locations, shard sizes.

Messages name the command-line option, so the CLI can print them as they are.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import fields

from and_dataset.core.errors import AndError, InputError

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
