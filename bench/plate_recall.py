"""Licence-plate recall by width and ms per frame, faces only against faces + plates.

    nice -n 10 python bench/plate_recall.py [--placements 12] [--widths 20,30,40,60,80,120]

The real plate of the fixture photo (``faces/licence_plate.png``, box 73 x 95 px as
platedet finds it at full size) is placed at each plate width W three ways, all at the
stored frame size (512 x 512, f = ``--focal``, upright, undistorted):

* ``scene``: the whole photo scaled so the plate is W px wide, a 512 x 512 window of it
  around the plate (random offsets): the plate on its car, in its street;
* ``aria``: the plate with one plate-size of car around it (a 3W-wide patch) pasted into
  the fixture recordings' RGB frames undistorted to that camera (rooms, no plates);
* ``synth``: the same patch pasted into frames of a synthetic street walk
  (``and-build synth``), ingested to the same camera.

Found: a licence-plate box with IoU >= 0.3 with the plate's box. Also: plate boxes on
the plate-free frames (false positives), and ms per frame on one core (one thread) for
CenterFace alone and CenterFace + platedet, taking turns frame by frame.

``whole graph`` is the plate detector as it ran before the mask branch was cut and the
input sized to the image (``WholeGraph`` below): the export's whole graph on a 640 x 640
letterbox at every scale, its own decode's 8400 candidates, in float32. It runs in the
same turns, on the same placements, so the rows are a before/after measured side by side.
Where the plate detector's ``auto`` precision is bf16, it also runs in float32.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(os.environ.get("AND_FIXTURES", ROOT.parent / "shared" / "fixtures"))
sys.path.insert(0, str(ROOT))

from and_dataset.blur.centerface import (  # noqa: E402
    CenterFaceSpec,
    openvino_core,
    openvino_cpu_config,
)
from and_dataset.blur.plates import (  # noqa: E402
    INPUT_SIZE,
    PAD_VALUE,
    FacesAndPlatesSpec,
    PlateDetector,
    PlateSpec,
    default_plate_model,
)

SIZE = 512
IOU_FOUND = 0.3


def iou(a, b) -> float:
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    area = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1])
    return inter / (area - inter)


def aria_frames(focal: float) -> list[np.ndarray]:
    """Upright undistorted SIZE x SIZE BGR frames of both Gen1 fixture recordings."""
    from projectaria_tools.core import calibration, data_provider
    from projectaria_tools.core.stream_id import StreamId

    frames = []
    for vrs in sorted((FIXTURES / "aria" / "gen1").glob("*.vrs")):
        provider = data_provider.create_vrs_data_provider(str(vrs))
        src = provider.get_device_calibration().get_camera_calib("camera-rgb")
        pin = calibration.get_linear_camera_calibration(
            SIZE, SIZE, focal, "camera-rgb", src.get_transform_device_camera()
        )
        sid = StreamId("214-1")
        for i in range(provider.get_num_data(sid)):
            rgb = provider.get_image_data_by_index(sid, i)[0].to_numpy_array()
            und = np.rot90(calibration.distort_by_calibration(rgb, pin, src), k=3)
            frames.append(cv2.cvtColor(und, cv2.COLOR_RGB2BGR))
    return frames


def synth_frames(focal: float, n: int) -> list[np.ndarray]:
    """``n`` frames of a synthetic street walk, ingested to the SIZE x SIZE camera."""
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.sources.folder import open_synthetic_recording
    from and_dataset.synthetic import SynthOptions, synthesize

    with tempfile.TemporaryDirectory() as tmp:
        opts = SynthOptions(seed=5, duration_s=n * 0.5, image_size=SIZE, frame_stride=10)
        rec = synthesize(Path(tmp) / "rec", opts, progress=False).path
        cfg = IngestConfig(width=SIZE, height=SIZE, focal=focal, every_s=0.0)
        out = ingest_recording(open_synthetic_recording(rec), Path(tmp) / "w", cfg, progress=False)
        files = sorted((out.path / "frames").glob("*.jpg"))
        return [cv2.imread(str(f)) for f in files[:n]]


class WholeGraph(PlateDetector):
    """The export's whole graph (mask branch and its own decode included) on a 640 x 640
    letterbox at every scale, in float32, as ``--plates`` ran it before: the bench's
    baseline. Only the forward pass differs; the passes' NMS is the detector's own."""

    def __init__(self, spec: PlateSpec):  # no cut graph to build: PlateDetector's is unused
        self.spec = spec
        core = openvino_core()
        model = core.read_model(str(default_plate_model()))
        config = openvino_cpu_config("f32", 1)
        self.request = core.compile_model(model, "CPU", config).create_infer_request()

    def raw_head(self, image: np.ndarray, scale: float = 1.0):
        h, w = image.shape[:2]
        r = min(INPUT_SIZE / h, INPUT_SIZE / w) * scale
        nw, nh = int(round(w * r)), int(round(h * r))
        pw, ph = (INPUT_SIZE - nw) / 2, (INPUT_SIZE - nh) / 2
        top, left = int(round(ph - 0.1)), int(round(pw - 0.1))
        canvas = np.full((INPUT_SIZE, INPUT_SIZE, 3), PAD_VALUE, np.uint8)
        canvas[top : top + nh, left : left + nw] = cv2.resize(image, (nw, nh))
        blob = canvas[:, :, ::-1].transpose(2, 0, 1)[None].astype(np.float32) / 255
        head = np.asarray(self.request.infer({0: blob.astype(np.float16)})[0])[0]
        return head[:5].astype(np.float32), r, (pw, ph)  # box and score rows: no mask


def plate_box(photo: np.ndarray) -> np.ndarray:
    (box,) = PlateSpec().build().detect([photo])[0].boxes
    return box


def scene_cases(photo, box, widths, placements, rng):
    """The photo scaled so the plate is W wide, SIZE x SIZE windows around the plate."""
    out = []
    bw = box[2] - box[0]
    for w in widths:
        s = w / bw
        img = cv2.resize(photo, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        b = box * s
        for _ in range(placements):
            # the window holds the whole plate, anywhere in it with 8 px to spare
            lo_x, hi_x = max(0, int(b[2]) + 8 - SIZE), min(int(b[0]) - 8, img.shape[1] - SIZE)
            lo_y, hi_y = max(0, int(b[3]) + 8 - SIZE), min(int(b[1]) - 8, img.shape[0] - SIZE)
            x0 = int(rng.integers(lo_x, max(lo_x, hi_x) + 1))
            y0 = int(rng.integers(lo_y, max(lo_y, hi_y) + 1))
            crop = np.ascontiguousarray(img[y0 : y0 + SIZE, x0 : x0 + SIZE])
            out.append((w, crop, b - np.array([x0, y0, x0, y0])))
    return out


def pasted_cases(frames, photo, box, widths, placements, rng):
    """The plate with one plate-size of car around it, pasted with the plate W wide."""
    x1, y1, x2, y2 = box.round().astype(int)
    bw, bh = x2 - x1, y2 - y1
    patch = photo[y1 - bh : y2 + bh, x1 - bw : x2 + bw]
    out = []
    for w in widths:
        s = w / bw
        small = cv2.resize(
            patch, (round(patch.shape[1] * s), round(patch.shape[0] * s)), cv2.INTER_AREA
        )
        ph, pw = small.shape[:2]
        for k in range(placements):
            frame = frames[k % len(frames)].copy()
            x = int(rng.integers(0, SIZE - pw + 1))
            y = int(rng.integers(0, SIZE - ph + 1))
            frame[y : y + ph, x : x + pw] = small
            plate = np.array([x + bw * s, y + bh * s, x + 2 * bw * s, y + 2 * bh * s])
            out.append((w, frame, plate))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--placements", type=int, default=12)
    ap.add_argument("--widths", default="20,30,40,60,80,120")
    ap.add_argument("--focal", type=float, default=243.0)
    ap.add_argument("--synth-frames", type=int, default=8)
    a = ap.parse_args()
    widths = [int(w) for w in a.widths.split(",")]
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    photo = cv2.imread(str(FIXTURES / "faces" / "licence_plate.png"))
    box = plate_box(photo)
    aria, synth = aria_frames(a.focal), synth_frames(a.focal, a.synth_frames)
    sources = {
        "scene (photo scaled)": scene_cases(photo, box, widths, a.placements, rng),
        "aria (pasted)": pasted_cases(aria, photo, box, widths, a.placements, rng),
        "synth (pasted)": pasted_cases(synth, photo, box, widths, a.placements, rng),
    }
    faces = CenterFaceSpec(threads=1).build()
    both = FacesAndPlatesSpec(CenterFaceSpec(), PlateSpec(), threads=1).build()
    precision = both.plates.runtime_version.rsplit(" ", 1)[-1]  # auto's choice on this CPU
    plates = {f"platedet ({precision})": both.plates}
    if precision != "f32":
        plates["platedet (f32)"] = PlateSpec(precision="f32", threads=1).build()
    plates["platedet, whole graph (f32)"] = WholeGraph(PlateSpec())
    faces.detect([aria[0]])  # warm-up, every input shape compiled
    for detector in plates.values():
        detector.detect([aria[0]])
    seconds = dict.fromkeys(["faces", *plates], 0.0)
    found = {(d, name): dict.fromkeys(widths, 0) for d in plates for name in sources}
    empty = {"aria": aria, "synth": synth}
    frames = 0
    for name, cases in sources.items():
        for w, image, plate in cases:
            t = time.perf_counter()
            faces.detect([image])
            seconds["faces"] += time.perf_counter() - t
            for d, detector in plates.items():
                t = time.perf_counter()
                det = detector.detect([image])[0]
                seconds[d] += time.perf_counter() - t
                found[d, name][w] += any(iou(b, plate) >= IOU_FOUND for b in det.boxes)
            frames += 1
    full = both.plates.detect([photo])[0]
    print(
        f"plate photo at full size (2560 x 1920): {len(full)} plate box(es), "
        f"score {', '.join(f'{s:.3f}' for s in full.scores)}, box {box.round(1).tolist()}"
    )
    print(f"{a.placements} placements per width and source; found = IoU >= {IOU_FOUND}")
    print("| detector | placement | " + " | ".join(f"{w} px" for w in widths) + " |")
    print("|---" * (len(widths) + 2) + "|")
    for d in plates:
        for name in sources:
            cells = " | ".join(f"{found[d, name][w]}/{a.placements}" for w in widths)
            print(f"| {d} | {name} | {cells} |")
    for d, detector in plates.items():
        false_pos = {k: sum(len(x) for x in detector.detect(v)) for k, v in empty.items()}
        print(
            f"{d}: plate boxes on plate-free frames: "
            + ", ".join(f"{k} {v} in {len(empty[k])} frames" for k, v in false_pos.items())
        )
    ms = {k: 1000 * v / frames for k, v in seconds.items()}
    print(
        f"ms per {SIZE} x {SIZE} frame, one thread ({frames} frames, taking turns; "
        f"{both.describe()['runtime']}):"
    )
    print("| detector | ms per frame | against faces alone |")
    print("|---|---|---|")
    print(f"| faces (CenterFace) | {ms['faces']:.1f} | 1 |")
    for d in plates:
        total = ms["faces"] + ms[d]
        print(f"| faces + {d} | {total:.1f} | {total / ms['faces']:.2f}x |")


if __name__ == "__main__":
    main()
