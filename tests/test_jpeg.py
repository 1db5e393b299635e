"""Strict JPEG decoding (``and_dataset.core.jpeg``) against Pillow, the independent decoder."""

from __future__ import annotations

import io

import cv2
import numpy as np
import pytest
from PIL import Image

from and_dataset.core.errors import InputError
from and_dataset.core.jpeg import decode_rgb, jpeg_problem

FACE = "faces/one_face.jpg"


def _jpeg(image: Image.Image, **kw) -> bytes:
    buf = io.BytesIO()
    image.save(buf, "JPEG", **kw)
    return buf.getvalue()


@pytest.fixture(scope="module")
def frame(fixtures_dir) -> bytes:
    """A real photo as a stored frame: 512 x 512, quality 90, 4:2:0."""
    rgb = Image.open(fixtures_dir / FACE).convert("RGB").resize((512, 512), Image.BILINEAR)
    return _jpeg(rgb, quality=90)


def _pillow(data: bytes, reduce: int) -> np.ndarray:
    with Image.open(io.BytesIO(data)) as im:
        if reduce > 1:
            im.draft("RGB", (im.size[0] // reduce, im.size[1] // reduce))
        return np.asarray(im.convert("RGB"))


@pytest.mark.parametrize("reduce", [1, 2, 4, 8])
def test_pixels_equal_pillows_at_every_dct_scale(frame, reduce):
    got = decode_rgb(frame, reduce)
    assert got.shape == (512 // reduce, 512 // reduce, 3) and got.dtype == np.uint8
    np.testing.assert_array_equal(got, _pillow(frame, reduce))


def test_grey_and_444_jpegs_decode_to_pillows_rgb(fixtures_dir):
    photo = Image.open(fixtures_dir / FACE).convert("RGB").resize((256, 256), Image.BILINEAR)
    for data in (_jpeg(photo.convert("L"), quality=90), _jpeg(photo, quality=95, subsampling=0)):
        np.testing.assert_array_equal(decode_rgb(data, 2), _pillow(data, 2))


def test_truncated_corrupt_and_other_formats_are_errors_naming_the_frame(frame):
    where = "shard 00003: rec frame 7"
    with pytest.raises(InputError, match="rec frame 7: JPEG cannot be decoded .*truncated"):
        decode_rgb(frame[: len(frame) // 2], 2, where)
    bad = bytearray(frame)
    bad[len(bad) // 2 : len(bad) // 2 + 40] = b"\xff\x12" * 20  # bad markers in the scan
    with pytest.raises(InputError, match="JPEG cannot be decoded"):
        decode_rgb(bytes(bad), 2, where)
    # OpenCV decodes both into a broken image without an error: the reason for strictness
    assert cv2.imdecode(np.frombuffer(bytes(bad), np.uint8), cv2.IMREAD_COLOR) is not None
    png = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))[1].tobytes()
    with pytest.raises(InputError, match="not a JPEG \\(found PNG\\)"):
        decode_rgb(png, 1, where)
    assert "truncated" in jpeg_problem(frame[:-200]) and jpeg_problem(frame) is None
