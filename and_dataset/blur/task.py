"""Blur as a per-recording task for an executor (``and-build run``, local processes or Ray):
one CenterFace engine per worker process, started on the first task and kept."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from and_dataset.blur.centerface import centerface_at
from and_dataset.blur.engine import Engine
from and_dataset.blur.plates import FacesAndPlatesSpec
from and_dataset.blur.recording import BlurConfig, blur_recording
from and_dataset.core.executors import on_close

_ENGINES: dict[int, Any] = {}  # detector processes per worker count, kept across tasks


def _engine(
    workers: int,
    plates: bool = False,
    face_threshold: float | None = None,
    zoom: bool = True,
    precision: str = "auto",
):
    """One CenterFace engine (with the plate detector for ``plates``; at ``face_threshold``
    where given; without the zoom check for ``zoom`` False; at ``precision``) per process,
    worker count and detector: Ray workers load it once."""
    key = (workers, plates, face_threshold, zoom, precision)
    if key not in _ENGINES:
        faces = centerface_at(face_threshold, zoom, precision)
        spec = FacesAndPlatesSpec(faces) if plates else faces
        _ENGINES[key] = Engine(spec, workers).__enter__()
        on_close(close_engines)
    return _ENGINES[key]


def close_engines() -> None:
    """Stop the detector processes this process started."""
    while _ENGINES:
        _, engine = _ENGINES.popitem()
        engine.__exit__(None, None, None)


@dataclass(frozen=True)
class BlurTask:
    """Blur one ingested recording (``and-build blur``'s defaults, CenterFace, at
    ``face_threshold`` where given; with ``plates``, licence plates too)."""

    workers: int = 1
    progress: bool = False
    plates: bool = False
    face_threshold: float | None = None
    zoom_check: bool = True
    precision: str = "auto"

    def __call__(self, recording: Path):
        engine = _engine(
            self.workers, self.plates, self.face_threshold, self.zoom_check, self.precision
        )
        return blur_recording(recording, engine, BlurConfig(), self.progress)
