"""Stored depth maps between the stages: read from an ingested recording for the shards,
checked without decoding, and resized for the loader exactly like the frame they belong to.

The encoding itself (16-bit PNG, millimetres, 0 = no depth) is ``and_dataset.core.depth_png``.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from and_dataset.core.depth_png import DEPTH_FILE_COLUMN
from and_dataset.core.errors import InputError

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_header_problem(data: bytes, width: int, height: int) -> str | None:
    """Why ``data`` is not a one-channel 16-bit PNG of ``width`` x ``height`` (from its
    header, without decoding), or None."""
    if data[:8] != _PNG_SIGNATURE or data[12:16] != b"IHDR" or len(data) < 33:
        return "depth is not a PNG"
    w, h, bits, colour = struct.unpack(">IIBB", data[16:26])
    if bits != 16 or colour != 0:
        return f"depth PNG has {bits}-bit colour type {colour}, expected one 16-bit channel"
    if (w, h) != (width, height):
        return f"depth PNG is {w}x{h}, the frame is {width}x{height}"
    return None


def read_depth_files(ing, rows: np.ndarray) -> dict[int, bytes] | None:
    """The stored depth PNG bytes of ``rows`` of an ingested recording (``ing``), row ->
    bytes for the rows that have depth; None when the recording has no depth column.
    A listed file that is missing or not a depth map of the frame's size is refused."""
    if DEPTH_FILE_COLUMN not in ing.column_names:
        return None
    files = ing.column(DEPTH_FILE_COLUMN)
    width, height = int(ing.camera["width"]), int(ing.camera["height"])
    out: dict[int, bytes] = {}
    for i in np.asarray(rows).tolist():
        rel = files[i]
        if rel is None:
            continue
        path = Path(ing.path) / rel
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise InputError(
                f"depth file cannot be read ({exc.strerror}); ingest the recording again", path
            ) from exc
        problem = png_header_problem(data, width, height)
        if problem is not None:
            raise InputError(f"{problem}; ingest the recording again", path)
        out[i] = data
    return out


def nearest_source_index(n_out: int, n_src: int) -> np.ndarray:
    """For each of ``n_out`` output pixels, the source pixel whose area holds its centre.

    The same pixel-centre mapping as the frame's resize (``x_src = (x + 0.5) n_src / n_out
    - 0.5``, the mapping of ``cv2.resize`` and of the JPEG decoder's DCT scaling), sampled at
    the nearest pixel so that no-depth (0) is never blended with depth. A centre exactly
    between two source pixels takes the lower one (as Pillow's and OpenCV's exact nearest
    do); integer arithmetic, so ties are exact."""
    x = np.arange(n_out, dtype=np.int64)
    num = (2 * x + 1) * n_src - 2 * n_out  # 2 n_out (x_src - 0.5): round half down = ceil
    idx = -((-num) // (2 * n_out))
    return np.clip(idx, 0, n_src - 1)


def resize_depth(depth_m: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) depth to (``height``, ``width``) by nearest sampling on the frame's pixel-centre
    mapping (``nearest_source_index``); values are copied, never interpolated."""
    H, W = depth_m.shape
    if (W, H) == (width, height):
        return depth_m
    rows = nearest_source_index(height, H)
    cols = nearest_source_index(width, W)
    return depth_m[rows[:, None], cols[None, :]]
