"""CenterFace recall, boxes and speed per runtime and precision, side by side.

    python bench/face_recall.py [--placements 24] [--widths 10,12,14,16,20,24,32]
                                [--runtimes onnxruntime,openvino-f32,openvino-bf16]
                                [--streets 2] [--street-seconds 30]

A runtime may name its own model file and score threshold:
``openvino-f32:centerface_int8.onnx@0.083`` (a model made by
``python -m and_dataset.blur.quantize``, which prints the threshold at which it finds every
face float32 finds on its calibration frames), and its working size: ``openvino~384``
runs the frame's own pass at 384 px (the default 512: the stored frame as it is; a larger
size also runs at 512, as frames are never enlarged for it), given after any ``@``. A
trailing ``+zoom`` or ``+nozoom`` turns the zoom check (``and_dataset.blur.zoom_check``, at
its defaults) on or off, ``+zoom-nomirror`` runs it without its mirrored look; without any
the detector's default holds.

The EgoBlur demo face (the fixture photo, cropped to CenterFace's own box) is pasted at
each width into the fixture recordings' RGB frames undistorted to 512 x 512 pinhole
(f = 243, ingest's default), ``--placements`` random positions per width, the same
for every runtime. A face counts as found when a detection overlaps the pasted patch with
IoU >= 0.3. Also printed: detections on the frames with nobody in them, the largest box
and score differences against onnxruntime float32 (the reference) on the frames where
both find the same number of boxes, and ms per frame on one core (one thread, working
size 512, one image per pass; the runtimes take turns frame by frame, so a busy machine
slows them alike).

Then recall in context against exact ground truth: ``--streets`` synthetic street walks
(seeds 1, 2, ...; the demo's is seed 0), ``--street-seconds`` each, every 6th frame
rendered and ingested as ``and-build demo`` does; every stored frame goes through every
runtime, and each face the ground truth shows (``and_dataset.run.face_recall``: its box
in the stored frame, occlusion included, and its yaw) counts as found on a detection
with IoU >= 0.3. One table per runtime, by face width and yaw, the share found of
faces >= 16 px wide turned <= 90 degrees from the camera (the demo's recall line), and the
boxes that overlap no face the frame shows (IoU < 0.1 with each: blur where no face is).
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from blur import face_patch, fixture_frames  # noqa: E402

from and_dataset.blur.centerface import CenterFaceSpec  # noqa: E402
from and_dataset.blur.zoom_check import ZoomCheck  # noqa: E402
from and_dataset.run import face_recall as gt  # noqa: E402

IOU_FOUND = 0.3
STRAY_IOU = 0.1  # a street detection overlapping no shown face less than this: a stray box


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


def split_working(name: str) -> tuple[str, str]:
    """``(name, working size)`` of a runtime name ending in ``~N`` (``""``: none given); a
    model path may hold a ``~`` (``~/models/x.onnx``), only a last ``~`` and digits count."""
    m = re.search(r"~(\d+)$", name)
    return (name[: m.start()], m[1]) if m else (name, "")


def spec_of(name: str) -> CenterFaceSpec:
    """``runtime[-precision][:MODEL][@THRESHOLD][~WORKING_SIZE]``, e.g.
    ``openvino-f32:centerface_int8.onnx@0.083`` (the score threshold: 0.2 if not given;
    the working size: 512), then ``+zoom`` / ``+zoom-nomirror`` / ``+nozoom`` where given."""
    name, _, zoom = name.partition("+")
    name, working = split_working(name)
    checks = {  # made when chosen: an older checkout's ZoomCheck has no mirror
        "": lambda: CenterFaceSpec.zoom_check,
        "zoom": ZoomCheck,
        "zoom-nomirror": lambda: ZoomCheck(mirror=False),
        "nozoom": lambda: None,
    }
    if zoom not in checks:
        raise SystemExit(f"--runtimes: {zoom!r} after '+' is not zoom, zoom-nomirror or nozoom")
    name, _, threshold = name.partition("@")
    name, _, model = name.partition(":")
    runtime, _, precision = name.partition("-")
    return CenterFaceSpec(
        model=Path(model) if model else None,
        runtime=runtime,
        precision=precision or "auto",
        threads=1,
        score_threshold=float(threshold) if threshold else CenterFaceSpec.score_threshold,
        zoom_check=checks[zoom](),
        working_size=int(working) if working else CenterFaceSpec.working_size,
    )


def label_of(name: str, detector) -> str:
    """The runtime as the blur log names it, the model file and threshold where given, and
    the zoom check's state."""
    name, zoom = name.partition("+")[0], detector.describe()["zoom_check"]
    name, working = split_working(name)
    name, _, threshold = name.partition("@")
    model = name.partition(":")[2]
    label = detector.describe()["runtime"] + (f" ({Path(model).name})" if model else "")
    zoom_label = ", zoom check" + ("" if zoom.get("mirror") else " (no mirror)") if zoom else ""
    label += f" at {threshold}" if threshold else ""
    return label + (f", working size {working}" if working else "") + zoom_label


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--placements", type=int, default=24)
    ap.add_argument("--widths", default="10,12,14,16,20,24,32")
    ap.add_argument("--runtimes", default="onnxruntime,openvino-f32,openvino-bf16")
    ap.add_argument("--streets", type=int, default=2, help="synthetic walks (0: none)")
    ap.add_argument("--street-seconds", type=float, default=30.0)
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
    streets = synthetic_streets(a.streets, a.street_seconds)
    street_images = [bgr for frames, _ in streets for _, bgr in frames]
    images = [frame for _, frame, _ in cases] + base + street_images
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
        empty = sum(len(d) for d in dets[n][len(cases) : len(cases) + len(base)])
        same = [
            (r, d) for r, d in zip(dets[ref], dets[n], strict=True) if len(r) == len(d) and len(r)
        ]
        box = max((np.abs(_sorted(r).boxes - _sorted(d).boxes).max() for r, d in same), default=0)
        score = max(
            (np.abs(_sorted(r).scores - _sorted(d).scores).max() for r, d in same), default=0
        )
        cells = " | ".join(f"{found[n][w]}/{a.placements}" for w in widths)
        version = label_of(n, detectors[n])
        ms = 1000 * seconds[n] / len(images)
        print(f"| {version} | {cells} | {empty} | {box:.2f} | {score:.3f} | {ms:.1f} |")
    if streets:
        street_tables(streets, {n: dets[n][len(cases) + len(base) :] for n in names}, detectors)


