"""Default clips (8 + 8 frames 0.3 s apart, a start every 0.3 s) on synthetic recordings."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from and_dataset import read_ingested
from and_dataset.clips.segment import ClipConfig
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.shards.reader import AndDataset, fixed_to_numpy
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.folder import open_synthetic_recording
from and_dataset.synthetic import SynthOptions, synthesize


def n_clips(n_frames: int, length: int, step: int, stride: int) -> int:
    span = (length - 1) * step + 1
    return 0 if n_frames < span else (n_frames - span) // stride + 1


@pytest.fixture(scope="module")
def dense(tmp_path_factory):
    """6 s rendered at the full 20 fps (every frame), ingested with every frame."""
    tmp = tmp_path_factory.mktemp("dense")
    rec_dir = synthesize(
        tmp / "rec", SynthOptions(seed=3, duration_s=6.0, image_size=256), progress=False
    ).path
    res = ingest_recording(
        open_synthetic_recording(rec_dir),
        tmp / "work",
        IngestConfig(width=256, height=256, focal=75.0),
        progress=False,
    )
    return res.path


def test_counts_and_phase_on_a_dense_recording(dense, tmp_path):
    ing = read_ingested(dense)
    assert len(ing) == 120
    summary = build_dataset(
        [dense], tmp_path / "ds", SegmentConfig(allow_unblurred=True), progress=False
    )
    expected = n_clips(120, 16, 6, 6)  # 0.3 s = 6 frames at 20 fps; starts 0, 6, ..., 24
    assert summary.clips == {"train": expected} == {"train": 5}
    clips = AndDataset(tmp_path / "ds").clips()
    idx = fixed_to_numpy(clips["frame_indices"], (16,))
    assert idx.tolist() == [list(range(s, s + 91, 6)) for s in range(0, 25, 6)]
    # Stride = dilation: only frames on the used phase (every 6th) are stored, each once.
    frames = pq.read_table(tmp_path / "ds" / "shards" / "00000.frames.parquet")
    stored = frames["frame_index"].to_pylist()
    assert stored == list(range(0, 115, 6)) and summary.frames_stored == 20
    # 4.5 s per clip at 20 fps.
    t = fixed_to_numpy(clips["t_ns"], (16,))
    assert np.allclose((t[:, -1] - t[:, 0]) / 1e9, 4.5)


def test_other_stride_stores_other_phases(dense, tmp_path):
    cfg = ClipConfig(past=4, future=4, step_s=0.15, stride_s=0.2)  # 3 and 4 frames
    s = build_dataset(
        [dense], tmp_path / "ds", SegmentConfig(clip=cfg, allow_unblurred=True), progress=False
    )
    assert s.clips == {"train": n_clips(120, 8, 3, 4)}
    clips = AndDataset(tmp_path / "ds").clips()
    starts = fixed_to_numpy(clips["frame_indices"], (8,))[:, 0]
    assert starts.tolist() == list(range(0, 120 - 21, 4))


def test_sparse_recording_of_only_clip_frames(tmp_path):
    """Rendering and ingesting only every 6th frame gives the same clips as the dense way."""
    opts = SynthOptions(seed=5, duration_s=12.0, image_size=256, frame_stride=6)
    rec_dir = synthesize(tmp_path / "rec", opts, progress=False).path
    res = ingest_recording(
        open_synthetic_recording(rec_dir),
        tmp_path / "work",
        IngestConfig(width=256, height=256, focal=75.0, every_s=0.3),
        progress=False,
    )
    ing = read_ingested(res.path)
    assert ing.frame_index.tolist() == list(range(0, 240, 6))
    assert ing.manifest["counts"]["frames_in_stream"] == 235
    s = build_dataset(
        [res.path], tmp_path / "ds", SegmentConfig(allow_unblurred=True), progress=False
    )
    assert s.clips == {"train": n_clips(235, 16, 6, 6)} == {"train": 25}
    clips = AndDataset(tmp_path / "ds").clips()
    P = fixed_to_numpy(clips["canon_T_camera"], (16, 4, 4))
    # A walker moves forward (+Z in the canonical frame) over the future, about 1-1.6 m/s.
    goal = fixed_to_numpy(clips["goal"], (3,))
    assert (goal[:, 2] > 1.0).mean() > 0.8
    assert np.allclose(P[:, 7, :3, 3], 0)
    # Head height is constant within a few cm: Y (up) of the future stays near the anchor.
    assert np.abs(P[:, 8:, 1, 3]).max() < 0.25
