"""Ingest: a ``Recording`` to an ingested recording folder (upright pinhole frames, poses).

Layout of ``<out>/<name>/`` (see docs/ingested.md)::

    manifest.json    provenance, parameters, counts; ``"complete": true`` written last
    camera.json      pinhole intrinsics of the stored frames, device_T_camera, the upright
                     turn, device_T_cpf and camera_T_cpf, source model
    frames.parquet   one row per stored frame: t_ns, world_T_camera, pose_valid, gaze, ...
    frames/NNNNNN.jpg  upright undistorted RGB, NNNNNN = frame index in the source stream
    points.parquet   filtered point cloud (world frame)

The folder is built under ``<out>/.<name>.partial`` and renamed when complete, so a
folder named ``<name>`` with a complete manifest is always a finished ingest.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from dataclasses import replace as dc_replace
from pathlib import Path

import numpy as np

from and_dataset.core.atomic import (
    INGESTED,
    building,
    check_container,
    check_output,
    mark_container,
)
from and_dataset.core.checks import location_problem, name_problem
from and_dataset.core.errors import AndError, InputError, OutputError
from and_dataset.core.replaced import restore_aside
from and_dataset.core.safe_files import create_exclusive
from and_dataset.geometry.camera import (
    Fisheye624,
    Pinhole,
    UndistortMap,
    turn_R,
    upright_turn,
)
from and_dataset.geometry.se3 import interpolate_poses, inverse
from and_dataset.ingest.frame_pipeline import write_frames
from and_dataset.ingest.ingested import FOCAL_RANGE, MAX_SIDE, is_complete
from and_dataset.ingest.output import jsonable, write_outputs
from and_dataset.ingest.pointcloud import FilteredPoints, PointFilterConfig, filter_points
from and_dataset.ingest.rerun import kept_manifest
from and_dataset.sources.jpeg import Decode, check_decode, plan_decode, resolve_decoder
from and_dataset.sources.recording import EyeGaze, Recording, Trajectory
from and_dataset.sources.timing import thin_mask


@dataclass(frozen=True)
class IngestConfig:
    """Ingest parameters; the defaults are those of the AND build."""

    width: int = 512  # stored (upright) frame width, px
    height: int = 512
    focal: float = 243.0  # pinhole focal length at that size, px (the release's 512 px, f 243)
    every_s: float = 0.0  # keep the frames of a clip step of this many s (0: every frame)
    jpeg_quality: int = 90
    calibration: str = "factory"  # or "online": MPS online calibration nearest the middle
    rounding: str = "floor"  # "floor" matches distort_by_calibration; "nearest" rounds
    # "auto" (JPEG streams: "jpeg", video: "projectaria"), "jpeg" (raw payload,
    # libjpeg-turbo) or "projectaria"; an ingested recording records the resolved one.
    decoder: str = "auto"
    decode_scale: int = 0  # DCT scale 1, 2, 4, 8; 0 = the largest the output allows
    max_pose_gap_ms: float = 50.0  # larger gaps between trajectory samples: pose_valid false
    min_quality: float = 0.0  # trajectory quality_score below this: pose_valid false
    max_gaze_gap_ms: float = 100.0
    points: PointFilterConfig = field(default_factory=PointFilterConfig)

    def check(self) -> None:
        side, f, ok = max(self.width, self.height), self.focal, min(self.width, self.height) >= 8
        if not (ok and side <= MAX_SIDE and side / FOCAL_RANGE <= f <= side * FOCAL_RANGE):
            raise AndError(  # NaN too: the pinhole every later stage reads
                f"bad output camera {self.width}x{self.height} f={f} (sides 8..{MAX_SIDE} px, "
                f"focal length side/{FOCAL_RANGE:g}..side*{FOCAL_RANGE:g} px)"
            )
        if not self.every_s >= 0:
            raise AndError(f"--every must be 0 or a clip step in seconds, got {self.every_s}")
        if not 1 <= self.jpeg_quality <= 100:
            raise AndError(f"--jpeg-quality must be 1..100, got {self.jpeg_quality}")
        if self.calibration not in ("factory", "online"):
            raise AndError(f"--calibration must be factory or online, got {self.calibration}")
        check_decode(self.decoder, self.decode_scale)
        if not self.max_pose_gap_ms > 0:
            raise AndError(f"--max-pose-gap-ms must be positive, got {self.max_pose_gap_ms}")
        if not self.max_gaze_gap_ms > 0:
            raise AndError(f"max_gaze_gap_ms must be positive, got {self.max_gaze_gap_ms}")
        self.points.check()


@dataclass(frozen=True)
class FramePoses:
    """Poses and flags of the stored frames."""

    world_T_camera: np.ndarray  # (N, 4, 4)
    pose_valid: np.ndarray  # (N,)
    pose_dt_ns: np.ndarray  # (N,) time to the nearest trajectory sample
    gravity_world: np.ndarray  # (N, 3)
    quality: np.ndarray  # (N,)


@dataclass(frozen=True)
class IngestResult:
    name: str
    path: Path
    status: str  # "ingested" or "skipped"
    frames: int
    pose_valid: int
    seconds: float
    note: str = ""  # said once in the log: how the frames were decoded


def frame_poses(
    traj: Trajectory, t_ns: np.ndarray, device_T_camera: np.ndarray, cfg: IngestConfig
) -> FramePoses:
    """``world_T_camera`` at frame times, interpolated on SE(3), with validity flags."""
    world_T_device, lo, inside = interpolate_poses(traj.t_ns, traj.world_T_device, t_ns)
    hi = np.minimum(lo + 1, len(traj.t_ns) - 1)
    at_sample = traj.t_ns[lo] == t_ns
    gap_ns = np.where(at_sample, 0, traj.t_ns[hi] - traj.t_ns[lo])
    dt = np.minimum(np.abs(t_ns - traj.t_ns[lo]), np.abs(traj.t_ns[hi] - t_ns))
    dt = np.where(inside, dt, np.minimum(np.abs(t_ns - traj.t_ns[0]), np.abs(t_ns - traj.t_ns[-1])))
    quality = np.minimum(traj.quality[lo], np.where(at_sample, traj.quality[lo], traj.quality[hi]))
    valid = inside & (gap_ns <= cfg.max_pose_gap_ms * 1e6) & (quality >= cfg.min_quality)
    nearest = np.where(np.abs(t_ns - traj.t_ns[lo]) <= np.abs(traj.t_ns[hi] - t_ns), lo, hi)
    return FramePoses(
        world_T_camera=world_T_device @ device_T_camera,
        pose_valid=valid,
        pose_dt_ns=dt.astype(np.int64),
        gravity_world=traj.gravity_world[nearest],
        quality=quality,
    )


def frame_gaze(gaze: EyeGaze, t_ns: np.ndarray, max_gap_ms: float) -> dict[str, np.ndarray]:
    """Eye gaze yaw/pitch interpolated to frame times, depth from the nearest sample."""
    yaw = np.interp(t_ns, gaze.t_ns, gaze.yaw)
    pitch = np.interp(t_ns, gaze.t_ns, gaze.pitch)
    idx = np.clip(np.searchsorted(gaze.t_ns, t_ns), 1, len(gaze.t_ns) - 1)
    nearest = np.where(t_ns - gaze.t_ns[idx - 1] <= gaze.t_ns[idx] - t_ns, idx - 1, idx)
    inside = (t_ns >= gaze.t_ns[0]) & (t_ns <= gaze.t_ns[-1])
    valid = inside & (np.abs(gaze.t_ns[nearest] - t_ns) <= max_gap_ms * 1e6)
    return {
        "gaze_yaw": np.where(valid, yaw, np.nan),
        "gaze_pitch": np.where(valid, pitch, np.nan),
        "gaze_depth_m": np.where(valid, gaze.depth_m[nearest], np.nan),
        "gaze_valid": valid,
    }


def source_calibration(rec: Recording, cfg: IngestConfig):
    """The fisheye calibration frames are undistorted with (one per recording)."""
    if cfg.calibration == "factory" or not rec.online_calibrations:
        return rec.frames.calibration, {"source": "factory"}
    mid = int(np.median(rec.frames.t_ns))
    t, calib = min(rec.online_calibrations, key=lambda tc: abs(tc[0] - mid))
    return calib, {"source": "online", "t_ns": t}


@dataclass(frozen=True)
class UprightCamera:
    """The stored camera: the sensor camera turned about its optical axis so that image
    down is the wearer's down (-Y of the CPF frame)."""

    turn_cw_deg: int  # 0, 90, 180 or 270: clockwise turn of the sensor image
    sensor_target: Pinhole  # the undistortion target before the turn
    device_T_camera: np.ndarray  # (4, 4) of the stored (turned) camera
    camera_T_cpf: np.ndarray  # (4, 4) CPF in the stored camera frame


