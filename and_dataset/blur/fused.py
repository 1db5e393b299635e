"""Fused ingest + blur: each undistorted frame is searched for faces and blurred in memory,
then encoded once, so unblurred pixels never reach disk.

The blur log gets the record ``and-build blur`` would write: ``sha256_before`` is the
checksum of the frame as ingest alone would have stored it (encoded in memory, never
written), ``sha256_after`` that of the file on disk; both are equal when nothing was found.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from and_dataset.blur.anonymize import anonymize
from and_dataset.blur.centerface import CenterFaceSpec
from and_dataset.blur.engine import DetectorSpec, FrameOutcome
from and_dataset.blur.recording import BlurConfig, _record, write_summary
from and_dataset.blur.records import append_records
from and_dataset.core.errors import OutputError
from and_dataset.core.provenance import sha256_bytes


@dataclass(frozen=True)
class FusedBlur:
    """The detector and blur settings of a fused ingest (picklable, for frame workers)."""

    spec: DetectorSpec = field(default_factory=CenterFaceSpec)
    cfg: BlurConfig = field(default_factory=BlurConfig)

    def for_workers(self, workers: int) -> FusedBlur:
        """The cores shared out between ``workers`` processes, as ``Engine`` does."""
        if workers > 1 and not self.spec.threads:
            threads = max(1, (os.cpu_count() or 1) // workers)
            return replace(self, spec=replace(self.spec, threads=threads))
        return self

    def write_log(self, recording, files: list[str], frames: list, quality: int) -> dict:
        """The blur log of the frames ingest blurred with this (``write_blur_log``): ingest
        calls it on the object it was given, so that ingest needs no import of blur."""
        return write_blur_log(recording, files, frames, self, quality)

    def build(self) -> FrameBlurrer:
        """The detector of these settings, built once per process (loading and compiling
        the network takes about a second; a worker reuses it for every recording)."""
        if self not in _BUILT:
            _BUILT[self] = FrameBlurrer(self.spec.build(), self.cfg)
        return _BUILT[self]


_BUILT: dict[FusedBlur, FrameBlurrer] = {}


@dataclass(frozen=True)
class BlurredFrame:
    """What a fused frame task reports: the outcome for the blur log, and the detector."""

    outcome: FrameOutcome
    detector: dict


def _encode(bgr: np.ndarray, quality: int, path) -> bytes:
    ok, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise OutputError("JPEG encoding failed", path)
    return jpeg.tobytes()


class FrameBlurrer:
    """One detector, used frame by frame inside a frame worker."""

    def __init__(self, detector, cfg: BlurConfig):
        self.detector = detector
        self.cfg = cfg
        self.description = detector.describe()

    def encode(self, key: int, bgr: np.ndarray, quality: int, path) -> tuple[bytes, BlurredFrame]:
        """The JPEG to store (blurred where faces are) and its blur-log outcome."""
        found = self.detector.detect([bgr])[0]
        plain = _encode(bgr, quality, path)
        before = sha256_bytes(plain)
        data = (
            _encode(anonymize(bgr, found.boxes, self.cfg.style), quality, path)
            if len(found)
            else plain
        )
        outcome = FrameOutcome(
            key=int(key),
            path=str(path),
            out_path=str(path),
            sha256_before=before,
            sha256_after=sha256_bytes(data) if len(found) else before,
            boxes=found.to_json(),
            tmp=None,
            height=bgr.shape[0],
            width=bgr.shape[1],
        )
        return data, BlurredFrame(outcome, self.description)


def write_blur_log(
    recording, files: list[str], frames: list[BlurredFrame], fused: FusedBlur, quality: int
) -> dict:
    """The blur log and summary of a recording ingested with fused blur (``recording`` is
    the folder being built, with ``frames.parquet`` already in it); returns the summary."""
    if not frames:
        return {}
    detector = frames[0].detector
    cfg = replace(fused.cfg, jpeg_quality=quality)  # the frames were encoded at ingest's
    records = [
        _record(f.outcome, file, f.detector, cfg) for f, file in zip(frames, files, strict=True)
    ]
    append_records(recording, records)
    return write_summary(recording, detector, cfg, checked=len(frames), skipped=0)
