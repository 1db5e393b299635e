"""blur-vrs on the Aria Gen2 fixture (H.265 RGB 2016x1512): time per stage and the PSNR
that re-encoding leaves outside the blurred boxes, per libx265 setting.

    python bench/blur_vrs_gen2.py [--settings 12:veryfast,8:veryfast,12:ultrafast]

Stage times are wall-clock (one process); the whole call is given in wall and CPU time
(all threads), since a shared machine's wall time says little. Stages, per RGB frame:
the HEVC decode (PyAV) with the RGB conversion, the detector (CenterFace, blur-vrs's
default working size) and the re-encode of a blurred frame (libx265 intra frame, changed
pixels pasted into the decoded YUV); then the whole ``blur_vrs`` call on the fixture with
every RGB frame forced to be re-encoded (a box in each), per frame. PSNR:
projectaria-tools' decode of output against input, outside the boxes.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(os.environ.get("AND_FIXTURES", ROOT.parent / "shared" / "fixtures"))
VRS = FIXTURES / "aria" / "gen2" / "gen2_unit.vrs"
BOX = np.array([[900.0, 450.0, 1170.0, 930.0]])  # one box in every frame


class _BoxEverywhere:
    """A detector that finds one box in every image: every frame is re-encoded."""

    def __init__(self, inner):
        self.inner = inner

    def describe(self) -> dict:
        return {"backend": "fixed box (bench)"}

    def detect(self, images):
        from and_dataset.blur.detector import Detections

        found = self.inner.detect(images)  # the detector's cost stays in the total
        return [
            Detections(BOX.astype(np.float32), np.ones(1, np.float32), ("face",)) for _ in found
        ]


def main() -> None:
    from projectaria_tools.core import data_provider
    from projectaria_tools.core.stream_id import StreamId

    from and_dataset.blur.anonymize import scale_boxes
    from and_dataset.blur.centerface import CenterFaceSpec
    from and_dataset.blur.recording import BlurConfig
    from and_dataset.blur.vrs import blur_vrs
    from and_dataset.blur.vrs_video import VideoConfig, VideoStream
    from and_dataset.core.native_log import capture_native_stderr

    ap = argparse.ArgumentParser()
    ap.add_argument("--settings", default="12:veryfast,8:veryfast,16:veryfast,12:ultrafast")
    args = ap.parse_args()
    import pyvrs

    reader = pyvrs.SyncVRSReader(str(VRS))
    reader.set_stream_image_conversion("214-1", pyvrs.ImageConversion.RAW_BUFFER)
    payloads = [
        bytes(r.image_blocks[0])
        for r in reader.filtered_by_fields(stream_ids={"214-1"}, record_types={"data"})
    ]
    detector = CenterFaceSpec(working_size=1024).build()
    rows = []
    for setting in args.settings.split(","):
        crf, preset = setting.split(":")
        cfg = VideoConfig(float(crf), preset)
        stream = VideoStream("214-1", "H.265", cfg)
        t_dec = t_det = t_enc = 0.0
        for payload in payloads:
            t = time.perf_counter()
            frame, image = stream.decode(payload)
            t_dec += time.perf_counter() - t
            t = time.perf_counter()
            detector.detect([image])
            t_det += time.perf_counter() - t
            changed = np.zeros(image.shape[:2], bool)
            changed[450:930, 900:1170] = True
            t = time.perf_counter()
            stream.reencode(frame, 255 - image, changed)
            t_enc += time.perf_counter() - t
        n = len(payloads)
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "out.vrs"
            t, c = time.perf_counter(), time.process_time()
            blur_vrs(VRS, out, _BoxEverywhere(detector), BlurConfig(), progress=False, video=cfg)
            wall = (time.perf_counter() - t) / n
            cpu = (time.process_time() - c) / n
            with capture_native_stderr():
                a = data_provider.create_vrs_data_provider(str(VRS))
                b = data_provider.create_vrs_data_provider(str(out))
            psnr = []
            for i in range(n):
                x = a.get_image_data_by_index(StreamId("214-1"), i)[0].to_numpy_array()
                y = b.get_image_data_by_index(StreamId("214-1"), i)[0].to_numpy_array()
                inside = np.zeros(x.shape[:2], bool)
                x1, y1, x2, y2 = scale_boxes(BOX, BlurConfig().style.box_scale, *x.shape[:2])[0]
                inside[int(y1) : int(np.ceil(y2)), int(x1) : int(np.ceil(x2))] = True
                mse = ((x.astype(float) - y) ** 2)[~inside].mean()
                psnr.append(10 * np.log10(255**2 / mse))
            size = out.stat().st_size / VRS.stat().st_size
        stages = (1e3 * t_dec / n, 1e3 * t_det / n, 1e3 * t_enc / n)
        rows.append((setting, *stages, 1e3 * wall, 1e3 * cpu, psnr, size))
    print(f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}; {VRS.name}, {n} RGB frames")
    print(
        "crf:preset    decode ms  detect ms  encode ms  blur_vrs wall ms/frame  cpu ms/frame"
        "  PSNR out dB  size"
    )
    for s, dec, det, enc, wall, cpu, psnr, size in rows:
        p = f"{min(psnr):.1f}-{max(psnr):.1f}"
        print(
            f"{s:<12} {dec:10.0f} {det:10.0f} {enc:10.0f} {wall:23.0f} {cpu:13.0f}"
            f"  {p:>11}  {size:.2f}x"
        )


if __name__ == "__main__":
    sys.exit(main())
