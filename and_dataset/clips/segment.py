"""Segment: ingested (and blurred) recordings to clips of T1 past + T2 future frames.

Clip timing is in seconds: clip frames are ``step_s`` apart and clips start every
``stride_s``. Per recording both become whole numbers of frames at its measured rate
(``and_dataset.sources.timing``): a clip of frames ``s, s + d, ..., s + (T1 + T2 - 1) d`` starts
every ``stride`` frames. Poses go to the head-centred canonical frame of the last past
frame. A clip is kept only if every frame is ingested, readable, posed (``pose_valid``),
blurred (a blur record matching the file on disk, unless ``allow_unblurred``) and every
gap between clip frames is the step within the tolerance (a frame missing from the
recording's stream is such a gap); the others are counted by reason.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from and_dataset.blur.records import read_blur_records
from and_dataset.core.checks import describe_drops
from and_dataset.core.errors import InputError
from and_dataset.core.jpeg import jpeg_problem
from and_dataset.core.provenance import sha256_bytes
from and_dataset.geometry.canonical import to_canonical
from and_dataset.geometry.rotations import poses_to_9d
from and_dataset.ingest.ingested import IngestedRecording
from and_dataset.sources.timing import STEP_S, TOLERANCE, measure_fps, step_frames

DROP_REASONS = (
    "frame_not_ingested",
    "frame_unreadable",
    "pose_invalid",
    "unblurred",
    "time_gap",
    "heading",
)


@dataclass(frozen=True)
class ClipConfig:
    """Clip parameters; defaults are the paper's (8 + 8 frames 0.3 s apart: 4.5 s)."""

    past: int = 8  # T1
    future: int = 8  # T2
    step_s: float = STEP_S  # time between clip frames
    stride_s: float = STEP_S  # time between clip starts
    tolerance: float = TOLERANCE  # accepted step error, fraction of step_s

    @property
    def length(self) -> int:
        return self.past + self.future

    @property
    def span_s(self) -> float:
        """Time from the first to the last clip frame."""
        return (self.length - 1) * self.step_s

    def frames(self, fps: float, path: Path | str | None = None) -> ClipFrames:
        """Step and stride in frames of a recording at ``fps``; refuses a rate that cannot
        make them within the tolerance."""
        step = step_frames(fps, self.step_s, self.tolerance, "clip step", path)
        stride = step_frames(fps, self.stride_s, self.tolerance, "clip stride", path)
        return ClipFrames(fps, step.frames, stride.frames, self.length)


@dataclass(frozen=True)
class ClipFrames:
    """One recording's clip timing in frames."""

    fps: float  # measured
    step: int  # frames between clip frames
    stride: int  # frames between clip starts
    length: int  # T

    @property
    def span(self) -> int:
        """Recording frames from the first to the last clip frame, inclusive."""
        return (self.length - 1) * self.step + 1

    def starts(self, n_frames: int) -> np.ndarray:
        """First frame index of every clip a recording of ``n_frames`` frames holds."""
        if n_frames < self.span:
            return np.zeros(0, dtype=np.int64)
        return np.arange(0, n_frames - self.span + 1, self.stride, dtype=np.int64)


def recording_frames(ing: IngestedRecording, cfg: ClipConfig) -> ClipFrames:
    """The clip timing of one ingested recording, from its measured frame rate."""
    return cfg.frames(measure_fps(ing.t_ns, ing.frame_index, ing.path), ing.path)


@dataclass(frozen=True)
class SplitConfig:
    """Splits are by location; a recording's own split (from ingest) wins."""

    val_locations: tuple[str, ...] = ()
    test_locations: tuple[str, ...] = ()
    heldout_fraction: float = 0.0  # of the other locations, by a seeded hash, to "test"
    seed: int = 0

    def split_of(self, location: str, own: str | None) -> str:
        if own:
            return own
        if location in self.test_locations:
            return "test"
        if location in self.val_locations:
            return "val"
        if self.heldout_fraction > 0:
            digest = hashlib.sha256(f"{self.seed}:{location}".encode()).digest()
            if int.from_bytes(digest[:8], "big") / 2**64 < self.heldout_fraction:
                return "test"
        return "train"


