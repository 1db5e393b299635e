"""Blur speed on 512x512 ingested frames: detection + blur + JPEG re-encode + log, per core.

    python bench/blur.py [--frames 96] [--runtimes onnxruntime,opencv] [--working-sizes 512]
                         [--configs 1x1,2x1,1x2]

Frames are the fixture recordings' RGB frames undistorted to 512x512 pinhole (as ingest
stores them), with the EgoBlur demo face pasted into every second one at 40-90 px. Each
configuration runs ``and-build blur``'s code path (``blur_recording``) on a fresh copy;
worker start-up (process spawn, model load) is excluded by a warm-up batch. Workers run
one OpenCV thread each, so "per core" is frames/s divided by workers x threads.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(os.environ.get("AND_FIXTURES", ROOT.parent / "shared" / "fixtures"))

from and_dataset.blur.centerface import CenterFaceSpec  # noqa: E402
from and_dataset.blur.engine import Engine  # noqa: E402
from and_dataset.blur.recording import BlurConfig, blur_recording  # noqa: E402


def fixture_frames() -> list[np.ndarray]:
    """Upright undistorted BGR frames of both fixture VRS files, at ingest's default output
    camera (512 x 512, f = 243)."""
    from projectaria_tools.core import calibration, data_provider
    from projectaria_tools.core.stream_id import StreamId

    from and_dataset.ingest.recording import IngestConfig

    out = IngestConfig()
    frames = []
    for vrs in sorted((FIXTURES / "aria" / "gen1").glob("*.vrs")):
        provider = data_provider.create_vrs_data_provider(str(vrs))
        src = provider.get_device_calibration().get_camera_calib("camera-rgb")
        pin = calibration.get_linear_camera_calibration(
            out.width, out.height, out.focal, "camera-rgb", src.get_transform_device_camera()
        )
        sid = StreamId("214-1")
        for i in range(provider.get_num_data(sid)):
            rgb = provider.get_image_data_by_index(sid, i)[0].to_numpy_array()
            und = np.rot90(calibration.distort_by_calibration(rgb, pin, src), k=3)
            frames.append(cv2.cvtColor(und, cv2.COLOR_RGB2BGR))
    return frames


def face_patch() -> np.ndarray:
    photo = cv2.imread(str(FIXTURES / "faces" / "one_face.jpg"))
    (box,) = CenterFaceSpec().build().detect([photo])[0].boxes
    x1, y1, x2, y2 = box.round().astype(int)
    return photo[y1:y2, x1:x2]


def write_recording(folder: Path, frames: list[np.ndarray]) -> None:
    (folder / "frames").mkdir(parents=True)
    files = [f"frames/{i:06d}.jpg" for i in range(len(frames))]
    for f, frame in zip(files, frames, strict=True):
        cv2.imwrite(str(folder / f), frame, [cv2.IMWRITE_JPEG_QUALITY, 90])
    pq.write_table(
        pa.table(
            {
                "frame_index": pa.array(range(len(frames)), pa.int64()),
                "t_ns": pa.array([i * 50_000_000 for i in range(len(frames))], pa.int64()),
                "file": files,
                "pose_valid": [True] * len(frames),
            }
        ),
        folder / "frames.parquet",
    )
    (folder / "manifest.json").write_text(json.dumps({"name": folder.name, "complete": True}))


def make_frames(n: int) -> list[np.ndarray]:
    base, patch, rng = fixture_frames(), face_patch(), np.random.default_rng(0)
    frames = []
    for i in range(n):
        frame = base[i % len(base)].copy()
        if i % 2 == 0:
            w = int(rng.integers(40, 90))
            h = round(w * patch.shape[0] / patch.shape[1])
            x, y = int(rng.integers(0, 512 - w)), int(rng.integers(0, 512 - h))
            frame[y : y + h, x : x + w] = cv2.resize(patch, (w, h), interpolation=cv2.INTER_AREA)
        frames.append(frame)
    return frames


def run(template: Path, tmp: Path, runtime: str, working_size: int, workers: int, threads: int):
    spec = CenterFaceSpec(working_size=working_size, threads=threads, runtime=runtime)
    cfg = BlurConfig()
    with Engine(spec, workers=workers) as engine:
        tag = f"{runtime}_{working_size}_{workers}_{threads}"
        warm = tmp / f"warm_{tag}" / "rec"
        shutil.copytree(template.parent / "warm", warm)
        blur_recording(warm, engine, cfg, progress=False)
        target = tmp / f"run_{tag}" / "rec"
        shutil.copytree(template, target)
        start = time.perf_counter()
        result = blur_recording(target, engine, cfg, progress=False)
        seconds = time.perf_counter() - start
    return result, seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=96)
    parser.add_argument("--runtimes", default="onnxruntime,opencv")
    parser.add_argument("--working-sizes", default="512")
    parser.add_argument(
        "--configs", default="1x1,2x1,1x2", help="workers x threads-per-worker, comma separated"
    )
    args = parser.parse_args()
    if not FIXTURES.is_dir():
        sys.exit(f"fixtures not found at {FIXTURES} (set AND_FIXTURES)")
    frames = make_frames(args.frames)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        template = tmp / "template" / "rec"
        write_recording(template, frames)
        write_recording(tmp / "template" / "warm", frames[:4])
        print(
            f"{args.frames} frames 512x512 ({(args.frames + 1) // 2} with a pasted face), "
            f"CenterFace, {os.cpu_count()} cores\n"
        )
        print(
            "| runtime | working size | workers x threads | frames with faces found | s "
            "| frames/s | frames/s per core |"
        )
        print("| --- | --- | --- | --- | --- | --- | --- |")
        for runtime in args.runtimes.split(","):
            for working_size in [int(v) for v in args.working_sizes.split(",")]:
                for config in args.configs.split(","):
                    workers, threads = (int(v) for v in config.split("x"))
                    result, seconds = run(template, tmp, runtime, working_size, workers, threads)
                    fps = result.checked / seconds
                    print(
                        f"| {runtime} | {working_size} | {workers} x {threads} | "
                        f"{result.frames_with_detections} | {seconds:.2f} | {fps:.1f} | "
                        f"{fps / (workers * threads):.1f} |",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
