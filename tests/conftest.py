"""Shared fixtures: the real Aria fixtures from ../shared/fixtures (or $AND_FIXTURES)."""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(os.environ.get("AND_FIXTURES", ROOT.parent / "shared" / "fixtures"))
ARIA = FIXTURES / "aria"
VRS_FILES = {
    "aea": ARIA / "gen1" / "aea_recording.vrs",
    "timecode": ARIA / "gen1" / "timecode_calib.vrs",
}
MPS_SAMPLE = ARIA / "mps_sample"


class Hang(Exception):
    pass


@contextlib.contextmanager
def deadline(seconds: int):
    """Fail instead of hanging: SIGALRM interrupts a blocking open() or read()."""

    def ring(*_):
        raise Hang(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, ring)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _require(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"fixture {path} is absent (set AND_FIXTURES to the fixtures folder)")
    return path


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    return _require(FIXTURES)


@pytest.fixture(scope="session")
def mps_sample() -> Path:
    return _require(MPS_SAMPLE)


@pytest.fixture(scope="session", params=sorted(VRS_FILES))
def vrs_path(request) -> Path:
    return _require(VRS_FILES[request.param])


@pytest.fixture(scope="session")
def aea_vrs() -> Path:
    return _require(VRS_FILES["aea"])


def vrs_frame_times(vrs: Path) -> np.ndarray:
    from and_dataset.sources.vrs_mps import VrsFrames

    return VrsFrames(vrs).t_ns


