"""Detect and blur batches of image files, in this process or in a pool of workers.

A worker reads a batch of files, runs the detector on all of them at once, blurs what it
found and writes each blurred image to a temporary file in its output folder. The caller
logs the outcome first and then moves the temporary file over the output with
``os.replace`` (atomic on POSIX), so a crash never leaves a half-written frame.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from and_dataset.blur.anonymize import BlurStyle, anonymize
from and_dataset.blur.centerface import CenterFaceSpec
from and_dataset.blur.egoblur import EgoBlurSpec
from and_dataset.blur.plates import FacesAndPlatesSpec
from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.interrupts import ignore_sigint, sigint_held
from and_dataset.core.provenance import sha256_bytes
from and_dataset.core.safe_files import create_exclusive

DetectorSpec = CenterFaceSpec | EgoBlurSpec | FacesAndPlatesSpec
TMP_SUFFIX = ".blurtmp"


@dataclass(frozen=True)
class FrameJob:
    key: int  # the caller's id of the image (frame_index for ingested frames)
    path: str  # image to read
    out_path: str  # where the result goes (== path to blur in place)


@dataclass(frozen=True)
class FrameOutcome:
    key: int
    path: str
    out_path: str
    sha256_before: str
    sha256_after: str
    boxes: list  # Detections.to_json()
    tmp: str | None  # temporary file to os.replace over out_path; None: nothing to move
    height: int
    width: int

    @property
    def blurred(self) -> bool:
        return self.sha256_after != self.sha256_before


def temp_path(out_path: str) -> str:
    """A temporary name beside ``out_path`` (same folder, so os.replace is atomic)."""
    head, tail = os.path.split(out_path)
    return os.path.join(head, f".{tail}.{os.getpid()}{TMP_SUFFIX}")


def encode_like(path: str, image: np.ndarray, jpeg_quality: int) -> bytes:
    """Encode ``image`` in the format of ``path``'s extension (JPEG at ``jpeg_quality``)."""
    ext = os.path.splitext(path)[1].lower() or ".jpg"
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if ext in (".jpg", ".jpeg") else []
    try:
        ok, buf = cv2.imencode(ext, image, params)
    except cv2.error as exc:
        raise OutputError(f"cannot encode an image as {ext}", path) from exc
    if not ok:
        raise OutputError(f"cannot encode an image as {ext}", path)
    return buf.tobytes()


def _ext(path: str) -> str:
    ext = os.path.splitext(path)[1].lower()
    return ".jpg" if ext == ".jpeg" else ext


def decode_file(path: str) -> tuple[bytes, np.ndarray]:
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError as exc:
        raise InputError("image file not found", path) from exc
    except OSError as exc:
        raise InputError(f"cannot read the image file ({exc.strerror})", path) from exc
    if not data:
        raise InputError("image file is empty (0 bytes)", path)
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        image = None
    if image is None or image.dtype != np.uint8:
        raise InputError("not an 8-bit image OpenCV can decode", path)
    return data, image


def process_batch(
    detector, jobs: list[FrameJob], style: BlurStyle, jpeg_quality: int
) -> list[FrameOutcome]:
    """Detect on every image of ``jobs`` in one call, blur, write temporaries."""
    decoded = [decode_file(job.path) for job in jobs]
    found = detector.detect([image for _, image in decoded])
    outcomes = []
    for job, (data, image), dets in zip(jobs, decoded, found, strict=True):
        before = sha256_bytes(data)
        tmp = None
        after = before
        if len(dets):
            out = encode_like(job.out_path, anonymize(image, dets.boxes, style), jpeg_quality)
            after = sha256_bytes(out)
        elif job.out_path != job.path:
            same_format = _ext(job.path) == _ext(job.out_path)
            # nothing found: the output is the input, byte for byte (re-encoded only to
            # change format)
            out = data if same_format else encode_like(job.out_path, image, jpeg_quality)
            after = sha256_bytes(out)
        if len(dets) or job.out_path != job.path:
            tmp = temp_path(job.out_path)
            try:
                with os.fdopen(create_exclusive(Path(tmp)), "wb") as fh:
                    fh.write(out)
                    fh.flush()
                    os.fsync(fh.fileno())  # on disk before its rename over the frame
            except OSError as exc:
                raise OutputError(f"cannot write ({exc.strerror})", job.out_path) from exc
        outcomes.append(
            FrameOutcome(
                job.key,
                job.path,
                job.out_path,
                before,
                after,
                dets.to_json(),
                tmp,
                image.shape[0],
                image.shape[1],
            )
        )
    return outcomes


