"""Ingest speed on the fixture VRS files, side by side in one run.

Prints frames/s for (a) decode only, (b) decode + projectaria-tools distort_by_calibration
(+ rot90), (c) our ingest (decode, undistort, JPEG encode, write) in one process and
with two frame-worker processes (the frame loop, worker start-up included, and the whole
call with MPS reading and point filtering), and the undistortion step alone against
distort_by_calibration alone.

    python bench/ingest.py [--repeat 40] [--size 512]

The fixture VRS files hold 8 and 4 frames; each is decoded ``--repeat`` times so the
timings are not dominated by start-up. (c) pairs each VRS with the real MPS sample
re-timed to its frame times (tests/conftest.py), as the tests do.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from projectaria_tools.core import calibration

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from and_dataset.geometry.camera import Fisheye624, Pinhole, UndistortMap  # noqa: E402
from and_dataset.ingest import frame_pipeline  # noqa: E402
from and_dataset.ingest.recording import IngestConfig, ingest_recording  # noqa: E402
from and_dataset.sources.vrs_mps import VrsFrames, open_vrs_recording  # noqa: E402


class RepeatedFrames:
    """The VRS frames decoded ``repeat`` times over (real decodes), at 20 fps times."""

    def __init__(self, frames: VrsFrames, repeat: int):
        self.inner = frames
        self.calibration = frames.calibration
        self.device_T_cpf = frames.device_T_cpf
        self.size = frames.size
        self.path = frames.path
        n = len(frames) * repeat
        self.t_ns = frames.t_ns[0] + np.arange(n, dtype=np.int64) * 50_000_000
        self.indices = np.arange(n, dtype=np.int64)
        self.stream_length = n

    def __len__(self):
        return len(self.t_ns)

    def __getstate__(self):
        return {"inner": self.inner, "n": len(self.t_ns)}

    def __setstate__(self, state):
        self.__init__(state["inner"], state["n"] // len(state["inner"]))

    def decode(self, index, scale=1, decoder="projectaria"):
        return self.inner.decode(index % len(self.inner), scale=scale, decoder=decoder)


def rate(n, seconds):
    return n / seconds if seconds > 0 else float("inf")


def bench_file(vrs: Path, repeat: int, size: int) -> list[tuple[str, float]]:
    frames = VrsFrames(vrs)
    n = len(frames) * repeat
    src = frames.calibration
    dst = calibration.get_linear_camera_calibration(
        size, size, 150.0 * size / 512, "camera-rgb", src.get_transform_device_camera()
    )
    fisheye = Fisheye624.from_calibration(src)
    maps = {
        r: UndistortMap(
            fisheye, Pinhole.centered(size, size, 150.0 * size / 512), turn_cw_deg=90, rounding=r
        )
        for r in UndistortMap.ROUNDINGS
    }
    rows = []

    t = time.perf_counter()
    for i in range(n):
        frames.decode(i % len(frames))
    rows.append(("(a) decode only", rate(n, time.perf_counter() - t)))

    t = time.perf_counter()
    for i in range(n):
        np.rot90(calibration.distort_by_calibration(frames.decode(i % len(frames)), dst, src), 3)
    rows.append(("(b) decode + distort_by_calibration", rate(n, time.perf_counter() - t)))

    from conftest import write_retimed_mps  # here: a spawned frame worker need not import it

    with tempfile.TemporaryDirectory() as tmp:
        mps_dir, _ = write_retimed_mps(vrs, Path(tmp) / "mps")
        rec = open_vrs_recording(vrs, mps_dir)
        rec.frames = RepeatedFrames(frames, repeat)
        cfg = IngestConfig(width=size, height=size, focal=150.0 * size / 512)
        # Worker processes even for these few hundred frames (ingest starts them from
        # MIN_FRAMES_FOR_PROCESSES frames up): their start-up is in the rates.
        frame_pipeline.MIN_FRAMES_FOR_PROCESSES = 0
        for workers, rounding in ((1, "floor"), (2, "floor"), (2, "nearest")):
            run_cfg = dataclasses.replace(cfg, rounding=rounding)
            t = time.perf_counter()
            res = ingest_recording(
                rec,
                Path(tmp) / f"work{workers}{rounding}",
                run_cfg,
                progress=False,
                frame_workers=workers,
            )
            total = time.perf_counter() - t
            loop = json.loads((res.path / "manifest.json").read_text())["seconds_frames"]
            how = f"{workers} process{'es' if workers > 1 else ''}, {rounding}"
            rows.append((f"(c) ingest, {how}: frame loop", rate(n, loop)))
            rows.append((f"(c) ingest, {how}: whole call", rate(n, total)))

    image = frames.decode(0)
    reps = max(20, n)
    t = time.perf_counter()
    for _ in range(reps):
        np.rot90(calibration.distort_by_calibration(image, dst, src), 3)
    rows.append(("undistort: distort_by_calibration + rot90", rate(reps, time.perf_counter() - t)))
    for r, m in maps.items():
        t = time.perf_counter()
        for _ in range(reps):
            m.apply(image)
        rows.append((f"undistort: ours, rounding={r}", rate(reps, time.perf_counter() - t)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=40)
    ap.add_argument("--size", type=int, default=512)
    args = ap.parse_args()
    from conftest import VRS_FILES

    for vrs in VRS_FILES.values():
        rows = bench_file(vrs, args.repeat, args.size)
        base = dict(rows)
        print(f"\n{vrs.name} ({args.size}x{args.size} output, {args.repeat} passes)")
        print(f"| {'step':52s} | {'frames/s':>9s} | {'ratio':>22s} |")
        print(f"|{'-' * 54}|{'-' * 11}|{'-' * 24}|")
        a = base["(a) decode only"]
        d = base["undistort: distort_by_calibration + rot90"]
        for name, fps in rows:
            if name.startswith("undistort: ours"):
                ratio = f"{fps / d:.1f}x distort_by_calib"
            elif name.startswith("undistort"):
                ratio = "1.0x distort_by_calib"
            else:
                ratio = f"{fps / a:.2f}x (a)"
            print(f"| {name:52s} | {fps:9.1f} | {ratio:>22s} |")


if __name__ == "__main__":
    main()