def write_retimed_mps(vrs: Path, out: Path, lead_s: float = 2.0) -> tuple[Path, int]:
    """An MPS folder for ``vrs``: the real MPS sample, re-timed to the VRS frame times.

    The fixture VRS files have no MPS output of their own and the MPS sample belongs to
    another recording (fixtures README). We keep the sample's real motion, points and
    gaze and shift every ``tracking_timestamp_us`` so the trajectory starts ``lead_s``
    before the first RGB frame. Returns the folder and the shift in microseconds.
    """
    sample = _require(MPS_SAMPLE)
    t0_frames_us = int(vrs_frame_times(vrs)[0] // 1000)
    with (sample / "trajectory" / "closed_loop_trajectory.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    col = header.index("tracking_timestamp_us")
    shift = t0_frames_us - int(lead_s * 1e6) - int(body[0][col])
    (out / "slam").mkdir(parents=True, exist_ok=True)
    with (out / "slam" / "closed_loop_trajectory.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in body:
            r = list(r)
            r[col] = str(int(r[col]) + shift)
            w.writerow(r)
    shutil.copy(sample / "trajectory" / "global_points.csv.gz", out / "slam")
    with (sample / "eye_gaze" / "generalized_eye_gaze.csv").open(newline="") as fh:
        gaze = list(csv.reader(fh))
    gcol = gaze[0].index("tracking_timestamp_us")
    (out / "eye_gaze").mkdir(exist_ok=True)
    with (out / "eye_gaze" / "generalized_eye_gaze.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(gaze[0])
        for r in gaze[1:]:
            r = list(r)
            r[gcol] = str(int(r[gcol]) + shift)
            w.writerow(r)
    calib_lines = (sample / "trajectory" / "online_calibration.jsonl").read_text().splitlines()
    with (out / "slam" / "online_calibration.jsonl").open("w") as fh:
        for line in calib_lines:
            row = json.loads(line)
            row["tracking_timestamp_us"] += shift
            fh.write(json.dumps(row) + "\n")
    return out, shift


@pytest.fixture()
def retimed_mps(tmp_path, vrs_path):
    folder, _ = write_retimed_mps(vrs_path, tmp_path / "mps")
    return folder


def ingest_small(rec: Path, tmp: Path) -> Path:
    """A synthetic recording ingested at 48 x 48 px (f = 15) into ``tmp/work``."""
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.sources.folder import open_synthetic_recording

    cfg = IngestConfig(width=48, height=48, focal=15.0)
    return ingest_recording(open_synthetic_recording(rec), tmp / "work", cfg, progress=False).path


def reverse_frames_shard(ds: Path):
    """Shard 0's frames table rewritten in reverse row order, its size and sha256 listed
    again in meta/shards.json (so only the clips' frame references are wrong); the
    original table."""
    import pyarrow.parquet as pq

    shard = ds / "shards" / "00000.frames.parquet"
    table = pq.ParquetFile(shard).read()
    pq.write_table(table.take(np.arange(table.num_rows)[::-1]), shard, row_group_size=8)
    relist(ds, "shards/00000.frames.parquet")
    return table


def relist(ds: Path, rel: str) -> None:
    """``ds``'s meta/shards.json lists the file ``rel`` with its size and sha256 as it is
    now (a shard a test wrote again)."""
    path = ds / rel
    entries = json.loads((ds / "meta" / "shards.json").read_text())
    for e in entries:
        if e["file"] == rel:
            e["bytes"] = path.stat().st_size
            e["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    (ds / "meta" / "shards.json").write_text(json.dumps(entries))


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory) -> Path:
    """100 two-frame clips (48 x 48 px) of a synthetic walk in 6 shards of unequal size."""
    from and_dataset.clips.segment import ClipConfig
    from and_dataset.shards.writer import SegmentConfig, build_dataset
    from and_dataset.synthetic import SynthOptions, synthesize

    tmp = tmp_path_factory.mktemp("synthetic_dataset")
    rec = synthesize(
        tmp / "rec", SynthOptions(seed=3, duration_s=5.05, image_size=128), progress=False
    ).path
    work = ingest_small(rec, tmp)
    cfg = SegmentConfig(
        clip=ClipConfig(1, 1, 0.05, 0.05),
        allow_unblurred=True,
        row_group_frames=8,
        shard_bytes=40_000,
    )
    build_dataset([work], tmp / "ds", cfg, progress=False)
    return tmp / "ds"


# Trainer tests: a model small enough that a step takes milliseconds on a CPU.
TINY = [
    "model.backbone=cnn",
    "model.image_size=32",
    "model.feature_size=8",
    "model.cnn_dim=8",
    "model.freeze_backbone=false",
    "model.T1=4",
    "model.T2=4",
    "model.grid_zyx=[16, 4, 16]",
    "model.voxel_m=[0.6, 0.5, 0.6]",
    "model.bev_dim=8",
    "model.head_dim=32",
    "train.allow_unblurred=true",
    "train.workers=0",
    "train.threads=1",
]


def build_train_dataset(tmp: Path) -> Path:
    """A small AND dataset for trainer tests: two 6 s synthetic walks at 64 px, one per
    location (plaza_a: train, plaza_b: val), clips of 4 past + 4 future frames."""
    from and_dataset.clips.segment import ClipConfig, SplitConfig
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.shards.writer import SegmentConfig, build_dataset
    from and_dataset.sources.folder import open_synthetic_recording
    from and_dataset.synthetic import SynthOptions, synthesize

    ingested = []
    for seed, location in ((1, "plaza_a"), (2, "plaza_b")):
        opts = SynthOptions(seed=seed, duration_s=6.0, image_size=64, frame_stride=3)
        rec = synthesize(tmp / f"rec{seed}", opts, progress=False).path
        res = ingest_recording(
            open_synthetic_recording(rec, location=location),
            tmp / f"work{seed}",
            IngestConfig(width=64, height=64, focal=20.0, every_s=0.15),
            progress=False,
        )
        ingested.append(res.path)
    cfg = SegmentConfig(
        clip=ClipConfig(past=4, future=4, step_s=0.15, stride_s=0.15),  # 3 frames at 20 fps
        split=SplitConfig(val_locations=("plaza_b",)),
        allow_unblurred=True,
    )
    build_dataset(ingested, tmp / "dataset", cfg, progress=False)
    return tmp / "dataset"


@pytest.fixture(scope="session")
def train_dataset(tmp_path_factory) -> Path:
    """The trainer tests' dataset (read-only: copy it before writing beside it)."""
    return build_train_dataset(tmp_path_factory.mktemp("train_data"))


def tree_digest(root: Path) -> dict[str, str]:
    """Every file under ``root`` (relative name -> sha256): what must survive, byte for byte."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def assert_overwrite_keeps_users_files(rerun, out: Path, kind) -> None:
    """``out``, a real output of ``kind``, is made of the files ``kind`` lists; a file of
    the user's put in it (at its top, and beside its deepest file of its own) makes
    ``rerun()`` (its command again with --overwrite, returning a click Result) refuse in
    one line naming that file, with nothing changed; without it the rerun replaces it. So
    does a copy of its deepest file in a folder of the user's beside it (a pattern of the
    kind names one folder level each)."""
    from and_dataset.core.atomic import foreign_file

    assert foreign_file(out, kind) is None
    deepest = max((p for p in out.rglob("*") if p.is_file()), key=lambda p: len(p.parts))
    for planted in (
        out / "NOTES.md",
        deepest.parent / "mine.txt",
        deepest.parent / "old" / deepest.name,
    ):
        planted.parent.mkdir(exist_ok=True)
        planted.write_text("the user's notes")
        before = tree_digest(out)
        r = rerun()
        lines = [ln for ln in r.output.splitlines() if ln.strip()]
        rel = planted.relative_to(out).as_posix()
        assert r.exit_code == 1 and len(lines) == 1, r.output
        assert f"holds {rel}, which this toolkit did not write" in lines[0], lines[0]
        assert tree_digest(out) == before
        planted.unlink()
    deepest.parent.joinpath("old").rmdir()
    r = rerun()
    assert r.exit_code == 0, r.output
    assert foreign_file(out, kind) is None
