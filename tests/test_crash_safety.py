"""SIGKILL `and-build run` at chosen moments in ingest, blur and segment, rerun each time:
the readers never accept a partial file, and the final dataset is byte-identical to an
uninterrupted build's.

Each kill is placed by what the build has written, not by a clock: ingest is killed when its
.partial folder holds a random share of a recording's files, blur when its logs have grown
by a random number of whole batches (never all that is left), segment after a random share
of the reference run's own segment time. A slow or fast machine moves the moments, not the
stage they land in.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from and_dataset.blur.records import read_blur_records, unblurred_frames
from and_dataset.core.errors import InputError
from and_dataset.core.provenance import sha256_file
from and_dataset.ingest.ingested import find_recordings, read_ingested
from and_dataset.shards.reader import AndDataset
from and_dataset.shards.validate import validate_dataset
from and_dataset.synthetic import SynthOptions, synthesize

KILLS_PER_STAGE = 5
TIME_LIMIT_S = 240.0


class Attempt:
    """One `and-build run` in its own process group, its stdout read as it comes."""

    def __init__(self, site: Path, work: str, out: str):
        args = ["run", "--manifest", "m.toml", "--work", work, "--out", out, "--overwrite"]
        # --separate-blur: the blur stage of its own, killed like the others (the default
        # fused blur writes inside ingest's own .partial folder, killed as ingest).
        args += ["--test-locations", "station", "--frame-workers", "1", "--quiet"]
        args += ["--separate-blur"]
        code = "import sys; from and_cli.build import main; sys.exit(main())"
        self.proc = subprocess.Popen(
            [sys.executable, "-c", code, *args],
            cwd=site,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            start_new_session=True,
        )
        self.lines: list[str] = []
        self.times: list[float] = []  # monotonic arrival time of each line
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.times.append(time.monotonic())
            self.lines.append(line)

    def saw(self, prefix: str) -> bool:
        return any(line.startswith(prefix) for line in self.lines)

    def seen_at(self, prefix: str) -> float:
        return next(
            t for t, line in zip(self.times, self.lines, strict=True) if line.startswith(prefix)
        )

    def kill(self) -> bool:
        """SIGKILL the whole group; True when it was still running."""
        alive = self.proc.poll() is None
        if alive:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.finish()
        return alive

    def finish(self) -> int:
        code = self.proc.wait()
        self.ended = time.monotonic()
        self._reader.join()
        self.stderr = self.proc.stderr.read()
        return code


def wait_for(condition, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.01)
    return False


def check_readers(site: Path) -> None:
    """What a reader accepts after a kill is whole: complete recordings decode, their blur
    logs read, temporaries are never listed, a dataset present validates."""
    work = site / "work"
    if work.is_dir():
        complete, incomplete = find_recordings(work)
        assert not [p for p in complete + incomplete if p.name.startswith(".")]
        for path in complete:
            ing = read_ingested(path)
            for i in range(len(ing)):
                assert ing.image(i).shape == (512, 512, 3)
            read_blur_records(path)
    if (site / "ds").exists():
        report = validate_dataset(site / "ds")
        assert report.ok, report.problems
        AndDataset(site / "ds").clips()


def stage_now(site: Path, attempt: Attempt) -> str:
    if attempt.saw("blurred   walk2"):
        return "segment"
    if attempt.saw("summary:"):
        return "blur"
    if list((site / "work").glob(".*.partial")):
        return "ingest"
    return "startup"


def partial_files(work: Path) -> int:
    """Files in the largest ingest .partial folder under ``work`` (0 when none); a folder
    renamed away while it is counted counts what was seen (os.walk skips what vanished)."""
    counts = [sum(len(files) for _, _, files in os.walk(p)) for p in work.glob(".*.partial")]
    return max(counts, default=0)


def log_lines(work: Path) -> int:
    """Records in every blur log of the complete recordings under ``work``."""
    total = 0
    for log in work.glob("[!.]*/blur/log.jsonl"):
        try:
            total += len(log.read_bytes().splitlines())
        except FileNotFoundError:  # an ingest's .partial renamed in the instant: none yet
            pass
    return total


def ingested(work: Path) -> int:
    return len(find_recordings(work)[0]) if work.is_dir() else 0


def dataset_bytes(root: Path) -> dict[str, bytes]:
    """Every file of a dataset, ``meta/`` included (the ingest manifests' hashes in
    meta/recordings.json leave their creation and run times out)."""
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.mark.slow
def test_sigkill_at_random_moments_then_rerun_gives_the_same_dataset(tmp_path):
    start = time.monotonic()
    rng = np.random.default_rng(8)
    for seed in (1, 2):
        opts = SynthOptions(seed=seed, duration_s=7.0, image_size=128, frame_stride=6)
        synthesize(tmp_path / "recs", opts, name=f"walk{seed}", progress=False)
    (tmp_path / "m.toml").write_text(
        '[[recording]]\nfolder = "recs/walk1"\nlocation = "plaza"\n\n'
        '[[recording]]\nfolder = "recs/walk2"\nlocation = "station"\n'
    )
    reference = Attempt(tmp_path, "ref_work", "ref_ds")
    assert reference.finish() == 0, reference.stderr

    ref_files = sum(1 for f in (tmp_path / "ref_work" / "walk2").rglob("*") if f.is_file())
    segment_s = reference.ended - reference.seen_at("blurred   walk2")
    batch = 8  # BlurConfig's default batch_size: the log grows a batch at a time
    work = tmp_path / "work"

    kills = {"startup": 0, "ingest": 0, "blur": 0, "segment": 0, "segment, dataset half built": 0}
    for target in ("ingest", "blur", "segment"):
        tries = 0
        while kills[target] < KILLS_PER_STAGE and tries < 3 * KILLS_PER_STAGE:
            if time.monotonic() - start > TIME_LIMIT_S or (
                target == "ingest" and ingested(work) == 2
            ):
                break  # out of time, or nothing left to ingest
            tries += 1
            if target == "ingest":
                at = int(rng.integers(0, ref_files * 9 // 10))
                attempt = Attempt(tmp_path, "work", "ds")
                wait_for(lambda n=at: partial_files(work) > n, 60)
            elif target == "blur":
                # whole batches into the blur, leaving at least one still to detect
                # frames with no log record: a lower bound on what is left (a frame logged
                # but not yet replaced when killed is blurred again)
                left = sum(len(unblurred_frames(p, verify=False)) for p in find_recordings(work)[0])
                at = batch * int(rng.integers(0, max(1, (left - batch) // batch + 1)))
                before = log_lines(work)
                attempt = Attempt(tmp_path, "work", "ds")
                wait_for(
                    lambda a=attempt, n=before + at: a.saw("summary:") and log_lines(work) >= n,
                    120,
                )
            elif tries % 2:
                attempt = Attempt(tmp_path, "work", "ds")
                wait_for((tmp_path / ".ds.partial").is_dir, 120)  # the dataset half built
            else:
                attempt = Attempt(tmp_path, "work", "ds")
                seen = wait_for(lambda a=attempt: a.saw("blurred   walk2"), 120)
                time.sleep(rng.uniform(0.0, 0.8 * segment_s) if seen else 0.0)
            stage = stage_now(tmp_path, attempt)
            building = (tmp_path / ".ds.partial").is_dir()
            if attempt.kill():
                kills[stage] += 1
                kills["segment, dataset half built"] += stage == "segment" and building
            else:
                assert attempt.proc.returncode == 0, attempt.stderr
            check_readers(tmp_path)

    final = Attempt(tmp_path, "work", "ds")
    assert final.finish() == 0, final.stderr
    check_readers(tmp_path)
    print(f"kills per stage: {kills}; {time.monotonic() - start:.0f} s")
    assert sum(kills[k] for k in ("startup", "ingest", "blur", "segment")) >= 15, kills
    assert min(kills["ingest"], kills["blur"], kills["segment"]) >= 2, kills
    assert kills["segment, dataset half built"] >= 1, kills
    ours, ref = dataset_bytes(tmp_path / "ds"), dataset_bytes(tmp_path / "ref_ds")
    assert sorted(ours) == sorted(ref)
    assert [k for k in ours if ours[k] != ref[k]] == []
    assert not list(tmp_path.glob(".ds.*")) and not list((tmp_path / "work").glob(".*.partial"))


def test_readers_refuse_a_truncated_shard(tmp_path):
    """The reader side of crash safety: a shard cut short is an error, never short data."""
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.shards.writer import SegmentConfig, build_dataset
    from and_dataset.sources.folder import open_synthetic_recording

    opts = SynthOptions(seed=3, duration_s=7.0, image_size=64, frame_stride=6)
    rec = synthesize(tmp_path / "recs", opts, progress=False).path
    ingest_recording(
        open_synthetic_recording(rec),
        tmp_path / "work",
        IngestConfig(width=64, height=64, focal=20.0),
        progress=False,
    )
    ds = tmp_path / "ds"
    build_dataset(
        [tmp_path / "work" / rec.name], ds, SegmentConfig(allow_unblurred=True), progress=False
    )
    shard = ds / "shards" / "00000.clips.parquet"
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    with pytest.raises(InputError, match="bytes where meta/shards.json lists"):
        AndDataset(ds).clips()
    assert not validate_dataset(ds).ok
    # Listed with its new size and sha256 (a cut copy of a dataset and its meta), the
    # Parquet reader still refuses it.
    listing = ds / "meta" / "shards.json"
    entries = json.loads(listing.read_text())
    for e in entries:
        if e["file"] == "shards/00000.clips.parquet":
            e["bytes"], e["sha256"] = shard.stat().st_size, sha256_file(shard)
    listing.write_text(json.dumps(entries))
    with pytest.raises(InputError, match="truncated or corrupt"):
        AndDataset(ds).clips()
