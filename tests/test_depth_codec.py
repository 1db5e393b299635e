"""The stored depth encoding: 16-bit PNG millimetres, read back by an independent decoder."""

import io

import numpy as np
import pytest
from PIL import Image

from and_dataset.core.depth_png import decode_depth_png, encode_depth_png
from and_dataset.core.errors import InputError


def test_depth_png_is_millimetres_that_pillow_reads():
    rng = np.random.default_rng(0)
    depth_m = rng.uniform(0.2, 60.0, (24, 32))
    depth_m[0, 0] = np.nan  # no depth
    depth_m[0, 1] = -1.0  # no depth
    depth_m[0, 2] = 80.0  # beyond the range: saturates
    data = encode_depth_png(depth_m)
    with Image.open(io.BytesIO(data)) as im:
        assert im.format == "PNG"
        codes = np.asarray(im).astype(np.int64)
    assert codes.shape == (24, 32)
    assert codes[0, 0] == 0 and codes[0, 1] == 0 and codes[0, 2] == 65535
    expected = np.rint(depth_m[1:] * 1000)
    assert np.array_equal(codes[1:], expected)
    back = decode_depth_png(data)
    assert back.dtype == np.float32
    # one millimetre step, so the round trip is within half a millimetre
    assert np.abs(back[1:] - depth_m[1:]).max() <= 0.0005 + 1e-6
    assert encode_depth_png(depth_m) == data  # deterministic bytes


def test_depth_png_refuses_other_images(tmp_path):
    buf = io.BytesIO()
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(buf, format="PNG")
    with pytest.raises(InputError, match="16-bit"):
        decode_depth_png(buf.getvalue(), where=tmp_path / "x.png")
    with pytest.raises(InputError, match="not a PNG"):
        decode_depth_png(b"\xff\xd8\xff", where=tmp_path / "x.png")
