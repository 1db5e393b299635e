"""Frame ranges: a recording's kept frames cut into contiguous slices, each one task of an
executor (``and-build run --executor ray``, or the local pool of ``--frame-workers N``),
so that one long recording keeps many workers busy.

A range does the expensive per-frame work of ingest (decode, undistort, fused blur,
encode, write into the recording's ``.partial`` build folder) and returns what each frame
gave (its JPEG size, and with fused blur its blur-log outcome). The driver plans every
recording first (``ingest.plan_ingest``), submits all ranges of all recordings together,
and finishes each recording (tables, manifest, rename) once its ranges are done, so the
result is the same bytes as one ``ingest_recording`` whatever the split.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from and_dataset.core.atomic import PARTIAL_MARK
from and_dataset.core.errors import AndError
from and_dataset.ingest.frame_pipeline import write_frame
from and_dataset.sources.jpeg import Decode

RANGE_FRAMES = 256  # kept frames per range: ~14 s of work with fused blur at ~55 ms/frame
# In a build folder whose recording failed or whose run was stopped (Ctrl-C): every range
# writing into it stops before its next frame, so the driver can remove it whole.
STOP_MARK = ".and-stop"


@dataclass(frozen=True)
class FrameRange:
    """Kept frames ``first`` .. ``first + len(indices) - 1`` of recording ``recording``
    (picklable; ``frames`` and ``undistort`` may be references an executor shared)."""

    recording: int  # position of the recording in the driver's list
    name: str  # the recording's name, for error lines
    first: int  # position of the range's first frame among the kept frames
    indices: tuple[int, ...]  # source frame indices
    paths: tuple[str, ...]  # where each frame's JPEG goes (in the build folder)
    build: str  # the build folder (its stop and partial marks say whether to go on)
    frames: Any  # the frame source (sources.recording.Frames) or a shared reference
    undistort: Any  # geometry.camera.UndistortMap or a shared reference
    quality: int
    decode: Decode
    fused: Any = None  # blur.fused.FusedBlur or None
    one_core: bool = False  # a task of one CPU: OpenCV and the detector on one thread

    @property
    def label(self) -> str:
        """``walk1 frames 42-97`` (source frame indices)."""
        return f"{self.name} frames {self.indices[0]}-{self.indices[-1]}"


@dataclass(frozen=True)
class RangeDone:
    """What a range gave: ``write_frame``'s result per frame, in frame order."""

    recording: int
    first: int
    frames: list  # JPEG size, or (size, blur.fused.BlurredFrame) with fused blur


def split(n: int, range_frames: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of the fewest ranges of at most ``range_frames`` covering
    ``0..n-1``, their lengths differing by at most one."""
    if range_frames < 1:
        raise ValueError(f"range_frames must be positive, got {range_frames}")
    count = max(1, -(-n // range_frames))
    bounds = [k * n // count for k in range(count + 1)]
    return [(a, b) for a, b in zip(bounds, bounds[1:], strict=False) if b > a]


def plan_ranges(
    plan,
    tmp: Path,
    recording: int,
    range_frames: int = RANGE_FRAMES,
    share=lambda obj: obj,
    one_core: bool = False,
) -> list[FrameRange]:
    """The ranges of ``plan`` (an ``ingest.IngestPlan``) writing into build folder ``tmp``;
    ``share`` puts the frame source and the undistortion map where workers fetch them
    once (``Executor.share``)."""
    frames, undistort = share(plan.rec.frames), share(plan.undistort)
    fused = plan.blur
    if fused is not None and one_core and not fused.spec.threads:
        fused = replace(fused, spec=replace(fused.spec, threads=1))
    paths = [str(tmp / f) for f in plan.files]
    return [
        FrameRange(
            recording=recording,
            name=plan.rec.name,
            first=a,
            indices=tuple(int(i) for i in plan.keep[a:b]),
            paths=tuple(paths[a:b]),
            build=str(tmp),
            frames=frames,
            undistort=undistort,
            quality=plan.cfg.jpeg_quality,
            decode=plan.decode,
            fused=fused,
            one_core=one_core,
        )
        for a, b in split(len(plan.keep), range_frames)
    ]


def run_range(r: FrameRange) -> RangeDone:
    """Decode, undistort, (blur,) encode and write every frame of ``r``."""
    from and_dataset.core import executors

    if r.one_core:
        import cv2

        cv2.setNumThreads(1)
    frames, undistort = executors.resolve(r.frames), executors.resolve(r.undistort)
    fused, threads = r.fused, executors.POOL_THREADS  # threads: a local pool worker's share
    if fused is not None and threads and not fused.spec.threads:
        fused = replace(fused, spec=replace(fused.spec, threads=threads))
    blurrer = fused.build() if fused is not None else None  # once per process
    build = Path(r.build)
    out = []
    for i, path in zip(r.indices, r.paths, strict=True):
        if stopped(build):  # never a frame into a folder its driver is removing
            raise AndError(f"{r.label}: its build was stopped before the range finished", build)
        out.append(
            write_frame(Path(path), r.decode.frame(frames, i), undistort, r.quality, blurrer, i)
        )
    return RangeDone(r.recording, r.first, out)


def stop_build(build: Path) -> None:
    """Have every range still writing into build folder ``build`` stop at its next frame."""
    try:
        (Path(build) / STOP_MARK).touch()
    except OSError:
        pass  # the folder is gone already: nothing can be written into it


def stopped(build: Path) -> bool:
    """True once ``build`` was stopped or is no longer a build folder being written."""
    build = Path(build)
    return (build / STOP_MARK).exists() or not (build / PARTIAL_MARK).is_file()
