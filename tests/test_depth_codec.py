"""The stored depth encoding: 16-bit PNG millimetres, read back by an independent decoder."""

import io
import os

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


def _bad_filter_png() -> bytes:
    """A 16-bit PNG whose first row has filter type 9 (libpng: "bad adaptive filter value"),
    CRCs intact, so only the decoder notices."""
    import struct
    import zlib

    png = encode_depth_png(np.ones((8, 8)))
    i = png.index(b"IDAT")
    (n,) = struct.unpack(">I", png[i - 4 : i])
    raw = bytearray(zlib.decompress(png[i + 4 : i + 4 + n]))
    raw[0] = 9
    chunk = b"IDAT" + zlib.compress(bytes(raw))
    return (
        png[: i - 4]
        + struct.pack(">I", len(chunk) - 4)
        + chunk
        + struct.pack(">I", zlib.crc32(chunk))
        + png[i + 4 + n + 4 :]
    )


def test_damaged_depth_png_names_libpngs_reason_and_prints_nothing(capfd):
    data = _bad_filter_png()
    with pytest.raises(OSError):  # an independent decoder refuses it too
        with Image.open(io.BytesIO(data)) as im:
            im.load()
    with pytest.raises(InputError) as e:
        decode_depth_png(data, where="shards/00000.frames.parquet: rec frame 0")
    assert str(e.value) == (
        "shards/00000.frames.parquet: rec frame 0: depth PNG cannot be decoded "
        "(libpng error: bad adaptive filter value)"
    )
    out, err = capfd.readouterr()
    assert (out, err) == ("", "")


def test_depth_pngs_decoded_in_threads_leave_stderr_working(capfd):
    """Each decode captures fd 2; captures in several threads at once must not leave fd 2
    pointing at one of their temporary files."""
    from concurrent.futures import ThreadPoolExecutor

    bad = _bad_filter_png()

    def decode(_):
        with pytest.raises(InputError, match="bad adaptive filter value"):
            decode_depth_png(bad)

    with ThreadPoolExecutor(8) as pool:
        list(pool.map(decode, range(400)))
    os.write(2, b"still here\n")
    assert capfd.readouterr().err == "still here\n"
