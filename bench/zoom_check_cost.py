"""What CenterFace's passes cost on a folder of stored frames, by input size.

    python bench/zoom_check_cost.py FRAMES_DIR [--precision auto]

FRAMES_DIR holds stored (undistorted, unblurred) JPEG frames, e.g. an ingested
recording's ``frames/``: ``and-build ingest --folder REC -o WORK`` (no ``--blur``) on the
walk that ``bench/build.py --cache DIR`` renders (``DIR/walk_30s_1408px``). Every frame is
detected once with CenterFace's defaults (the zoom check on), one thread, after one frame
of warm-up; every network pass is counted by its input size: the frame's own pass
(512 x 512 at the default camera), the zoom check's crops (160 x 160 for candidates under
40 px) and its whole mirrored frames. Prints passes per frame and CPU ms per pass and per
frame for each size, and the zoom check's candidates: how many, how wide, how many it
confirms (OpenVINO compiles a size on its first pass, which counts here for sizes
the warm-up frame did not meet).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import sys
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

import and_dataset.blur.centerface as centerface  # noqa: E402
from and_dataset.blur.centerface import CenterFaceSpec  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("frames", type=Path, help="a folder of stored JPEG frames")
    ap.add_argument("--precision", default="auto", help="auto (default), f32 or bf16")
    a = ap.parse_args()
    files = sorted(a.frames.glob("*.jpg"))
    if not files:
        sys.exit(f"bench/zoom_check_cost.py: {a.frames}: no .jpg frames")
    cv2.setNumThreads(1)
    detector = dataclasses.replace(CenterFaceSpec(), threads=1, precision=a.precision).build()
    calls: collections.Counter = collections.Counter()
    cpu: collections.Counter = collections.Counter()
    forward = detector._forward

    def counted(blob):
        start = time.process_time()
        out = forward(blob)
        cpu[blob.shape[2:]] += time.process_time() - start
        calls[blob.shape[2:]] += 1
        return out

    detector._forward = counted
    widths: list[float] = []
    confirmed = [0]
    confirm = centerface.confirm

    def noted(image, found, threshold, check, *passes):
        """The zoom check as it runs, its candidates' widths and how many it confirms."""
        doubtful = found.scores < threshold
        kept = confirm(image, found, threshold, check, *passes)
        boxes = found.boxes[doubtful]
        widths.extend(np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]))
        confirmed[0] += len(kept) - int((~doubtful).sum())
        return kept

    centerface.confirm = noted
    images = [cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB) for f in files]
    detector.detect(images[:1])  # warm-up: the frame's size compiled
    calls.clear()
    cpu.clear()
    widths.clear()
    confirmed[0] = 0
    start = time.process_time()
    for image in images:
        detector.detect([image])
    total = time.process_time() - start
    n = len(images)
    print(f"{n} frames, {detector.runtime_version}: detection {1000 * total / n:.2f} ms a frame")
    if widths:
        p10, p50, p90 = np.percentile(widths, [10, 50, 90])
        print(
            f"zoom check: {len(widths) / n:.2f} candidates a frame (widths {p10:.0f} / {p50:.0f} "
            f"/ {p90:.0f} px at the 10th / 50th / 90th percentile), {confirmed[0]} of "
            f"{len(widths)} confirmed"
        )
    print("| input (h, w) | passes a frame | ms a pass | ms a frame |")
    print("|---|---|---|---|")
    for size in sorted(calls, key=lambda s: -cpu[s]):
        print(
            f"| {size[0]} x {size[1]} | {calls[size] / n:.2f} | "
            f"{1000 * cpu[size] / calls[size]:.2f} | {1000 * cpu[size] / n:.2f} |"
        )


if __name__ == "__main__":
    main()