def upright_camera(calib, device_T_cpf: np.ndarray, cfg: IngestConfig) -> UprightCamera:
    """The turn chosen from the calibration (Gen1: 90 degrees clockwise, Gen2: none) and the
    stored ``cfg.width`` x ``cfg.height`` pinhole it gives."""
    device_T_sensor = calib.get_transform_device_camera().to_matrix()
    turn = upright_turn(inverse(device_T_sensor) @ device_T_cpf)
    w, h = (cfg.height, cfg.width) if turn in (90, 270) else (cfg.width, cfg.height)
    device_T_camera = device_T_sensor @ _rot4(turn_R(turn))
    return UprightCamera(
        turn_cw_deg=turn,
        sensor_target=Pinhole.centered(w, h, cfg.focal),
        device_T_camera=device_T_camera,
        camera_T_cpf=inverse(device_T_camera) @ device_T_cpf,
    )


def _prepare_output(out_root: Path, rec: Recording) -> Path:
    """``out_root/<rec.name>``, after checking early the name, the location and that
    ``out_root`` is a work folder apart from the inputs and can be written."""
    out_root, name = Path(out_root), rec.name
    for what, problem in (
        (f"recording name {name!r}", name_problem(name)),
        ("location", location_problem(rec.location or "")),
    ):
        if problem:
            raise InputError(f"{what} {problem}", out_root)
    check_container(out_root, INGESTED, rec.input_files.values())
    mark_container(out_root, INGESTED)
    try:
        probe = out_root / f".{name}.write-test"
        os.close(create_exclusive(probe, "a write test"))  # never through a planted link
        probe.unlink()
    except OSError as exc:
        raise OutputError(f"output folder is not writable ({exc.strerror})", out_root) from exc
    return out_root / name


