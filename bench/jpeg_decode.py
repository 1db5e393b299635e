"""Strict JPEG decoding (ours: simplejpeg; Pillow) against OpenCV's, one 512 x 512 frame,
per DCT scale.

The loader decodes with ``and_dataset.core.jpeg.decode_rgb`` (simplejpeg in strict mode: a
truncated or corrupt JPEG raises); Pillow is strict too, OpenCV would print libjpeg's
warning and return a broken image. All three give the same pixels (asserted); this prints
the time of each, interleaved, median of ``--rounds``.

    python bench/jpeg_decode.py [--rounds 30] [--quality 90]
"""

from __future__ import annotations

import argparse
import io
import time

import cv2
import numpy as np
from PIL import Image

from and_dataset.core.jpeg import decode_rgb

FLAGS = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4}


def _pillow(data: bytes, reduce: int) -> np.ndarray:
    with Image.open(io.BytesIO(data)) as im:
        if reduce > 1:
            im.draft("RGB", (im.size[0] // reduce, im.size[1] // reduce))
        return np.asarray(im.convert("RGB"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--quality", type=int, default=90)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    noise = (rng.random((512, 512, 3)) * 255).astype(np.uint8)
    image = cv2.GaussianBlur(noise, (0, 0), 1.5)  # about 70 KB at quality 90, like frames
    jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, args.quality])[1].tobytes()
    buf = np.frombuffer(jpeg, np.uint8)
    print(f"JPEG {len(jpeg)} bytes; ms per decode (median of {args.rounds} rounds of 20)")
    for scale, flag in FLAGS.items():
        ours = decode_rgb(jpeg, scale)
        theirs = cv2.cvtColor(cv2.imdecode(buf, flag), cv2.COLOR_BGR2RGB)
        assert np.array_equal(ours, theirs), "decoders disagree"
        assert np.array_equal(ours, _pillow(jpeg, scale)), "decoders disagree"
        runs = {
            "ours (simplejpeg, strict)": lambda s=scale: decode_rgb(jpeg, s),
            "pillow (strict)": lambda s=scale: _pillow(jpeg, s),
            "opencv": lambda f=flag: cv2.cvtColor(cv2.imdecode(buf, f), cv2.COLOR_BGR2RGB),
        }
        times = {k: [] for k in runs}
        for _ in range(args.rounds):
            for name, run in runs.items():
                t = time.perf_counter()
                for _ in range(20):
                    run()
                times[name].append((time.perf_counter() - t) / 20 * 1e3)
        row = ", ".join(f"{k} {np.median(v):.2f}" for k, v in times.items())
        print(f"1/{scale}: {row}")


if __name__ == "__main__":
    main()
