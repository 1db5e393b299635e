"""Strict JPEG decoding: a truncated or corrupt JPEG is an error, never a broken image.

OpenCV's decoder prints libjpeg's warnings ("Premature end of JPEG file", "Corrupt JPEG
data") and returns a partly grey image. simplejpeg (libjpeg-turbo's TurboJPEG API) in its
strict mode turns the same conditions into exceptions, decodes with the DCT scaling the
loader needs and gives Pillow's pixels (the same libjpeg-turbo, accurate DCT and fancy
upsampling: tests/test_jpeg.py) in about two thirds of Pillow's time
(``bench/jpeg_decode.py``).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import simplejpeg

from and_dataset.core.errors import InputError


def _format(data: bytes) -> str:
    """The image format Pillow sees in ``data`` (for the message only), or "unknown"."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as im:
            return str(im.format)
    except Exception:  # noqa: BLE001 - any failure here means the format is unknown
        return "unknown"


def _reason(exc: ValueError) -> str:
    text = str(exc).strip()
    if text.startswith("Premature end"):  # libjpeg-turbo's words for a cut-off scan
        return "image file is truncated"
    return text


def _decode(data: bytes, reduce: int, where) -> tuple[np.ndarray, tuple[int, int]]:
    if not data.startswith(b"\xff\xd8"):  # SOI (simplejpeg.is_jpeg wants the end too)
        raise InputError(f"not a JPEG (found {_format(data)})", where)
    try:
        h, w, _, _ = simplejpeg.decode_jpeg_header(data)
        rgb = simplejpeg.decode_jpeg(
            data,
            colorspace="RGB",
            fastdct=False,
            fastupsample=False,
            min_width=w // reduce,
            min_height=h // reduce,
            min_factor=reduce,
            strict=True,
        )
    except ValueError as exc:
        raise InputError(f"JPEG cannot be decoded ({_reason(exc)})", where) from exc
    return rgb, (w, h)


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