@dataclass(frozen=True)
class IngestPlan:
    """What the plan phase decided for one recording: the kept frames, their poses and
    gaze, the filtered points and the undistortion (cheap; the frames come next)."""

    rec: Recording
    cfg: IngestConfig
    final: Path  # out_root/<name>
    replace: bool  # an output there (incomplete, or --overwrite) is replaced
    keep: np.ndarray  # (N,) source frame indices of the kept frames
    t_ns: np.ndarray  # (N,)
    files: list[str]  # (N,) "frames/NNNNNN.jpg"
    poses: FramePoses
    gaze: dict | None
    points: FilteredPoints
    calib: object  # projectaria-tools CameraCalibration of the source frames
    calib_info: dict
    fisheye: Fisheye624
    upright: UprightCamera
    decode: Decode
    undistort: UndistortMap
    blur: object  # blur.fused.FusedBlur or None
    start: float  # perf_counter at the start of the plan
    decode_choice: dict = field(default_factory=dict)  # camera.json "decode": how, why

    def result(self, status: str = "ingested") -> IngestResult:
        n, valid = len(self.keep), int(self.poses.pose_valid.sum())
        note = self.decode_choice.get("why", "")
        return IngestResult(self.rec.name, self.final, status, n, valid, self.elapsed(), note)

    def elapsed(self) -> float:
        return time.perf_counter() - self.start


def _resolve_decoder(rec: Recording, cfg: IngestConfig) -> tuple[IngestConfig, dict]:
    """``cfg`` with ``--decoder auto`` resolved for ``rec``'s RGB payload, and what
    camera.json records of the choice (requested, payload, projectaria's video decoder)."""
    payload = getattr(rec.frames, "payload", "jpg")
    chosen, why = resolve_decoder(cfg.decoder, payload, cfg.decode_scale, rec.frames.path)
    choice = {"requested": cfg.decoder, "payload": payload, "why": why}
    video = getattr(rec.frames, "video_decoder", "")
    if chosen == "projectaria" and video:
        choice["video_decoder"] = video  # e.g. "H.265/SW/hevc"; HW where CUDA is found
        choice["why"] = f"{why}, {video}"
    return dc_replace(cfg, decoder=chosen), choice


