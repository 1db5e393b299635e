"""The LeRobot export's timing: per recording, the step between its stored frames (in its
own frames); for the dataset, one stored frame rate (LeRobot's ``fps``) and one clip window.

A LeRobot window is index arithmetic (``row + round(delta * fps)``), so each episode must
hold its frames one step apart, with none missing inside a clip. The dense step is the gcd
of every stored frame's index difference (a stride of 0.1 s under a 0.3 s step stores every
2nd frame at 20 fps); where some clip would then span a missing frame (a stride of 0.45 s,
clips dropped), the step is the clip's own step, and each phase of it is its own run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from and_dataset.core.errors import InputError
from and_dataset.shards.reader import AndDataset, fixed_to_numpy

SAME_RATE = 0.005  # stored rates this close (relative) are one rate, as whole-number fps are


@dataclass(frozen=True)
class Timing:
    """``fps``: the stored frames' rate, one for all recordings; ``offsets``: a clip's
    frames from its anchor, in stored steps; per recording, ``steps`` (stored-frame step,
    in its frames) and ``rates`` (its frame rate, fps)."""

    fps: float
    offsets: list[int]
    steps: dict[str, int]
    rates: dict[str, float]


def _rate(fi: np.ndarray, t_ns: np.ndarray) -> float | None:
    """Frame rate from sorted stored frames (median time per index), whole when within 0.5 %."""
    if len(fi) < 2:
        return None
    fps = 1e9 / float(np.median(np.diff(t_ns) / np.diff(fi)))
    return float(round(fps)) if abs(fps - round(fps)) < 0.005 * fps else fps


def _fits(fi: np.ndarray, stored: np.ndarray, step: int) -> bool:
    """Whether every clip (rows of ``fi``) spans only stored frames, ``step`` apart."""
    first, last = np.searchsorted(stored, fi[:, 0]), np.searchsorted(stored, fi[:, -1])
    return bool((last - first == (fi[:, -1] - fi[:, 0]) // step).all())


def one(values):
    """The value all of ``values`` share, else None (info.json's dataset-wide fields)."""
    distinct = set(values)
    return distinct.pop() if len(distinct) == 1 else None


def _names(rids: list[str]) -> str:
    return ", ".join(rids[:3]) + (f" and {len(rids) - 3} more" if len(rids) > 3 else "")


def timing(ds: AndDataset, clips: pa.Table) -> Timing:
    """The export's timing from the clips' frame indices and times (the stored frames are
    exactly the clips' frames); refused where the recordings store different rates."""
    fi = fixed_to_numpy(clips["frame_indices"], (ds.T,)).astype(np.int64)
    t = fixed_to_numpy(clips["t_ns"], (ds.T,)).astype(np.int64)
    rids = np.asarray(clips["recording_id"].to_pylist(), dtype=object)
    rel = fi - fi[:, ds.past - 1 : ds.past]
    per: dict[str, tuple] = {}  # rid: (clip step, dense step, rate, fits densely)
    for rid in dict.fromkeys(rids.tolist()):
        rows = rids == rid
        if not (rel[rows] == rel[rows][0]).all():
            raise InputError(f"clips of {rid} have different frame offsets", ds.root)
        stored, first = np.unique(fi[rows], return_index=True)
        clip_step = math.gcd(*np.abs(rel[rows][0]).tolist())  # 0 for one-frame clips
        dense = math.gcd(clip_step, *np.diff(stored).tolist()) or 1
        rate = _rate(stored, t[rows].ravel()[first]) or float(ds.recordings[rid]["fps"])
        per[rid] = (clip_step or dense, dense, rate, _fits(fi[rows], stored, dense))
    # one step rule for all: dense where every recording fits it with one subdivision
    dense = len({c // d for c, d, _, _ in per.values()}) == 1 and all(f for *_, f in per.values())
    steps = {rid: d if dense else c for rid, (c, d, _, _) in per.items()}
    rates = {rid: v[2] for rid, v in per.items()}
    stored_fps = {rid: rates[rid] / steps[rid] for rid in per}
    fps = next(iter(stored_fps.values()))
    if any(abs(f - fps) > SAME_RATE * fps for f in stored_fps.values()):
        groups: dict[str, list[str]] = {}
        for rid, f in stored_fps.items():
            groups.setdefault(f"{f:.4g} fps", []).append(rid)
        listed = "; ".join(f"{_names(r)} at {rate}" for rate, r in groups.items())
        raise InputError(
            f"the recordings store frames at different rates ({listed}); a LeRobot dataset "
            "has one fps: export each rate as its own dataset",
            ds.root,
        )
    windows = {rid: tuple(int(x) // steps[rid] for x in rel[rids == rid][0]) for rid in per}
    offsets = next(iter(windows.values()))
    if other := next((rid for rid, w in windows.items() if w != offsets), None):
        raise InputError(  # a merged or edited dataset: no one window gives every clip
            f"clips of {other} span other stored frames ({list(windows[other])}) than those "
            f"of {next(iter(windows))} ({list(offsets)}); cannot export one window",
            ds.root,
        )
    return Timing(fps, list(offsets), steps, rates)
