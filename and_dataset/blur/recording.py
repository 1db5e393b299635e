"""``blur`` over ingested recordings: frames blurred in place, a log record per frame.

Rerunning is safe: a frame whose latest log record matches the file on disk (same
sha256 as the record's ``sha256_after``) is skipped, so nothing is blurred twice, and a
frame whose file changed (re-ingested) is blurred again.
"""

from __future__ import annotations

import json
import os
import re
import stat
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from tqdm import tqdm

from and_dataset.blur.anonymize import BlurStyle
from and_dataset.blur.engine import TMP_SUFFIX, Engine, FrameJob, FrameOutcome
from and_dataset.blur.records import (
    LOG_VERSION,
    append_records,
    blur_folder,
    end_torn_line,
    read_blur_records,
    stored_frames,
    summary_path,
)
from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.locks import hold
from and_dataset.core.provenance import sha256_file
from and_dataset.core.safe_files import sync_dir, write_atomic
from and_dataset.core.version import __version__
from and_dataset.ingest.ingested import find_recordings


@dataclass(frozen=True)
class BlurConfig:
    """Blur parameters shared by every mode."""

    style: BlurStyle = field(default_factory=BlurStyle)
    batch_size: int = 8  # images per detector call
    jpeg_quality: int = 95  # for re-encoding a blurred JPEG frame

    def check(self) -> None:
        try:
            self.style.check()
        except ValueError as exc:
            raise InputError(str(exc)) from exc
        if self.batch_size < 1:
            raise InputError(f"--batch-size must be at least 1, got {self.batch_size}")
        if not 1 <= self.jpeg_quality <= 100:
            raise InputError(f"--jpeg-quality must be 1..100, got {self.jpeg_quality}")


@dataclass(frozen=True)
class RecordingBlurResult:
    name: str
    path: Path
    frames: int  # stored frames of the recording
    checked: int  # frames the detector looked at in this run
    skipped: int  # frames already blurred (matching log record)
    frames_with_detections: int  # over the whole recording
    boxes: int  # over the whole recording
    seconds: float