def plan_ingest(
    rec: Recording,
    out_root: Path,
    cfg: IngestConfig | None = None,
    overwrite: bool = False,
    blur=None,
) -> IngestPlan | IngestResult:
    """Check the output, choose the frames, pose them, filter the points and build the
    undistortion map; an ``IngestResult`` ("skipped") when the recording is complete."""
    cfg = cfg or IngestConfig()
    cfg.check()
    start = time.perf_counter()
    cfg, decode_choice = _resolve_decoder(rec, cfg)
    final = _prepare_output(out_root, rec)
    restore_aside(final, INGESTED)  # an --overwrite stopped midway: the old one back first
    if is_complete(final) and not overwrite:
        params, inputs = jsonable(asdict(cfg)), rec.input_files
        c = kept_manifest(final, rec.location, rec.split, params, inputs, "ingested")["counts"]
        return IngestResult(rec.name, final, "skipped", c["frames_stored"], c["pose_valid"], 0.0)
    replace = overwrite or not is_complete(final)  # an incomplete one of ours is redone
    check_output(final, INGESTED, replace)

    indices = rec.frames.indices
    chosen = thin_mask(indices, rec.frames.t_ns, cfg.every_s, path=rec.frames.path)
    keep, t_ns = indices[chosen], rec.frames.t_ns[chosen]
    if len(keep) == 0:
        raise InputError(f"no frame is on the --every {cfg.every_s:g} s step", rec.frames.path)
    traj = rec.trajectory
    overlap = (t_ns >= traj.t_ns[0]) & (t_ns <= traj.t_ns[-1])
    if not overlap.any():
        raise InputError(
            f"trajectory ({traj.t_ns[0] / 1e9:.3f}-{traj.t_ns[-1] / 1e9:.3f} s) does not overlap "
            f"the RGB frames ({t_ns[0] / 1e9:.3f}-{t_ns[-1] / 1e9:.3f} s)",
            traj.path,
        )
    calib, calib_info = source_calibration(rec, cfg)
    upright = upright_camera(calib, rec.frames.device_T_cpf, cfg)
    decode, decoded = plan_decode(calib, upright.sensor_target, cfg.decoder, cfg.decode_scale)
    undistort = UndistortMap(
        Fisheye624.from_calibration(decoded),
        upright.sensor_target,
        upright.turn_cw_deg,
        cfg.rounding,
    )
    return IngestPlan(
        rec=rec,
        cfg=cfg,
        final=final,
        replace=replace,
        keep=keep,
        t_ns=t_ns,
        files=[f"frames/{i:06d}.jpg" for i in keep],
        poses=frame_poses(traj, t_ns, upright.device_T_camera, cfg),
        gaze=frame_gaze(rec.eye_gaze, t_ns, cfg.max_gaze_gap_ms) if rec.eye_gaze else None,
        points=filter_points(rec.points, cfg.points),
        calib=calib,
        calib_info=calib_info,
        fisheye=Fisheye624.from_calibration(calib),
        upright=upright,
        decode=decode,
        undistort=undistort,
        blur=blur,
        start=start,
        decode_choice=decode_choice,
    )


def start_build(plan: IngestPlan):
    """Enter the build of ``plan``'s recording: ``(context, tmp)``, ``tmp`` the empty
    ``.<name>.partial`` folder (with ``frames/``) that ``finish_build`` renames."""
    context = building(plan.final, INGESTED, plan.replace)
    tmp = context.__enter__()
    try:
        (tmp / "frames").mkdir()
    except BaseException as exc:
        context.__exit__(type(exc), exc, exc.__traceback__)
        raise
    return context, tmp


def finish_build(context, plan: IngestPlan, tmp: Path, frames: list, t_frames: float):
    """Write the tables and JSON files of ``plan`` into ``tmp`` and rename it into place;
    ``frames`` the per-frame results of ``write_frame`` in frame order (any error: the
    build folder is removed and the error raised)."""
    try:
        blurred = None
        if plan.blur is not None:
            frames, blurred = [r[0] for r in frames], [r[1] for r in frames]
        write_outputs(plan, tmp, frames, blurred, t_frames)
    except BaseException as exc:
        context.__exit__(type(exc), exc, exc.__traceback__)
        raise
    context.__exit__(None, None, None)
    return plan.result()


def abort_build(context, error: BaseException) -> None:
    """Remove the build folder of a recording whose frames failed (``error`` is not raised)."""
    context.__exit__(type(error), error, error.__traceback__)


def ingest_recording(
    rec: Recording,
    out_root: Path,
    cfg: IngestConfig | None = None,
    progress: bool = True,
    overwrite: bool = False,
    frame_workers: int = 1,
    blur=None,
) -> IngestResult:
    """Ingest one recording into ``out_root/<rec.name>``; skip it when already complete.

    ``frame_workers >= 2`` decodes frames in that many processes (see frame_pipeline);
    ``overwrite`` rebuilds a complete one (moved aside, deleted once the new one is in).
    ``blur`` (a ``blur.fused.FusedBlur``) blurs faces in each frame before it is encoded
    and writes the blur log, as ``and-build blur`` would (unblurred pixels never on disk).
    """
    plan = plan_ingest(rec, out_root, cfg, overwrite, blur)
    if isinstance(plan, IngestResult):
        return plan
    context, tmp = start_build(plan)
    try:
        t_frames = time.perf_counter()
        frames = write_frames(
            rec.frames,
            plan.keep,
            [tmp / f for f in plan.files],
            plan.undistort,
            plan.cfg.jpeg_quality,
            workers=frame_workers,
            progress=progress,
            desc=f"ingest {rec.name}",
            decode=plan.decode,
            fused=blur,
        )
        t_frames = time.perf_counter() - t_frames
    except BaseException as exc:
        abort_build(context, exc)
        raise
    return finish_build(context, plan, tmp, frames, t_frames)


def _rot4(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T