def synthetic_streets(n: int, seconds: float):
    """``n`` synthetic walks (seeds 1..n), each ``([(frame index, stored BGR frame)], faces)``."""
    from and_dataset.blur.quantize import street_walks

    out = []
    for rec, ing, stored in street_walks(range(1, n + 1), seconds):
        frames = [
            (int(stored.frame_index[i]), cv2.cvtColor(stored.image(i), cv2.COLOR_RGB2BGR))
            for i in range(len(stored))
        ]
        out.append((frames, gt.synthetic_faces(rec, ing)))
    return out


def street_tables(streets, dets: dict, detectors: dict) -> None:
    """Recall by face width and yaw against the streets' ground truth, per runtime."""
    n_frames = sum(len(frames) for frames, _ in streets)
    n_faces = sum(len(faces) for _, faces in streets)
    print(f"\nsynthetic streets: {len(streets)} walks, {n_frames} stored frames, {n_faces} faces")
    for n, found_dets in dets.items():
        faces, hit, k, stray, total = [], [], 0, 0, 0
        for frames, street_faces in streets:
            boxes = {}
            for index, _ in frames:
                boxes[index] = [b.tolist() for b in found_dets[k].boxes]
                k += 1
            faces += street_faces
            hit.append(gt.found(street_faces, boxes))
            shown: dict[int, list] = {}
            for f in street_faces:
                shown.setdefault(f.frame_index, []).append(f.box)
            for index, frame_boxes in boxes.items():  # boxes on no face the frame shows
                total += len(frame_boxes)
                on = shown.get(index, [])
                stray += sum(all(gt.iou(b, f) < STRAY_IOU for f in on) for b in frame_boxes)
        hit = np.concatenate(hit) if hit else np.zeros(0, bool)
        big = np.array([f.counted for f in faces], dtype=bool)
        share = 100 * hit[big].mean() if big.any() else float("nan")
        version = label_of(n, detectors[n])
        found_big = f"{hit[big].sum()}/{big.sum()} ({share:.1f} %)"
        print(f"\n{version}: faces >= {gt.MIN_WIDTH_PX} px, yaw <= 90 deg found {found_big}")
        print(f"boxes on no face the frame shows (any size or yaw): {stray} of {total}")
        print("\n".join(gt.recall_table(faces, hit)))


def _sorted(d):
    """Detections in a fixed order (by x1, then y1), to compare two runtimes' lists."""
    order = np.lexsort((d.boxes[:, 1], d.boxes[:, 0]))
    return type(d)(d.boxes[order], d.scores[order], tuple(d.labels[i] for i in order))


if __name__ == "__main__":
    main()
