"""CenterFace recall, boxes and speed per runtime and precision, side by side.

    python bench/face_recall.py [--placements 24] [--widths 10,12,14,16,20,24,32]
                                [--runtimes onnxruntime,openvino-f32,openvino-bf16]

The EgoBlur demo face (the fixture photo, cropped to CenterFace's own box) is pasted at
each width into the fixture recordings' RGB frames undistorted to 512 x 512 pinhole
(f = 150, as ingest stores them), ``--placements`` random positions per width, the same
for every runtime. A face counts as found when a detection overlaps the pasted patch with
IoU >= 0.3. Also printed: detections on the frames with nobody in them, the largest box
and score differences against onnxruntime float32 (the reference) on the frames where
both find the same number of boxes, and ms per frame on one core (one thread, working
size 512, one image per pass; the runtimes take turns frame by frame, so a busy machine
slows them alike).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from blur import face_patch, fixture_frames  # noqa: E402

from and_dataset.blur.centerface import CenterFaceSpec  # noqa: E402

IOU_FOUND = 0.3


def iou(a, b) -> float:
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    area = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1])
    return inter / (area - inter)


def pasted(frames, patch, widths, placements, seed=0):
    """``(width, frame, patch box)`` for every width and placement (one RNG for all)."""
    rng, out = np.random.default_rng(seed), []
    for w in widths:
        h = round(w * patch.shape[0] / patch.shape[1])
        small = cv2.resize(patch, (w, h), interpolation=cv2.INTER_AREA)
        for k in range(placements):
            frame = frames[k % len(frames)].copy()
            x, y = int(rng.integers(8, 504 - w)), int(rng.integers(8, 504 - h))
            frame[y : y + h, x : x + w] = small
            out.append((w, frame, (x, y, x + w, y + h)))
    return out


def spec_of(name: str) -> CenterFaceSpec:
    runtime, _, precision = name.partition("-")
    return CenterFaceSpec(runtime=runtime, precision=precision or "auto", threads=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--placements", type=int, default=24)
    ap.add_argument("--widths", default="10,12,14,16,20,24,32")
    ap.add_argument("--runtimes", default="onnxruntime,openvino-f32,openvino-bf16")
    a = ap.parse_args()
    widths = [int(w) for w in a.widths.split(",")]
    names = a.runtimes.split(",")
    cv2.setNumThreads(1)
    base = fixture_frames()
    cases = pasted(base, face_patch(), widths, a.placements)
    detectors = {n: spec_of(n).build() for n in names}
    for d in detectors.values():  # warm-up: first passes compile and allocate
        d.detect([base[0]])
    found = {n: {w: 0 for w in widths} for n in names}
    dets = {n: [] for n in names}
    seconds = dict.fromkeys(names, 0.0)
    images = [frame for _, frame, _ in cases] + base
    for image in images:
        for n, d in detectors.items():
            t = time.perf_counter()
            dets[n].append(d.detect([image])[0])
            seconds[n] += time.perf_counter() - t
    for n in names:
        for (w, _, box), det in zip(cases, dets[n], strict=False):
            found[n][w] += any(iou(b, box) >= IOU_FOUND for b in det.boxes)
    ref = names[0]
    print(f"{len(base)} fixture frames, {a.placements} placements per width; reference {ref}")
    head = " | ".join(f"{w} px" for w in widths)
    print(f"| runtime | {head} | on empty frames | max box diff px | max score diff | ms/frame |")
    print("|---" * (len(widths) + 5) + "|")
    for n in names:
        empty = sum(len(d) for d in dets[n][len(cases) :])
        same = [
            (r, d) for r, d in zip(dets[ref], dets[n], strict=True) if len(r) == len(d) and len(r)
        ]
        box = max((np.abs(_sorted(r).boxes - _sorted(d).boxes).max() for r, d in same), default=0)
        score = max(
            (np.abs(_sorted(r).scores - _sorted(d).scores).max() for r, d in same), default=0
        )
        cells = " | ".join(f"{found[n][w]}/{a.placements}" for w in widths)
        version = detectors[n].describe()["runtime"]
        ms = 1000 * seconds[n] / len(images)
        print(f"| {version} | {cells} | {empty} | {box:.2f} | {score:.3f} | {ms:.1f} |")


def _sorted(d):
    """Detections in a fixed order (by x1, then y1), to compare two runtimes' lists."""
    order = np.lexsort((d.boxes[:, 1], d.boxes[:, 0]))
    return type(d)(d.boxes[order], d.scores[order], tuple(d.labels[i] for i in order))


if __name__ == "__main__":
    main()
