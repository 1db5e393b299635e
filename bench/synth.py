"""Synthetic recording speed: per-frame render time by size, and whole recordings.

Prints (a) the render time of one fisheye frame (ray casting + shading, no encoding) at
each ``--sizes``, CPU time of this process and wall time, over frames spread along a walk;
(b) the wall time of ``synthesize`` for ``--duration`` seconds rendering every
``--stride``-th frame (the frames 0.3 s-step clips use at 20 fps) at ``--size``, with 1 and
``--workers`` render processes, and where that time goes.

    python bench/synth.py [--sizes 256 512 704] [--duration 60] [--stride 6] [--size 512]

The machine is shared: CPU time is the steadier of the two numbers.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from and_dataset import synthetic as S
from and_dataset.synthetic.devices import rgb_calibration
from and_dataset.synthetic.render import FisheyeRenderer, fisheye_from_dict


def render_times(world: S.World, sizes: list[int], frames: int) -> dict:
    out = {}
    picks = np.linspace(0, len(world.frame_t_ns) - 1, frames).astype(int)
    for size in sizes:
        renderer = FisheyeRenderer(fisheye_from_dict(rgb_calibration(size)))
        renderer.render(world.scene, world.frame_world_T_device[0] @ world.device_T_camera, 0.0)
        cpu, wall = time.process_time(), time.perf_counter()
        for i in picks:
            pose = world.frame_world_T_device[i] @ world.device_T_camera
            renderer.render(world.scene, pose, float(world.walk_time(world.frame_t_ns[i])))
        out[size] = {
            "cpu_ms": round((time.process_time() - cpu) / frames * 1e3, 1),
            "wall_ms": round((time.perf_counter() - wall) / frames * 1e3, 1),
            "rays": int(renderer.rays_cam.shape[1]),
        }
    return out


def whole(duration: float, stride: int, size: int, workers: int) -> dict:
    opts = S.SynthOptions(seed=0, duration_s=duration, image_size=size, frame_stride=stride)
    t0 = time.perf_counter()
    S.build_world(opts)
    t_world = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = S.synthesize(Path(tmp), opts, workers=workers, progress=False)
        total = time.perf_counter() - t0
    return {
        "frames": result.frames,
        "workers": workers,
        "total_s": round(total, 2),
        "world_s": round(t_world, 2),
        "frames_points_and_files_s": round(total - t_world, 2),
        "per_frame_ms": round((total - t_world) / result.frames * 1e3, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 704])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--stride", type=int, default=6)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    world = S.build_world(S.SynthOptions(seed=0, duration_s=30.0, frame_stride=6))
    report = {"render_per_frame": render_times(world, args.sizes, args.frames)}
    report["synthesize"] = [
        whole(args.duration, args.stride, args.size, w) for w in sorted({1, args.workers})
    ]
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