def _record(outcome: FrameOutcome, file: str, detector: dict, cfg: BlurConfig) -> dict:
    record = {
        "v": LOG_VERSION,
        "frame_index": outcome.key,
        "file": file,
        "backend": detector["backend"],
        "models": {k: m["sha256"] for k, m in detector["models"].items()},
        "thresholds": detector["thresholds"],
        "working_size": detector["working_size"],
        "style": cfg.style.to_dict(),
        "jpeg_quality": cfg.jpeg_quality if outcome.blurred else None,
        "image_hw": [outcome.height, outcome.width],
        "boxes": outcome.boxes,
        "blurred": outcome.blurred,
        "sha256_before": outcome.sha256_before,
        "sha256_after": outcome.sha256_after,
        "utc": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    if detector.get("licences"):  # models under a licence of their own (platedet: AGPL-3.0)
        record["licences"] = detector["licences"]
    return record


# The engine's temporary name of a blurred frame: ".<frame file>.<pid>.blurtmp".
_TEMPORARY = re.compile(rf"\.(?P<frame>.+)\.[0-9]+{re.escape(TMP_SUFFIX)}")


def _remove_stale_temporaries(recording: Path, files: list[str]) -> None:
    """Remove the blurred frames a killed blur left before their rename: regular files
    with the engine's temporary name of a listed frame. Any other name, a folder or a
    link is left alone (one in the way of a temporary file is refused when it is made)."""
    frames: dict[Path, set[str]] = {}
    for f in files:
        frames.setdefault((recording / f).parent, set()).add(Path(f).name)
    for folder, names in frames.items():
        for tmp in folder.glob(f".*{TMP_SUFFIX}"):
            own = _TEMPORARY.fullmatch(tmp.name)
            if own is None or own["frame"] not in names:
                continue
            try:
                if stat.S_ISREG(os.lstat(tmp).st_mode):
                    tmp.unlink()  # a name removed, never a link followed
            except FileNotFoundError:
                continue
            except OSError as exc:
                raise OutputError(
                    f"cannot remove a killed blur's temporary frame ({exc.strerror})", tmp
                ) from exc


def blur_recording(
    recording: Path | str, engine: Engine, cfg: BlurConfig, progress: bool = True
) -> RecordingBlurResult:
    """Blur every stored frame of one ingested recording that is not blurred yet, holding
    the recording's lock (a second writer of it refuses, whichever folder it was given)."""
    with hold(recording, "recording"):
        blur_folder(recording, make=False)  # a link planted there: refused, nothing written
        end_torn_line(recording)  # a crash's cut record: the next one starts a line
        return _blur_recording(Path(recording), engine, cfg, progress)


def _blur_recording(
    recording: Path, engine: Engine, cfg: BlurConfig, progress: bool
) -> RecordingBlurResult:
    start = time.perf_counter()
    indices, files = stored_frames(recording)
    file_of = dict(zip(indices, files, strict=True))
    _remove_stale_temporaries(recording, files)
    records = read_blur_records(recording)
    jobs = []
    for index, file in zip(indices, files, strict=True):
        path = recording / file
        if not path.is_file():
            raise InputError("frame listed in frames.parquet is missing", path)
        rec = records.get(index)
        if rec is not None and rec.file == file and sha256_file(path) == rec.sha256_after:
            continue
        jobs.append(FrameJob(index, str(path), str(path)))
    batches = [jobs[i : i + cfg.batch_size] for i in range(0, len(jobs), cfg.batch_size)]
    bar = tqdm(
        total=len(jobs),
        desc=f"blur {recording.name}",
        unit="frame",
        disable=not progress or not jobs,
    )
    detector, renamed_in = None, set()
    try:
        for outcomes, detector in engine.run(batches, cfg.style, cfg.jpeg_quality):
            # log first, then replace: the log never lags behind the frames on disk
            append_records(recording, [_record(o, file_of[o.key], detector, cfg) for o in outcomes])
            for o in outcomes:
                if o.tmp is not None:
                    os.replace(o.tmp, o.out_path)
                    renamed_in.add(Path(o.out_path).parent)
            bar.update(len(outcomes))
    finally:
        bar.close()
    for folder in renamed_in:  # the renames on disk before the summary says complete
        sync_dir(folder)
    summary = write_summary(
        recording, detector, cfg, checked=len(jobs), skipped=len(indices) - len(jobs)
    )
    return RecordingBlurResult(
        recording.name,
        recording,
        len(indices),
        len(jobs),
        len(indices) - len(jobs),
        summary["frames_with_detections"],
        summary["boxes"],
        time.perf_counter() - start,
    )


def write_summary(
    recording: Path, detector: dict | None, cfg: BlurConfig, checked: int, skipped: int
) -> dict:
    """Per-recording counts over the whole log (latest record of each stored frame)."""
    indices, files = stored_frames(recording)
    records = read_blur_records(recording)
    latest = [records[i] for i in indices if i in records]
    labels = Counter(b["label"] for r in latest for b in r.boxes)
    summary = {
        "frames": len(indices),
        "frames_with_record": len(latest),
        "frames_with_detections": sum(1 for r in latest if r.boxes),
        "boxes": sum(len(r.boxes) for r in latest),
        "boxes_by_label": dict(labels),
        "backends": sorted({r.backend for r in latest}),
        "model_sha256": sorted({r.model_sha256 for r in latest}),
        "this_run": {
            "checked": checked,
            "skipped_already_blurred": skipped,
            "detector": detector,
            "config": asdict(cfg),
        },
        "tool": {"and_toolkit": __version__},
        "utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "complete": len(latest) == len(indices),
    }
    blur_folder(recording)
    path = summary_path(recording)
    try:
        write_atomic(path, json.dumps(summary, indent=2).encode())
    except OSError as exc:
        raise OutputError(f"cannot write the blur summary ({exc.strerror})", path) from exc
    return summary


def blur_work(
    work: Path | str, engine: Engine, cfg: BlurConfig, progress: bool = True
) -> tuple[list[RecordingBlurResult], list[Path]]:
    """Blur every complete recording in ``work``; returns results and skipped incomplete ones."""
    cfg.check()
    complete, incomplete = find_recordings(work)
    if not complete:
        raise InputError("no complete ingested recording here (run and-build ingest first)", work)
    return [blur_recording(r, engine, cfg, progress) for r in complete], incomplete
