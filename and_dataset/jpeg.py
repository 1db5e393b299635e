"""Strict JPEG decoding: a truncated or corrupt JPEG is an error, never a broken image.

OpenCV's decoder prints libjpeg's warnings ("Premature end of JPEG file", "Corrupt JPEG
data") and returns a partly grey image; Pillow turns the same conditions into exceptions.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from and_dataset.errors import InputError


def _decode(data: bytes, reduce: int, where) -> tuple[np.ndarray, tuple[int, int]]:
    try:
        with Image.open(io.BytesIO(data)) as im:
            if im.format != "JPEG":
                raise InputError(f"not a JPEG (found {im.format})", where)
            size = im.size
            if reduce > 1:
                im.draft("RGB", (size[0] // reduce, size[1] // reduce))
            im.load()
            return np.asarray(im if im.mode == "RGB" else im.convert("RGB")), size
    except InputError:
        raise
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as exc:
        raise InputError(f"JPEG cannot be decoded ({str(exc).strip()})", where) from exc


def decode_rgb(data: bytes, reduce: int = 1, where: Path | str | None = None) -> np.ndarray:
    """JPEG bytes to (H / reduce, W / reduce, 3) uint8 RGB; ``reduce`` in 1, 2, 4, 8 uses
    the decoder's DCT scaling. Raises ``InputError`` naming ``where`` on any decode error."""
    rgb, (w, h) = _decode(data, reduce, where)
    if rgb.shape[:2] != (h // reduce, w // reduce):
        raise InputError(
            f"JPEG decoded to {rgb.shape[1]}x{rgb.shape[0]}, expected {w // reduce}x{h // reduce}",
            where,
        )
    return rgb


def jpeg_problem(data: bytes) -> str | None:
    """Why ``data`` is not a cleanly decodable JPEG, or None. Decodes at 1/8 scale: every
    entropy-coded byte is still read, so truncation and corrupt data are found."""
    try:
        _decode(data, 8, None)
    except InputError as exc:
        return str(exc)
    return None
