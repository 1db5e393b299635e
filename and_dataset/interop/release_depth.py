"""The release's metric depth (``<N>_undistorted_<size>_<focal>_depth_metric.npy``, float
metres) as the stored 16-bit PNG, and what the session's notes say about it: the frames
whose map holds no depth, and the pixels beyond the PNG's 65.535 m."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from and_dataset.core.depth_png import DEPTH_MAX_CODE, DEPTH_UNIT_M, depth_codes
from and_dataset.core.errors import InputError
from and_dataset.core.untrusted import load_npy

MAX_STORED_M = DEPTH_MAX_CODE * DEPTH_UNIT_M  # 65.535 m: depths beyond are stored as it


@dataclass(frozen=True)
class DepthRead:
    """One frame's metric depth: ``pixels`` with finite positive depth, ``clipped`` of them
    at or beyond MAX_STORED_M (stored as it)."""

    pixels: int
    clipped: int


def read_metric_depth(path: Path, width: int, height: int) -> tuple[np.ndarray, DepthRead]:
    """The stored codes (``depth_codes``: (H, W) uint16 millimetres, 0 where there is no
    depth) of a ``_depth_metric.npy`` of float32 metres; an integer map (millimetres as
    uint16, say) is refused: the release's depth is metres as float."""
    depth = load_npy(path, ((height, width),))
    if depth.dtype.kind != "f":
        raise InputError(f"depth is {depth.dtype}, metres as float expected", path)
    with np.errstate(invalid="ignore"):
        codes = depth_codes(depth.astype(np.float32))
    clipped = int(np.count_nonzero(codes == DEPTH_MAX_CODE))
    return codes, DepthRead(int(np.count_nonzero(codes)), clipped)


def depth_notes(reads: list[DepthRead | None]) -> list[str]:
    """The session's notes on its depth (``reads``: one per frame, None without a file):
    the frames stored without depth as their map holds none, the share of pixels clipped."""
    notes = []
    empty = sum(r is not None and r.pixels == 0 for r in reads)
    if empty:
        notes.append(
            f"{empty} of {sum(r is not None for r in reads)} metric depth maps hold no finite "
            "positive depth: those frames are stored without depth"
        )
    pixels = sum(r.pixels for r in reads if r is not None)
    clipped = sum(r.clipped for r in reads if r is not None)
    if clipped:
        frames = sum(r is not None and r.clipped > 0 for r in reads)
        notes.append(
            f"{100 * clipped / pixels:.3g}% of the depth pixels (in {frames} "
            f"frame{'s' * (frames > 1)}) are {MAX_STORED_M:g} m or more, stored as "
            f"{MAX_STORED_M:g} m (the most a depth PNG holds)"
        )
    return notes