@dataclass
class Clip:
    clip_id: str
    recording_id: str
    rows: np.ndarray  # (T,) rows of the ingested recording
    frame_indices: np.ndarray  # (T,) int64
    t_ns: np.ndarray  # (T,) int64
    canon_T_camera: np.ndarray  # (T, 4, 4)
    poses_9d: np.ndarray  # (T, 9)
    world_T_canon: np.ndarray  # (4, 4)
    goal: np.ndarray  # (3,)
    max_pose_dt_ns: int
    max_frame_gap_ns: int


@dataclass
class BlurState:
    """Per stored frame: readable, blurred or not, and the record's identity for the shards."""

    blurred: np.ndarray  # (N,) bool
    backend: dict[int, str]  # row -> detector backend, for blurred rows
    record: dict[int, str]  # row -> blur record id (sha256 of the blurred JPEG)
    models: dict[int, str]  # row -> model checksums
    boxes: dict[int, int]
    jpeg: dict[int, bytes] = field(repr=False, default_factory=dict)
    labels: dict[int, dict[str, int]] = field(default_factory=dict)  # row -> boxes per class
    unreadable: dict[int, str] = field(default_factory=dict)  # row -> "<file>: why"


def clip_rows(ing: IngestedRecording, frames: ClipFrames) -> np.ndarray:
    """Rows any clip can use: with stride a multiple of the step, one phase of frames."""
    if frames.stride % frames.step == 0:
        return np.flatnonzero(ing.frame_index % frames.step == 0)
    return np.arange(len(ing))


def blur_state(ing: IngestedRecording, rows: np.ndarray) -> BlurState:
    """Read and check the JPEGs of ``rows`` once and match each against the blur log."""
    records = read_blur_records(ing.path)
    files = ing.column("file")
    state = BlurState(np.zeros(len(ing), bool), {}, {}, {}, {})
    for i in rows.tolist():
        rel = files[i]
        path = ing.path / rel
        try:
            data = path.read_bytes()
        except OSError as exc:
            state.unreadable[i] = f"{path}: frame cannot be read ({exc.strerror})"
            continue
        problem = jpeg_problem(data)
        if problem is not None:
            state.unreadable[i] = f"{path}: {problem}"
            continue
        state.jpeg[i] = data
        rec = records.get(int(ing.frame_index[i]))
        if rec is not None and rec.file == rel and sha256_bytes(data) == rec.sha256_after:
            state.blurred[i] = True
            state.backend[i] = rec.backend
            state.record[i] = rec.sha256_after
            state.models[i] = rec.model_sha256
            state.boxes[i] = rec.n_boxes
            state.labels[i] = dict(Counter(b["label"] for b in rec.boxes))
    return state


