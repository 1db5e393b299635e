"""Frame workers: ingest with decoding processes writes the same bytes as in one process."""

from __future__ import annotations

from and_dataset import read_ingested
from and_dataset.ingest import frame_pipeline
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.sources.folder import open_synthetic_recording
from and_dataset.synthetic import SynthOptions, synthesize


def test_processes_and_thread_write_identical_frames(tmp_path, monkeypatch):
    monkeypatch.setattr(frame_pipeline, "MIN_FRAMES_FOR_PROCESSES", 64)
    rec_dir = synthesize(
        tmp_path / "rec", SynthOptions(seed=2, duration_s=4.0, image_size=256), progress=False
    ).path
    cfg = IngestConfig(width=192, height=192, focal=60.0)
    paths = {}
    for workers in (1, 2):
        rec = open_synthetic_recording(rec_dir)
        res = ingest_recording(
            rec, tmp_path / f"w{workers}", cfg, progress=False, frame_workers=workers
        )
        paths[workers] = res.path
    one, two = read_ingested(paths[1]), read_ingested(paths[2])
    assert len(one) == len(two) == 80 >= frame_pipeline.MIN_FRAMES_FOR_PROCESSES
    for i in range(len(one)):
        assert one.image_path(i).read_bytes() == two.image_path(i).read_bytes()
    assert (paths[1] / "frames.parquet").read_bytes() == (paths[2] / "frames.parquet").read_bytes()