# -- worker processes ---------------------------------------------------------------------

_WORKER: dict = {}


def _init_worker(spec: DetectorSpec) -> None:
    ignore_sigint()  # Ctrl-C: the main process stops the pool
    cv2.setNumThreads(spec.threads)
    try:
        _WORKER["detector"] = spec.build()
    except Exception as exc:  # reported by the first task: a failing initializer respawns
        _WORKER["error"] = exc


def _work(args) -> tuple[list[FrameOutcome], dict]:
    if "error" in _WORKER:
        raise _WORKER["error"]
    jobs, style, quality = args
    detector = _WORKER["detector"]
    return process_batch(detector, jobs, style, quality), detector.describe()


class Engine:
    """Runs batches through one detector (``workers == 1``) or a pool of processes."""

    def __init__(self, spec: DetectorSpec, workers: int = 1):
        if workers < 1:
            raise InputError(f"--workers must be at least 1, got {workers}")
        if workers > 1 and not spec.threads:  # share the cores out instead of oversubscribing
            spec = replace(spec, threads=max(1, (os.cpu_count() or 1) // workers))
        self.spec = spec
        self.workers = workers
        self._detector = None
        self._pool = None

    def __enter__(self) -> Engine:
        if self.workers == 1:
            if self.spec.threads:
                cv2.setNumThreads(self.spec.threads)
            self._detector = self.spec.build()
        else:
            self._check_spec()
            # spawn: a forked child inherits OpenCV / torch thread pools in unknown states
            with sigint_held():  # a Ctrl-C while the workers import leaves them alone
                self._pool = mp.get_context("spawn").Pool(
                    self.workers, initializer=_init_worker, initargs=(self.spec,)
                )
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.terminate() if exc[0] else self._pool.close()
            self._pool.join()
            self._pool = None

    def _check_spec(self) -> None:
        """Fail here, with one message, on what would fail in every worker."""
        check_spec(self.spec)

    def run(
        self, batches: Iterable[list[FrameJob]], style: BlurStyle, jpeg_quality: int
    ) -> Iterator[tuple[list[FrameOutcome], dict]]:
        """``(outcomes, detector description)`` per batch, in completion order."""
        if self._detector is not None:
            for jobs in batches:
                yield (
                    process_batch(self._detector, jobs, style, jpeg_quality),
                    self._detector.describe(),
                )
            return
        if self._pool is None:
            raise RuntimeError("Engine.run outside its `with` block")
        tasks = ((jobs, style, jpeg_quality) for jobs in batches)
        yield from self._pool.imap_unordered(_work, tasks)


def check_spec(spec: DetectorSpec) -> None:
    """Fail here, with one message, on what would fail when ``spec`` is built: a missing
    model file, package or runtime, or a precision this CPU cannot run."""
    for path in _spec_paths(spec):
        if not Path(path).is_file():
            raise InputError("model file not found", path)
    if isinstance(spec, FacesAndPlatesSpec):
        from and_dataset.blur.plates import default_plate_model

        check_spec(spec.faces)
        if spec.plates.model is None:
            default_plate_model()
        _check_runtime(spec.plates.runtime, spec.plates.precision)
    elif isinstance(spec, EgoBlurSpec):
        from and_dataset.blur.egoblur import _import_torch

        _import_torch()
    else:
        from and_dataset.blur.centerface import default_model_path

        if spec.model is None:
            default_model_path()
        _check_runtime(spec.runtime, spec.precision)


def _check_runtime(runtime: str, precision: str = "auto") -> None:
    from and_dataset.blur.centerface import (
        import_onnxruntime,
        import_openvino,
        openvino_core,
        openvino_precision,
    )

    if runtime == "onnxruntime":
        import_onnxruntime()
    elif runtime == "openvino":
        import_openvino()
        openvino_precision(openvino_core(), precision)


def _spec_paths(spec: DetectorSpec) -> list[Path]:
    if isinstance(spec, FacesAndPlatesSpec):
        plates = [spec.plates.model] if spec.plates.model is not None else []
        return [*_spec_paths(spec.faces), *plates]
    if isinstance(spec, EgoBlurSpec):
        return [p for p in (spec.face_model, spec.lp_model) if p is not None]
    return [spec.model] if spec.model is not None else []
