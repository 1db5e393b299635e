"""Per-frame metric depth as stored: a 16-bit grayscale PNG in millimetres.

One encoding everywhere a depth map is kept (ingested recordings' ``depth/NNNNNN.png``,
the shards' ``frames.depth_png`` column, the release's ``_depth_metric.npy`` once
imported): lossless, about a third of the float32 size, and readable by any PNG library.
A value is ``round(depth_m * 1000)``; 0 means no depth (unknown, sky, outside the
fisheye's image); depths of 65.535 m and more are stored as 65535.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from and_dataset.core.errors import InputError
from and_dataset.core.native_log import capture_native_stderr

DEPTH_UNIT_M = 0.001  # one stored step is a millimetre
DEPTH_MAX_CODE = 65535
DEPTH_DIR = "depth"  # in an ingested recording: depth/NNNNNN.png beside frames/NNNNNN.jpg
DEPTH_FILE_COLUMN = "depth_file"  # frames.parquet of an ingested recording (nullable)
DEPTH_SHARD_COLUMN = "depth_png"  # frames table of a shard (nullable binary)


def depth_codes(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) metres (float; NaN, inf, <= 0 for no depth) to uint16 millimetre codes."""
    depth_m = np.asarray(depth_m, dtype=np.float64)
    if depth_m.ndim != 2:
        raise ValueError(f"a depth map is (H, W), got shape {depth_m.shape}")
    good = np.isfinite(depth_m) & (depth_m > 0)
    codes = np.zeros(depth_m.shape, np.uint16)
    codes[good] = np.clip(np.rint(depth_m[good] / DEPTH_UNIT_M), 1, DEPTH_MAX_CODE)
    return codes


def encode_depth_png(depth_m: np.ndarray) -> bytes:
    """(H, W) metres to the stored 16-bit PNG bytes (deterministic for equal input)."""
    return encode_codes_png(depth_codes(depth_m))


def encode_codes_png(codes: np.ndarray) -> bytes:
    """(H, W) uint16 millimetre codes (``depth_codes``) to the stored PNG bytes."""
    ok, buf = cv2.imencode(".png", codes, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise ValueError("depth map could not be encoded as PNG")
    return buf.tobytes()


def decode_depth_png(data: bytes, where: Path | str | None = None) -> np.ndarray:
    """Stored PNG bytes to (H, W) float32 metres, 0 where there is no depth. Raises
    ``InputError`` naming ``where`` (and libpng's reason, kept off the terminal) unless the
    bytes are a one-channel 16-bit PNG."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise InputError("depth is not a PNG", where)
    with capture_native_stderr() as native:  # libpng prints its reason on fd 2
        codes = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if codes is None:
        reason = "; ".join(native.lines("libpng") or native.lines())[:200]
        raise InputError("depth PNG cannot be decoded" + (f" ({reason})" if reason else ""), where)
    if codes.dtype != np.uint16 or codes.ndim != 2:
        raise InputError(
            f"depth PNG is {codes.dtype} with shape {codes.shape}, expected one 16-bit channel",
            where,
        )
    return codes.astype(np.float32) * np.float32(DEPTH_UNIT_M)
