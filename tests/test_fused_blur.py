"""Fused ingest + blur: faces blurred in memory, each frame encoded once.

The reference is the two-stage path on the same recording: ingest alone, then
``blur_recording`` (CenterFace) on the stored frames.
"""

from __future__ import annotations

import dataclasses

import pytest

from and_dataset.blur.centerface import CenterFaceSpec
from and_dataset.blur.engine import Engine
from and_dataset.blur.fused import FusedBlur
from and_dataset.blur.recording import BlurConfig, blur_recording
from and_dataset.blur.records import read_blur_records, unblurred_frames
from and_dataset.core.provenance import sha256_file
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.sources.folder import open_synthetic_recording
from and_dataset.synthetic import SceneOptions, SynthOptions, synthesize


def _iou(a, b) -> float:
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    area = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1])
    return inter / (area - inter)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fused")
    crowded = dataclasses.replace(SceneOptions(), crowd_per_100m2=6.0)  # faces in view
    opts = SynthOptions(seed=3, duration_s=4.0, image_size=384, frame_stride=6, scene=crowded)
    rec_dir = synthesize(tmp / "rec", opts, progress=False).path
    cfg = IngestConfig(width=384, height=384, focal=112.5)
    plain = ingest_recording(open_synthetic_recording(rec_dir), tmp / "plain", cfg, progress=False)
    plain_sha = {p.name: sha256_file(p) for p in (plain.path / "frames").iterdir()}
    with Engine(CenterFaceSpec()) as engine:
        blur_recording(plain.path, engine, BlurConfig(), progress=False)
    fused = ingest_recording(
        open_synthetic_recording(rec_dir), tmp / "fused", cfg, progress=False, blur=FusedBlur()
    )
    return plain.path, plain_sha, fused.path, rec_dir


def test_every_frame_has_a_matching_record_and_faces_were_found(built):
    _, _, fused, _ = built
    assert unblurred_frames(fused) == []
    records = read_blur_records(fused)
    assert sum(len(r.boxes) for r in records.values()) >= 3  # people with faces in view


def test_same_faces_as_ingest_then_blur(built):
    plain, _, fused, _ = built
    two_stage, one_stage = read_blur_records(plain), read_blur_records(fused)
    assert sorted(two_stage) == sorted(one_stage)
    for index, rec in two_stage.items():
        ref, got = rec.boxes, one_stage[index].boxes
        # the two-stage detector saw the q90 JPEG, the fused one the pixels before it:
        # measured IoU 0.95-0.96 for faces scored above 0.6, 0.70 for one scored 0.24. A
        # box near the threshold (the zoom check's second looks score 0.24-0.29 here) may
        # be in one and not the other; every box scored 0.4 or more is in both.
        for these, those in ((ref, got), (got, ref)):
            for b in these:
                if b["score"] >= 0.4:
                    assert max((_iou(a["xyxy"], b["xyxy"]) for a in those), default=0) > 0.6
        assert abs(len(got) - len(ref)) <= sum(b["score"] < 0.4 for b in ref + got), index


def test_unblurred_pixels_never_on_disk(built):
    plain, plain_sha, fused, _ = built
    on_disk = {sha256_file(p) for p in fused.rglob("*") if p.is_file()}
    for rec in read_blur_records(fused).values():
        name = rec.file.split("/")[-1]
        # before: the frame as ingest alone stores it (independently written above)
        assert rec.sha256_before == plain_sha[name]
        if rec.boxes:
            assert rec.sha256_after != rec.sha256_before
            assert rec.sha256_before not in on_disk
        else:  # nothing found: the very bytes ingest alone writes
            assert sha256_file(fused / rec.file) == plain_sha[name]


def test_cli_blur_in_frame_worker_processes_writes_the_same(built, tmp_path, monkeypatch):
    from click.testing import CliRunner

    from and_cli.build import main
    from and_dataset.ingest import frame_pipeline

    _, _, fused, rec_dir = built
    monkeypatch.setattr(frame_pipeline, "MIN_FRAMES_FOR_PROCESSES", 0)
    args = ["ingest", "--folder", str(rec_dir), "--out", str(tmp_path / "w"), "--blur"]
    size = ["--width", "384", "--height", "384", "--focal", "112.5", "--frame-workers", "2"]
    r = CliRunner().invoke(main, [*args, *size, "--quiet"])
    assert r.exit_code == 0, r.output
    two = tmp_path / "w" / rec_dir.name
    assert unblurred_frames(two) == []
    for rec in read_blur_records(fused).values():
        assert (two / rec.file).read_bytes() == (fused / rec.file).read_bytes()
