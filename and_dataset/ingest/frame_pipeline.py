"""The per-frame work of ingest: decode, undistort, JPEG-encode, write.

projectaria-tools' decoder holds the GIL, so threads cannot overlap it with anything
else. With ``workers >= 2`` frames are spread over processes, each with its own decoder
(the frame source and the undistortion map are pickled once per process); with
``workers <= 1`` the decode runs here and undistort + encode in one helper thread.
Kept free of heavy imports so worker processes start fast.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
from tqdm import tqdm

from and_dataset.core.errors import OutputError
from and_dataset.core.executors import start_pool
from and_dataset.core.interrupts import ignore_sigint
from and_dataset.sources.jpeg import Decode

_WORKER: dict = {}
REFERENCE = Decode()  # projectaria-tools, full size
# Starting spawned workers costs 0.5-1.5 s (imports, opening the VRS); below about this
# many frames one process with a helper thread finishes first (measured: 85 vs 115 fps).
MIN_FRAMES_FOR_PROCESSES = 500
# With fused blur (OpenVINO CenterFace) a frame costs 26 ms in one process on its default
# threads, 35 ms on one thread; a worker's start-up with its detector 2.3 s: two workers
# on two free cores catch up from ~270 frames (docs/performance.md, measured).
MIN_FUSED_FRAMES_FOR_PROCESSES = 300


def min_frames_for_processes(fused: bool) -> int:
    """The fewest frames for which ``write_frames`` starts worker processes."""
    if fused:
        return min(MIN_FRAMES_FOR_PROCESSES, MIN_FUSED_FRAMES_FOR_PROCESSES)
    return MIN_FRAMES_FOR_PROCESSES


def write_frame(path: Path, pixels, undistort, quality: int, blurrer=None, key: int = -1):
    """Undistort one fisheye frame, encode it as JPEG at ``path``; returns its size, and
    with a ``blurrer`` (blur/fused.py) blurs faces first: returns (size, BlurredFrame)."""
    upright_bgr = undistort.apply(pixels, bgr=True)
    if blurrer is not None:
        data, blurred = blurrer.encode(key, upright_bgr, quality, path)
        Path(path).write_bytes(data)
        return len(data), blurred
    ok, jpeg = cv2.imencode(".jpg", upright_bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise OutputError("JPEG encoding failed", path)
    Path(path).write_bytes(jpeg.tobytes())
    return len(jpeg)


def _init_worker(frames, undistort, quality: int, decode: Decode, fused) -> None:
    ignore_sigint()  # Ctrl-C: the main process stops the pool and cleans up
    cv2.setNumThreads(1)  # one core per process
    blurrer = fused.build() if fused is not None else None
    _WORKER.update(
        frames=frames, undistort=undistort, quality=quality, decode=decode, blurrer=blurrer
    )


def _frame_task(index: int, path: str):
    w = _WORKER
    pixels = w["decode"].frame(w["frames"], index)
    return write_frame(Path(path), pixels, w["undistort"], w["quality"], w["blurrer"], index)


def write_frames(
    frames,
    indices,
    paths,
    undistort,
    quality: int,
    workers: int = 1,
    progress: bool = True,
    desc: str = "ingest",
    decode: Decode = REFERENCE,
    fused=None,
) -> list:
    """Write every frame ``indices[n]`` of ``frames`` to ``paths[n]``; returns JPEG sizes
    (with ``fused``, a ``blur.fused.FusedBlur``: ``(size, BlurredFrame)`` per frame).

    ``undistort`` maps images of the size ``decode`` gives (its source is the calibration
    rescaled to 1/``decode.scale``)."""
    bar = tqdm(total=len(indices), desc=desc, unit="frame", disable=not progress)
    try:
        if workers >= 2 and len(indices) >= min_frames_for_processes(fused is not None):
            fused = fused.for_workers(workers) if fused is not None else None
            args = (frames, indices, paths, undistort, quality, workers, bar, decode, fused)
            return _with_processes(*args)
        blurrer = fused.build() if fused is not None else None
        return _with_thread(frames, indices, paths, undistort, quality, bar, decode, blurrer)
    finally:
        bar.close()


def _collect(submissions, n: int, window: int, bar) -> list:
    """Keep at most ``window`` frames in flight; results in frame order."""
    sizes = [0] * n
    pending: deque = deque()
    for k, future in submissions:
        pending.append((k, future))
        while len(pending) > window or (pending and pending[0][1].done()):
            m, done = pending.popleft()
            sizes[m] = done.result()
            bar.update(1)
    for m, done in pending:
        sizes[m] = done.result()
        bar.update(1)
    return sizes


def _with_thread(frames, indices, paths, undistort, quality, bar, decode, blurrer) -> list:
    with ThreadPoolExecutor(max_workers=1) as pool:
        jobs = (
            (
                n,
                pool.submit(
                    write_frame,
                    paths[n],
                    decode.frame(frames, i),
                    undistort,
                    quality,
                    blurrer,
                    int(i),
                ),
            )
            for n, i in enumerate(indices)
        )
        return _collect(jobs, len(indices), 2, bar)


def _with_processes(frames, indices, paths, undistort, quality, workers, bar, decode, fused):
    init = (frames, undistort, quality, decode, fused)
    with start_pool(workers, _init_worker, init) as pool:
        jobs = ((n, pool.submit(_frame_task, int(i), str(paths[n]))) for n, i in enumerate(indices))
        return _collect(jobs, len(indices), 4 * workers, bar)
