"""The blur log of an ingested recording, and the privacy guard's questions about it.

``<recording>/blur/log.jsonl`` holds one JSON record per blurred (or checked) frame,
appended before the blurred file replaces the original, so the log never claims less
than what is on disk. The latest record of a frame wins. A record holds the detector
backend, its model checksums, thresholds, the boxes and the frame file's sha256 before
and after; a frame with no detection still gets one (``boxes`` empty, file unchanged).

A frame counts as blurred when its latest record's ``sha256_after`` equals the checksum
of the file now on disk: a re-ingested (new, unblurred) file does not match.

Every function takes the recording as its folder (a path) or as the ``IngestedRecording``
that ``and_dataset.read_ingested`` returns.
"""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq

from and_dataset.core.errors import InputError
from and_dataset.core.provenance import sha256_file
from and_dataset.core.safe_files import open_append, open_regular, refuse_link
from and_dataset.core.untrusted import check_listed_files
from and_dataset.ingest.ingested import IngestedRecording

BLUR_DIR = "blur"
LOG_NAME = "log.jsonl"
SUMMARY_NAME = "summary.json"
LOG_VERSION = 1

Recording = Path | str | IngestedRecording


def folder_of(recording: Recording) -> Path:
    """The folder of ``recording``: a path as it is, an ``IngestedRecording``'s ``path``."""
    return recording.path if isinstance(recording, IngestedRecording) else Path(recording)


@dataclass(frozen=True)
class BlurRecord:
    """The latest blur record of one frame."""

    frame_index: int
    file: str  # path of the frame file relative to the recording folder
    backend: str  # "centerface" or "egoblur"
    models: dict  # label -> sha256 of the model file that looked at this frame
    thresholds: dict
    boxes: list  # [{"label", "score", "xyxy"}], pixels of the stored frame
    sha256_before: str
    sha256_after: str
    raw: dict  # the whole JSON record

    @property
    def model_sha256(self) -> str:
        """One string naming every model checksum, e.g. ``face:ab12...``."""
        return ",".join(f"{k}:{v}" for k, v in sorted(self.models.items()))

    @property
    def n_boxes(self) -> int:
        return len(self.boxes)

    def matches(self, recording: Recording) -> bool:
        """True when the frame file on disk is the one this record wrote (or checked)."""
        path = folder_of(recording) / self.file
        return path.is_file() and sha256_file(path) == self.sha256_after

    @staticmethod
    def from_json(obj: dict) -> BlurRecord:
        return BlurRecord(
            frame_index=int(obj["frame_index"]),
            file=obj["file"],
            backend=obj["backend"],
            models=dict(obj["models"]),
            thresholds=dict(obj["thresholds"]),
            boxes=list(obj["boxes"]),
            sha256_before=obj["sha256_before"],
            sha256_after=obj["sha256_after"],
            raw=obj,
        )


def log_path(recording: Recording) -> Path:
    return folder_of(recording) / BLUR_DIR / LOG_NAME


def summary_path(recording: Recording) -> Path:
    return folder_of(recording) / BLUR_DIR / SUMMARY_NAME


def read_blur_records(recording: Recording) -> dict[int, BlurRecord]:
    """Latest record per ``frame_index`` ({} when the recording was never blurred)."""
    path = log_path(recording)
    if not path.is_file():
        return {}
    records: dict[int, BlurRecord] = {}
    data = path.read_bytes()
    lines = data.split(b"\n")
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = BlurRecord.from_json(json.loads(line))
        except (ValueError, KeyError, TypeError, RecursionError) as exc:
            if n == len(lines):  # a last line cut short by a crash: its file was not replaced
                break
            raise InputError(f"blur log line {n} is not a valid blur record ({exc})", path) from exc
        records[record.frame_index] = record
    return records


def blur_folder(recording: Recording, make: bool = True) -> Path:
    """``<recording>/blur`` (made if absent, with ``make``); a symlink or anything but a
    folder there, or at the log or summary inside, is refused by name, never followed."""
    folder = folder_of(recording) / BLUR_DIR
    _refuse_unless(folder, stat.S_ISDIR, "the blur log folder")
    if make:
        folder.mkdir(exist_ok=True)
    _refuse_unless(folder / LOG_NAME, stat.S_ISREG, "the blur log")
    _refuse_unless(folder / SUMMARY_NAME, stat.S_ISREG, "the blur summary")
    return folder


def _refuse_unless(path: Path, is_kind, what: str) -> None:
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    if stat.S_ISLNK(mode) or not is_kind(mode):
        raise refuse_link(path, what)


def append_records(recording: Recording, records: Iterable[dict]) -> None:
    """Append JSON records and flush them to disk (before the blurred files replace frames)."""
    path = blur_folder(recording) / LOG_NAME
    text = "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in records)
    with open_append(path, create=True, what="the blur log") as fh:
        fh.write(text.encode("utf-8"))
        fh.flush()
        os.fsync(fh.fileno())


def end_torn_line(recording: Recording) -> None:
    """A last line a crash cut short (no newline) is dropped, so that the next record
    starts a line of its own; one that is a whole record only gets its newline. For a
    writer holding the recording's lock; earlier lines are left as they are."""
    fd = open_regular(log_path(recording), os.O_RDWR, "the blur log")
    if fd is None:
        return
    try:
        size = os.fstat(fd).st_size
        start = size
        while start > 0:  # back to the last newline, a block at a time
            offset = max(0, start - (1 << 16))
            block = os.pread(fd, start - offset, offset)
            if (nl := block.rfind(b"\n")) >= 0:
                start = offset + nl + 1
                break
            start = offset
        tail = os.pread(fd, size - start, start)
        if not tail:
            return
        try:
            BlurRecord.from_json(json.loads(tail))
            os.pwrite(fd, b"\n", size)
        except (ValueError, KeyError, TypeError, RecursionError):
            os.ftruncate(fd, start)  # its frame was never replaced: blurred again
        os.fsync(fd)
    finally:
        os.close(fd)


def stored_frames(recording: Recording) -> tuple[list[int], list[str]]:
    """``frame_index`` and relative ``file`` of every stored frame (frames.parquet)."""
    folder = folder_of(recording)
    path = folder / "frames.parquet"
    try:
        table = pq.read_table(path, columns=["frame_index", "file"])
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"cannot read frame_index and file columns ({exc})", path) from exc
    files = table["file"].to_pylist()
    check_listed_files(folder, files, "frames", path)
    return table["frame_index"].to_pylist(), files


def frame_has_blur_record(recording: Recording, frame_index: int, *, verify: bool = True) -> bool:
    """Whether frame ``frame_index`` has a blur record (that matches the file, if ``verify``)."""
    record = read_blur_records(recording).get(int(frame_index))
    if record is None:
        return False
    return record.matches(recording) if verify else True


def unblurred_frames(recording: Recording, *, verify: bool = True) -> list[int]:
    """``frame_index`` of the stored frames without a (matching, if ``verify``) blur record."""
    recording = folder_of(recording)
    records = read_blur_records(recording)
    missing = []
    for index, file in zip(*stored_frames(recording), strict=True):
        record = records.get(int(index))
        if record is None or record.file != file or (verify and not record.matches(recording)):
            missing.append(int(index))
    return missing
