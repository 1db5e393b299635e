"""``import-release``: sessions of the released dataset to ingested recordings.

Each session becomes ``<out>/<session>/`` exactly as ``ingest`` writes a recording
(docs/ingested.md): frames as JPEG at ingest's quality, ``frames.parquet`` with the poses
interpolated from the closed-loop trajectory by ingest's own ``frame_poses``, the points
of ``xyz_world.npy``, ``camera.json``, gaze when the session has MPS eye gaze, and
``depth/NNNNNN.png`` from the release's metric depth. The release's frames are blurred
by its authors: each frame gets a blur record saying so (``blurred upstream:
lookout-release``), or, with ``blur``, the record of our own detector run over it.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from and_dataset.blur.records import LOG_VERSION, append_records
from and_dataset.core.atomic import (
    INGESTED,
    building,
    check_container,
    check_output,
    mark_container,
)
from and_dataset.core.checks import location_problem, split_problem
from and_dataset.core.depth_png import encode_codes_png
from and_dataset.core.errors import AndError, InputError, OutputError
from and_dataset.core.provenance import sha256_bytes
from and_dataset.core.replaced import restore_aside
from and_dataset.core.untrusted import png_size, read_regular
from and_dataset.geometry.camera import TURN_NAMES, Pinhole, turn_image, turn_R
from and_dataset.ingest.ingested import MANIFEST, MAX_WORLD_M, is_complete
from and_dataset.ingest.output import jsonable, write_frames_table
from and_dataset.ingest.recording import frame_gaze, frame_poses
from and_dataset.ingest.rerun import changed_inputs, kept_manifest
from and_dataset.interop.release import ReleaseSession
from and_dataset.interop.release_depth import depth_notes, read_metric_depth
from and_dataset.interop.release_frames import MAX_FRAME_BYTES, frame_changes
from and_dataset.interop.release_manifest import UPSTREAM, camera_json, session_manifest

UPSTREAM_BACKEND = f"upstream:{UPSTREAM}"  # the blur backend named in shards and info.json
VERB = "imported"  # a rerun's refusals: "already imported with other parameters", ...


@dataclass(frozen=True)
class ImportConfig:
    """Import parameters; pose and gaze tolerances as in ``IngestConfig``."""

    jpeg_quality: int = 90  # ingest's default
    max_pose_gap_ms: float = 50.0
    min_quality: float = 0.0
    max_gaze_gap_ms: float = 100.0
    turn: int | None = None  # clockwise turn applied to the frames; None: they must be upright

    def check(self) -> None:
        if not 1 <= self.jpeg_quality <= 100:
            raise AndError(f"--jpeg-quality must be 1..100, got {self.jpeg_quality}")
        if self.turn is not None and self.turn not in TURN_NAMES:
            raise AndError(f"--turn must be 0, 90, 180 or 270, got {self.turn}")
        if not self.max_pose_gap_ms > 0:
            raise AndError(f"--max-pose-gap-ms must be positive, got {self.max_pose_gap_ms}")


@dataclass(frozen=True)
class ImportResult:
    name: str
    path: Path
    status: str  # "imported" or "skipped"
    frames: int
    pose_valid: int
    depth: int  # frames with a depth image
    seconds: float
    notes: tuple[str, ...] = ()  # found while importing (the depth's), besides session.notes


def _rot4(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T


def import_session(
    session: ReleaseSession,
    out_root: Path,
    location: str,
    split: str | None = None,
    cfg: ImportConfig | None = None,
    overwrite: bool = False,
    blur=None,
    progress: bool = True,
    threads: int = 1,
) -> ImportResult:
    """Write ``out_root/<session.name>`` (built as ``.<name>.partial``, renamed when
    complete); a complete one with the same parameters is skipped. ``blur`` a
    ``blur.fused.FusedBlur`` to run our face detector over the frames as well;
    ``threads`` frames are written at a time (without ``blur``)."""
    cfg = cfg or ImportConfig()
    cfg.check()
    start = time.perf_counter()
    out_root = Path(out_root)
    check_container(out_root, INGESTED, [session.path])
    mark_container(out_root, INGESTED)
    final = out_root / session.name
    restore_aside(final, INGESTED)  # an --overwrite stopped midway: the old one back first
    if (problem := location_problem(location)) is not None:
        raise InputError(f"location {problem}; give --location or a manifest", session.path)
    params = {**jsonable(asdict(cfg)), "blur": None if blur is None else type(blur.spec).__name__}
    if is_complete(final) and not overwrite:
        inputs = session.input_files
        manifest = kept_manifest(final, location, split, params, inputs, VERB, ("frames",))
        changed = frame_changes(final, manifest, session, threads)
        if changed:
            raise changed_inputs(final, VERB, changed)
        c = manifest["counts"]
        notes = tuple(n for n in manifest.get("notes") or [] if n not in session.notes)
        return ImportResult(
            session.name,
            final,
            "skipped",
            c["frames_stored"],
            c["pose_valid"],
            c["depth"],
            0.0,
            notes,
        )
    replace = overwrite or not is_complete(final)
    check_output(final, INGESTED, replace)

    turn = cfg.turn or 0
    K = session.K
    pinhole = Pinhole(session.width, session.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    pinhole = pinhole.turned(turn)
    device_T_camera = session.device_T_camera @ _rot4(turn_R(turn))
    t_ns, keep = session.t_ns, session.frame_index
    poses = frame_poses(session.trajectory, t_ns, device_T_camera, cfg)
    far = poses.pose_valid & (np.abs(poses.world_T_camera[:, :3, 3]).max(axis=1) > MAX_WORLD_M)
    if far.any():  # each within the bound, the trajectory and device_T_rgbcam add up past it
        raise InputError(
            f"{int(far.sum())} frame poses (trajectory @ device_T_rgbcam) lie more than "
            f"{MAX_WORLD_M:g} m from the world origin",
            session.input_files["extrinsic"],
        )
    gaze = frame_gaze(session.eye_gaze, t_ns, cfg.max_gaze_gap_ms) if session.eye_gaze else None
    files = [f"frames/{i:06d}.jpg" for i in keep]
    blurrer = blur.build() if blur is not None else None
    with building(final, INGESTED, replace) as tmp:
        (tmp / "frames").mkdir()
        written = _write_frames(
            session, tmp, files, turn, cfg.jpeg_quality, blurrer, progress, threads
        )
        write_frames_table(tmp, keep, t_ns, files, written.sizes, poses, gaze)
        table = pq.read_table(tmp / "frames.parquet")
        table = table.append_column("depth_file", pa.array(written.depth_files, pa.string()))
        table = table.append_column("source_sha256", pa.array(written.source_sha, pa.string()))
        pq.write_table(table, tmp / "frames.parquet")
        _write_blur_log(tmp, session, files, written, blur, cfg.jpeg_quality)
        xyz = session.xyz_world.astype(np.float32)
        pq.write_table(
            pa.table({k: xyz[:, j] for j, k in enumerate(("x", "y", "z"))}),
            tmp / "points.parquet",
        )
        camera = camera_json(session, pinhole, device_T_camera, turn)
        (tmp / "camera.json").write_text(json.dumps(camera, indent=2))
        manifest = session_manifest(session, location, split, params, poses, gaze, written, start)
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2))  # last: marks it complete
    n_depth = sum(d is not None for d in written.depth_files)
    return ImportResult(
        session.name,
        final,
        "imported",
        len(keep),
        int(poses.pose_valid.sum()),
        n_depth,
        time.perf_counter() - start,
        tuple(depth_notes(written.depth_reads)),
    )


@dataclass
class _Written:
    sizes: list[int]
    depth_files: list[str | None]
    source_sha: list[str]
    stored_sha: list[str]
    blurred: list  # BlurredFrame per frame with our detector, else empty
    depth_reads: list  # release_depth.DepthRead per frame, None without a depth file


def _write_frames(
    session, tmp: Path, files, turn: int, quality: int, blurrer, progress, threads: int = 1
):
    """Every PNG decoded, turned, (blurred,) JPEG-encoded; metric depth to 16-bit PNG.
    Without a detector, ``threads`` frames at a time (OpenCV's codecs release the GIL);
    the bytes written do not depend on it."""
    out = _Written([], [], [], [], [], [])
    (tmp / "depth").mkdir()
    jobs = list(zip(session.frames, files, strict=True))
    bar = tqdm(total=len(jobs), desc=f"import {session.name}", unit="frame", disable=not progress)

    def one(job):
        return _write_frame(session, tmp, *job, turn, quality, blurrer)

    try:
        if blurrer is None and threads > 1:
            with ThreadPoolExecutor(threads) as pool:
                results = []
                for r in pool.map(one, jobs):
                    results.append(r)
                    bar.update(1)
        else:
            results = []
            for job in jobs:
                results.append(one(job))
                bar.update(1)
    finally:
        bar.close()
    for size, src, stored, (depth, read), blurred in results:
        out.sizes.append(size)
        out.source_sha.append(src)
        out.stored_sha.append(stored)
        out.depth_files.append(depth)
        out.depth_reads.append(read)
        if blurred is not None:
            out.blurred.append(blurred)
    if not any(out.depth_files):
        (tmp / "depth").rmdir()
    return out


def _write_frame(session, tmp: Path, frame, rel: str, turn: int, quality: int, blurrer):
    """One frame: (JPEG bytes, source sha256, stored sha256, (depth file or None, its
    DepthRead or None), blur)."""
    data = read_regular(frame.png, MAX_FRAME_BYTES)
    declared = png_size(data)
    if declared is None:
        raise InputError("frame is not a PNG (no PNG header)", frame.png)
    if declared != (session.width, session.height):  # checked before decoding a byte
        raise InputError(
            f"frame declares {declared[0]}x{declared[1]}, the session's frames "
            f"{session.width}x{session.height}",
            frame.png,
        )
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError("frame is not a readable image", frame.png)
    if bgr.shape[:2] != (session.height, session.width):
        raise InputError(
            f"frame is {bgr.shape[1]}x{bgr.shape[0]}, the session's frames "
            f"{session.width}x{session.height}",
            frame.png,
        )
    bgr = np.ascontiguousarray(turn_image(bgr, turn))
    path = tmp / rel
    blurred = None
    if blurrer is not None:
        jpeg, blurred = blurrer.encode(frame.frame_index, bgr, quality, path)
    else:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise OutputError("JPEG encoding failed", path)
        jpeg = buf.tobytes()
    path.write_bytes(jpeg)
    depth = _write_depth(session, frame, tmp, turn)
    return len(jpeg), sha256_bytes(data), sha256_bytes(jpeg), depth, blurred


def _write_depth(session, frame, tmp: Path, turn: int):
    """``(depth file, DepthRead)``; no file for a frame whose map holds no depth."""
    if frame.depth is None:
        return None, None
    codes, read = read_metric_depth(frame.depth, session.width, session.height)
    if read.pixels == 0:  # all NaN, inf or <= 0: the frame has no depth (the notes say so)
        return None, read
    rel = f"depth/{frame.frame_index:06d}.png"  # NaN, inf, <= 0: code 0, no depth
    (tmp / rel).write_bytes(encode_codes_png(np.ascontiguousarray(turn_image(codes, turn))))
    return rel, read


def _write_blur_log(tmp: Path, session, files, written: _Written, blur, quality: int) -> None:
    """One record per frame: ``blurred upstream: lookout-release``, or our detector's own
    record (which says the frames were blurred upstream too); a frame the session lists
    as unblurred (``session.unblurred``) gets no upstream record, only our detector's."""
    if blur is not None:
        from dataclasses import replace

        from and_dataset.blur.recording import _record, write_summary

        bcfg = replace(blur.cfg, jpeg_quality=quality)
        records = []
        for f, file, frame in zip(written.blurred, files, session.frames, strict=True):
            rec = _record(f.outcome, file, f.detector, bcfg)
            if frame.frame_index not in session.unblurred:
                rec["upstream"] = f"blurred upstream: {UPSTREAM}"
            records.append(rec)
        append_records(tmp, records)
        write_summary(tmp, written.blurred[0].detector, bcfg, checked=len(files), skipped=0)
        return
    utc = datetime.now(UTC).isoformat(timespec="seconds")
    records = [
        {
            "v": LOG_VERSION,
            "frame_index": int(frame.frame_index),
            "file": file,
            "backend": UPSTREAM_BACKEND,
            "upstream": f"blurred upstream: {UPSTREAM}",
            "models": {"upstream": UPSTREAM},  # no model of ours: info.json says whose
            "thresholds": {},
            "boxes": [],
            "blurred": False,  # not by us: the release's authors blurred the frames
            "source_sha256": src,
            "sha256_before": stored,
            "sha256_after": stored,
            "utc": utc,
        }
        for frame, file, src, stored in zip(
            session.frames, files, written.source_sha, written.stored_sha, strict=True
        )
        if frame.frame_index not in session.unblurred
    ]
    append_records(tmp, records)
    from and_dataset.blur.recording import write_summary

    write_summary(tmp, {"backend": UPSTREAM_BACKEND}, _NoBlurConfig(), len(files), 0)


@dataclass(frozen=True)
class _NoBlurConfig:
    """The blur summary's ``config`` of an import without our detector."""

    upstream: str = UPSTREAM


SESSION_FIELDS = ("session", "location", "split")  # a TOML table names it "name"


def read_session_manifest(path: Path | str) -> dict[str, tuple[str, str | None]]:
    """``{session: (location, split)}`` from a ``.csv`` (columns ``session,location`` and
    optionally ``split``) or ``.toml`` (``[[session]]`` tables with ``name``, ``location``,
    ``split``) manifest; an unknown column or key is refused (it would be ignored)."""
    import csv
    import tomllib

    path = Path(path)
    if not path.is_file():
        why = (
            "is a folder, not a session manifest" if path.is_dir() else "session manifest not found"
        )
        raise InputError(why, path)
    try:
        if path.suffix.lower() == ".toml":
            rows = tomllib.loads(path.read_text(encoding="utf-8")).get("session", [])
            if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
                raise InputError("[[session]] tables expected", path)
            known = ("name", "location", "split")
            unknown = sorted({str(k) for r in rows for k in r if k not in known})
            rows = [{**r, "session": r.get("name")} for r in rows]
            what = "key"
        elif path.suffix.lower() == ".csv":
            with path.open(newline="", encoding="utf-8-sig") as fh:  # a BOM: not a column name
                reader = csv.DictReader(fh)
                known = SESSION_FIELDS
                unknown = [str(k) for k in reader.fieldnames or [] if k not in known]
                rows, what = list(reader), "column"
        else:
            raise InputError("session manifest must be .csv or .toml", path)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, csv.Error, RecursionError) as exc:
        raise InputError(f"not a readable session manifest ({exc})", path) from exc
    if unknown:
        raise InputError(f"unknown {what} {', '.join(unknown)} (known: {', '.join(known)})", path)
    out: dict[str, tuple[str, str | None]] = {}
    for n, row in enumerate(rows, 1):
        name = str(row.get("session") or "").strip()
        location = str(row.get("location") or "").strip()
        if not name or not location:
            raise InputError(f"entry {n}: needs session and location", path)
        if name in out:
            raise InputError(f"session {name} is listed twice", path)
        split = str(row.get("split") or "").strip() or None
        for field, problem in (
            ("location", location_problem(location)),
            ("split", split_problem(split)),
        ):
            if problem:
                raise InputError(f"entry {n}: {field} {problem}", path)
        out[name] = (location, split)
    if not out:
        raise InputError("no sessions listed (columns session,location[,split])", path)
    return out
