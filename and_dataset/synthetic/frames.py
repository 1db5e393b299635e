"""Rendering every frame of a synthetic recording to image files, in one or more worker
processes (the same bytes whatever their number)."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from and_dataset.core.depth_png import encode_depth_png
from and_dataset.core.errors import OutputError
from and_dataset.sources.folder import RAY_DEPTH_DIR
from and_dataset.synthetic.options import SynthError, SynthOptions
from and_dataset.synthetic.render import FisheyeRenderer, SurfaceSamples, fisheye_from_dict
from and_dataset.synthetic.world import World

_WORKER: dict = {}


def _render_frames(indices: list[int]) -> list[tuple]:
    """Render and write frames ``indices`` (runs in a worker, state in ``_WORKER``); each
    frame draws its point samples from its own generator, so workers do not change them."""
    w = _WORKER
    world, renderer, rgb_dir, opts = w["world"], w["renderer"], w["rgb_dir"], w["opts"]
    fmt = opts.image_format
    per_frame = opts.points.per_second * opts.frame_stride / opts.fps
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if fmt == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    out = []
    for i in indices:
        rng = np.random.default_rng([opts.seed, 3, int(world.frame_index[i])])
        world_T_camera = world.frame_world_T_device[i] @ world.device_T_camera
        asked = int(rng.poisson(per_frame)) if per_frame > 0 else 0
        r = renderer.render(
            world.scene,
            world_T_camera,
            float(world.walk_time(world.frame_t_ns[i])),
            n_samples=asked,
            rng=rng,
            max_depth=opts.points.max_distance_m,
            depth=True,
        )
        ok, buf = cv2.imencode(f".{fmt}", cv2.cvtColor(r.image, cv2.COLOR_RGB2BGR), params)
        if not ok:
            raise OutputError(f"cannot encode frame {i}")
        (rgb_dir / f"{world.frame_index[i]:06d}.{fmt}").write_bytes(buf.tobytes())
        depth_png = encode_depth_png(r.ray_depth)  # ray distance, sensor orientation
        (rgb_dir / RAY_DEPTH_DIR / f"{world.frame_index[i]:06d}.png").write_bytes(depth_png)
        px = (r.person_pixels, r.head_pixels, r.head_boxes, r.face_pixels, r.face_boxes)
        short = asked > (0 if r.samples is None else len(r.samples.depth))
        out.append((i, px, r.samples, short))
    return out


def render_frames(
    world: World, opts: SynthOptions, rgb_dir: Path, workers: int = 1, progress: bool = True
) -> tuple[dict[int, tuple], list[SurfaceSamples], int]:
    """Render every frame of ``world`` into ``rgb_dir`` (and its ray depth into
    ``rgb_dir/depth``), in at most ``workers`` processes (no more than there are chunks of
    8 frames). Returns per-frame person pixel counts, head and face boxes, the surface
    samples for the points in frame order, and how many frames drew fewer points than
    asked of them (fewer pixels of static surface in reach than points)."""
    if workers < 1:
        raise SynthError(f"workers must be at least 1, got {workers}")
    camera = fisheye_from_dict(world.calibration)
    (rgb_dir / RAY_DEPTH_DIR).mkdir(exist_ok=True)
    _WORKER.update(
        world=world,
        renderer=FisheyeRenderer(camera, opts.antialias),
        rgb_dir=rgb_dir,
        opts=opts,
    )
    n = len(world.frame_t_ns)
    chunks = [list(range(s, min(n, s + 8))) for s in range(0, n, 8)]
    workers = min(workers, len(chunks))  # the fork pool starts every process at once
    short = 0
    pixels: dict[int, tuple] = {}
    samples: dict[int, SurfaceSamples] = {}
    bar = tqdm(total=n, desc="render", unit="frame", disable=not progress)
    try:
        if workers == 1:
            results = map(_render_frames, chunks)
        else:
            import multiprocessing as mp

            pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"))
            results = pool.map(_render_frames, chunks)
        for items in results:
            for i, px, smp, frame_short in items:
                pixels[i] = px
                short += frame_short
                if smp is not None:
                    samples[i] = smp
            bar.update(len(items))
    finally:
        if workers > 1:
            pool.shutdown(cancel_futures=True)
        bar.close()
        _WORKER.clear()
    return pixels, [samples[i] for i in sorted(samples)], short
