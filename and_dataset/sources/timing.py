"""Clip timing in seconds: a recording's measured frame rate and the frames per clip step.

The paper's clips step 0.3 s between frames (6 frames at 20 fps). A recording at another
rate takes the whole number of frames closest to the step (9 at 30 fps, 3 at 10 fps); a
rate whose nearest whole number misses the step by more than ``tolerance`` (a fraction
of the step, either way) is refused, e.g. 15 fps with 0.3 s (4 or 5 frames: 0.267 or
0.333 s, 11 % off).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from and_dataset.core.errors import InputError

STEP_S = 0.3  # time between clip frames (paper: 8 + 8 frames over 4.5 s)
TOLERANCE = 0.1  # accepted step error, fraction of the step (both directions)


def measure_fps(t_ns: np.ndarray, indices: np.ndarray, path: Path | str | None = None) -> float:
    """Frames per second of a stream: median time per stream index over the frames held."""
    t_ns, indices = np.asarray(t_ns, np.int64), np.asarray(indices, np.int64)
    if len(t_ns) < 2:
        raise InputError("at least 2 frames are needed to measure the frame rate", path)
    period_ns = np.median(np.diff(t_ns) / np.diff(indices))
    if not period_ns > 0:
        raise InputError("frame times do not increase; cannot measure the frame rate", path)
    return float(1e9 / period_ns)


@dataclass(frozen=True)
class StepFrames:
    """A time step as a whole number of frames of one recording."""

    frames: int
    fps: float

    @property
    def seconds(self) -> float:
        return self.frames / self.fps


def step_frames(
    fps: float,
    step_s: float,
    tolerance: float = TOLERANCE,
    what: str = "clip step",
    path: Path | str | None = None,
) -> StepFrames:
    """The whole number of frames nearest ``step_s`` at ``fps``; refused when it is off
    by more than ``tolerance`` x ``step_s``."""
    if not step_s > 0:
        raise InputError(f"the {what} must be positive, got {step_s} s", path)
    below = int(np.floor(step_s * fps))
    options = [n for n in (below, below + 1) if n >= 1]
    n = min(options, key=lambda k: abs(k / fps - step_s))
    if abs(n / fps - step_s) > tolerance * step_s + 1e-12:
        took = " or ".join(f"{k} frames take {k / fps:.3f} s" for k in options)
        raise InputError(
            f"frame rate {fps:.2f} fps cannot make a {what} of {step_s:g} s within "
            f"{tolerance:.0%} ({took})",
            path,
        )
    return StepFrames(n, fps)


def thin_mask(
    indices: np.ndarray,
    t_ns: np.ndarray,
    step_s: float,
    tolerance: float = TOLERANCE,
    path: Path | str | None = None,
) -> np.ndarray:
    """(N,) bool: the frames a clip step of ``step_s`` uses (stream index a multiple of the
    step in frames); ``step_s == 0`` keeps every frame."""
    indices = np.asarray(indices, np.int64)
    if step_s == 0:
        return np.ones(len(indices), bool)
    step = step_frames(measure_fps(t_ns, indices, path), step_s, tolerance, "frame step", path)
    return indices % step.frames == 0