def cut_clips(
    ing: IngestedRecording,
    cfg: ClipConfig,
    frames: ClipFrames,
    blur: BlurState,
    allow_unblurred: bool = False,
) -> tuple[list[Clip], Counter]:
    """Clips of one ingested recording, and the number of clips dropped per reason."""
    n_stream = int(ing.manifest["counts"]["frames_in_stream"])
    row_of = {int(f): i for i, f in enumerate(ing.frame_index)}
    offsets = np.arange(cfg.length, dtype=np.int64) * frames.step
    gap_lo = cfg.step_s * (1 - cfg.tolerance) * 1e9
    gap_hi = cfg.step_s * (1 + cfg.tolerance) * 1e9
    valid, t_ns, poses = ing.pose_valid, ing.t_ns, ing.world_T_camera
    gravity, pose_dt = ing.gravity_world, ing.column("pose_dt_ns")
    kept = ingest_step(ing, frames.fps)
    clips, drops = [], Counter()
    for start in frames.starts(n_stream):
        indices = start + offsets
        rows = [row_of.get(int(i)) for i in indices]
        missing = [int(i) for r, i in zip(rows, indices, strict=True) if r is None]
        if missing:  # none that ingest left out (index % kept != 0): not in the stream
            thinned = kept is None or any(i % kept for i in missing)
            drops["frame_not_ingested" if thinned else "time_gap"] += 1
            continue
        if any(r in blur.unreadable for r in rows):
            drops["frame_unreadable"] += 1
            continue
        rows = np.asarray(rows)
        if not valid[rows].all():
            drops["pose_invalid"] += 1
            continue
        if not allow_unblurred and not blur.blurred[rows].all():
            drops["unblurred"] += 1
            continue
        gaps = np.diff(t_ns[rows])
        if gaps.min() < gap_lo or gaps.max() > gap_hi:
            drops["time_gap"] += 1
            continue
        anchor = cfg.past - 1
        try:
            canon_T_camera, w_T_c = to_canonical(poses[rows], anchor, gravity[rows[anchor]])
        except ValueError:
            drops["heading"] += 1
            continue
        clips.append(
            Clip(
                clip_id=f"{ing.name}/{int(start):06d}",
                recording_id=ing.name,
                rows=rows,
                frame_indices=indices,
                t_ns=t_ns[rows],
                canon_T_camera=canon_T_camera,
                poses_9d=poses_to_9d(canon_T_camera),
                world_T_canon=w_T_c,
                goal=canon_T_camera[-1, :3, 3].copy(),
                max_pose_dt_ns=int(pose_dt[rows].max()),
                max_frame_gap_ns=int(gaps.max()),
            )
        )
    return clips, drops


def ingest_step(ing: IngestedRecording, fps: float) -> int | None:
    """Every how many stream frames ingest kept one (``--every``; 1: all, as import-release
    keeps): a clip frame ingest would have kept but did not store was missing from the
    stream (a frames.csv may skip frames). None when the manifest does not say."""
    params = ing.manifest.get("parameters")
    every_s = params.get("every_s", 0) if isinstance(params, dict) else None
    if not isinstance(every_s, int | float) or not every_s >= 0:
        return None
    try:
        return step_frames(fps, every_s).frames if every_s > 0 else 1
    except InputError:
        return None


_HINTS = {
    "frame_not_ingested": "frames the clips need were not ingested: ingest with --every "
    "equal to the clip step, or 0 for every frame",
    "frame_unreadable": "frame files are missing or corrupt: re-ingest those recordings",
    "unblurred": "frames lack blur records: run `and-build blur` first, or --allow-unblurred",
    "time_gap": "frames are missing from the recordings' streams (gaps in time)",
}


def no_clip_message(
    recordings: list[tuple[IngestedRecording, ClipFrames]], drops: Counter, clip: ClipConfig
) -> str:
    """Why no clip survives: the drop counts with a hint each, or what one clip needs."""
    if drops:
        hints = "; ".join(_HINTS[k] for k in DROP_REASONS if drops.get(k) and k in _HINTS)
        return f"no clip survives (dropped: {describe_drops(drops)})" + (
            f"; {hints}" if hints else ""
        )
    if not recordings:
        return "no complete ingested recording to cut clips from"
    ing, f = max(recordings, key=lambda r: r[0].t_ns[-1] - r[0].t_ns[0])
    have = int(ing.manifest["counts"]["frames_in_stream"])
    return (
        f"no recording is long enough for one clip: a clip of {clip.length} frames "
        f"{clip.step_s:g} s apart needs {clip.span_s:g} s ({f.span} frames at "
        f"{f.fps:.1f} fps); the longest, {ing.name}, has {have} frames "
        f"({have / f.fps:.2f} s)"
    )
