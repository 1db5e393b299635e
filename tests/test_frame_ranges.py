"""Frame ranges: a recording ingested as many ranges (in any order of completion) is the
same bytes as one ``ingest_recording``; a range that fails fails its recording only."""

from __future__ import annotations

import json
import os
import pickle
import shutil
from pathlib import Path

import pytest

from and_dataset.blur.fused import FusedBlur
from and_dataset.core.executors import LocalExecutor, call
from and_dataset.ingest.frame_ranges import split
from and_dataset.ingest.ingested import is_complete
from and_dataset.ingest.ranged import ingest_in_ranges
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.sources.manifest import RecordingEntry
from and_dataset.synthetic import SynthOptions, synthesize

CFG = IngestConfig(width=96, height=96, focal=30.0)
TIMES = ("created_utc", "seconds_frames", "utc")  # when and how long: differ between runs


def recording_bytes(folder: Path) -> dict[str, bytes]:
    """Every file of an ingested recording; in JSON and JSON-lines files the creation
    times and run times (``TIMES``) are left out."""
    files = {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        data = path.read_bytes()
        if path.suffix == ".json":
            data = _drop_times(data)
        elif path.suffix == ".jsonl":
            data = b"\n".join(_drop_times(line) for line in data.splitlines())
        files[str(path.relative_to(folder))] = data
    return files


def _drop_times(data: bytes) -> bytes:
    obj = json.loads(data)
    for key in TIMES:
        obj.pop(key, None)
    return json.dumps(obj, sort_keys=True).encode()


class Reversed(LocalExecutor):
    """Takes every item first (as Ray submits them all), then runs them last to first:
    ranges complete out of frame order."""

    def as_completed(self, fn, items):
        items = list(items)
        for n in reversed(range(len(items))):
            yield n, call(fn, items[n])


@pytest.fixture(scope="module")
def recs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ranges")
    for seed in (1, 2):
        opts = SynthOptions(seed=seed, duration_s=5.0, image_size=128, frame_stride=6)
        synthesize(root / "recs", opts, name=f"walk{seed}", progress=False)
    return root / "recs"


def _entries(recs: Path) -> list[RecordingEntry]:
    return [RecordingEntry(f"walk{s}", "plaza", "train", folder=recs / f"walk{s}") for s in (1, 2)]


def test_split_covers_every_frame_once_in_balanced_ranges():
    for n, size in [(1, 7), (7, 7), (8, 7), (20, 7), (200, 256), (513, 256)]:
        ranges = split(n, size)
        assert [i for a, b in ranges for i in range(a, b)] == list(range(n))
        lengths = [b - a for a, b in ranges]
        assert max(lengths) <= size and max(lengths) - min(lengths) <= 1
        assert len(ranges) == -(-n // size)  # the fewest that fit


@pytest.mark.parametrize("blur", [False, True], ids=["plain", "fused-blur"])
def test_ranges_give_the_bytes_of_one_ingest(recs, tmp_path, blur):
    fused = FusedBlur() if blur else None
    whole = {}
    for entry in _entries(recs):
        res = ingest_recording(entry.open(), tmp_path / "whole", CFG, False, blur=fused)
        whole[entry.name] = recording_bytes(res.path)
    with Reversed() as ex:
        results = ingest_in_ranges(_entries(recs), tmp_path / "split", CFG, ex, 7, blur=fused)
    assert [(name, err) for name, _, err in results] == [("walk1", None), ("walk2", None)]
    for name, res, _ in results:
        assert res.frames > 2 * 7  # three ranges or more, completed last to first
        ours = recording_bytes(res.path)
        assert sorted(ours) == sorted(whole[name])
        assert any(k.startswith("blur/") for k in ours) == blur
        assert [k for k in ours if ours[k] != whole[name][k]] == []


def test_a_failing_range_fails_its_recording_only(recs, tmp_path):
    bad = shutil.copytree(recs / "walk2", tmp_path / "walk2")
    frames = sorted((bad / "rgb").glob("*.jpg"))
    corrupt = frames[len(frames) // 2]
    corrupt.write_bytes(corrupt.read_bytes()[:200])  # truncated: cannot be decoded
    entries = [_entries(recs)[0], RecordingEntry("walk2", "plaza", "train", folder=bad)]
    work = tmp_path / "work"
    with LocalExecutor() as ex:
        results = ingest_in_ranges(entries, work, CFG, ex, 7)
    (_, res1, err1), (_, res2, err2) = results
    assert err1 is None and is_complete(res1.path)
    assert res2 is None and err2.startswith("walk2 frames ")
    assert f"{corrupt}: frame image cannot be decoded" in err2 and "\n" not in err2
    # nothing of walk2 is left, not even its build folder
    assert sorted(p.name for p in work.iterdir()) == [".and-work.json", "walk1"]


class Pickling(LocalExecutor):
    """Shares by pickling, as Ray's object store does: the frame source reopens."""

    def share(self, obj):
        return pickle.loads(pickle.dumps(obj))


def test_vrs_recording_in_ranges_of_a_pickled_source(aea_vrs, tmp_path):
    from conftest import write_retimed_mps

    mps_dir, _ = write_retimed_mps(aea_vrs, tmp_path / "mps")
    entry = RecordingEntry("aea", "bedroom", "train", vrs=aea_vrs, mps=mps_dir)
    cfg = IngestConfig(width=128, height=128, focal=37.5, decoder="jpeg")
    whole = ingest_recording(entry.open(), tmp_path / "whole", cfg, progress=False)
    with Pickling() as ex:
        [(_, res, err)] = ingest_in_ranges([entry], tmp_path / "split", cfg, ex, 3)
    assert err is None and res.frames == whole.frames > 3
    ours, ref = recording_bytes(res.path), recording_bytes(whole.path)
    assert sorted(ours) == sorted(ref)
    assert [k for k in ours if ours[k] != ref[k]] == []


def _pid(_item) -> int:
    return os.getpid()


def test_local_pool_starts_only_for_enough_work():
    """Below ``start_at`` the items run here, in order; from it on, on the pool's processes,
    every item once."""
    from and_dataset.core.executors import ProcessExecutor

    with ProcessExecutor(2, start_at=5) as ex:
        small = list(ex.as_completed(_pid, range(4)))
    assert [n for n, _ in small] == [0, 1, 2, 3]
    assert all(o.value == os.getpid() for _, o in small)
    with ProcessExecutor(2, start_at=5) as ex:
        big = list(ex.as_completed(_pid, range(12)))
    assert sorted(n for n, _ in big) == list(range(12))
    assert all(o.error is None and o.value != os.getpid() for _, o in big)
