"""Synthetic Aria recordings with exact ground truth: ``synthesize`` writes one, and
``open_synthetic_recording`` reads it back as the same ``Recording`` a VRS + MPS gives
(through ``and_dataset.sources.folder``, so ingest cannot tell them apart).

A synthetic recording is a folder::

    <root>/rgb/000000.jpg ...            fisheye RGB frames, sensor orientation (not upright),
                                         named by their index in the stream (``fps``)
    <root>/rgb/frames.csv                index,t_ns (stream index, device time in ns)
    <root>/rgb/calibration.json          camera-rgb Fisheye624 + device_T_camera and the
                                         device's device_T_cpf (factory)
    <root>/mps/slam/closed_loop_trajectory.csv   1 kHz world_T_device, MPS columns
    <root>/mps/slam/semidense_points.csv.gz      MPS semidense points, with outliers
    <root>/ground_truth/frames.parquet   one row per rendered frame
    <root>/ground_truth/people.parquet   one row per rendered frame and person
    <root>/ground_truth/points.parquet   one row per point (same order as the CSV)
    <root>/ground_truth/scene.json       primitives, people, seed, options (written last)

Ground truth columns:

- frames: ``index``, ``t_ns``, ``walk_t_s``; ``mode`` (walker behaviour: walk, reroute,
  avoid, yield, look, cross, turn, start); ``speed_mps``; ``head_yaw_offset_deg`` (head
  yaw relative to the walking direction, + = left); ``nearest_person_m`` (from the head,
  the CPF origin, to the nearest point of any person's body or head) and
  ``nearest_person_id``; ``visible_person_ids`` / ``n_visible`` (people with at least one
  pixel in the frame); ``reacting_to_person_id`` (whom the walker yields to or side-steps,
  -1); ``world_T_device``, ``world_T_camera`` (sensor-oriented RGB camera), ``world_T_cpf``
  (row-major 4x4).
- people: ``index``, ``t_ns``, ``person_id``, ``kind`` (stroller, crosser, stander);
  ``x, y, z`` (world, head centre); ``distance_m`` (from the walker's head); ``visible``,
  ``pixels``, ``head_pixels`` and ``head_u0, head_v0, head_u1, head_v1`` (the head's box in
  the raw fisheye frame, -1 where unseen).
- points: ``uid``, ``x, y, z``, ``inv_dist_std``, ``dist_std`` (as written), ``outlier``,
  ``surface_x, surface_y, surface_z`` (the true surface point on the point's viewing ray),
  ``error_m``, ``material``.

Everything follows from the options and the seed: the same options give the same bytes,
whatever the number of render workers.
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import json
import time
import uuid
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from and_dataset import __version__
from and_dataset.atomic import SYNTHETIC, building, check_output
from and_dataset.errors import AndError, OutputError
from and_dataset.geometry.se3 import interpolate_poses, make_T
from and_dataset.sources import synthetic_render as render
from and_dataset.sources import synthetic_scene as scene_mod
from and_dataset.sources import synthetic_walk as walk_mod
from and_dataset.sources.synthetic_scene import SceneOptions
from and_dataset.sources.synthetic_walk import WalkOptions

GENERATOR = "and_dataset.sources.synthetic"
FORMAT_VERSION = 1
FIRST_FRAME_NS = 1_000_000_000  # device time of frame 0
TRAJECTORY_MARGIN_NS = 500_000_000  # trajectory starts this long before frame 0 and ends after
TRAJECTORY_DT_NS = 1_000_000  # 1 kHz, as MPS closed-loop trajectories
GRAVITY_WORLD = (0.0, 0.0, -9.81)
TRAJECTORY_COLUMNS = (
    "graph_uid,tracking_timestamp_us,utc_timestamp_ns,tx_world_device,ty_world_device,"
    "tz_world_device,qx_world_device,qy_world_device,qz_world_device,qw_world_device,"
    "device_linear_velocity_x_device,device_linear_velocity_y_device,"
    "device_linear_velocity_z_device,angular_velocity_x_device,angular_velocity_y_device,"
    "angular_velocity_z_device,gravity_x_world,gravity_y_world,gravity_z_world,quality_score,"
    "geo_available,tx_ecef_device,ty_ecef_device,tz_ecef_device,qx_ecef_device,qy_ecef_device,"
    "qz_ecef_device,qw_ecef_device"
)
POINT_COLUMNS = "uid,graph_uid,px_world,py_world,pz_world,inv_dist_std,dist_std"


class SynthError(AndError):
    """The synthetic recording cannot be made with these options."""


@dataclass(frozen=True)
class PointOptions:
    """Semidense points: sampled where the walker's camera sees static, textured surfaces.

    The uncertainties follow the fixture MPS sample (inv_dist_std median about 0.003 1/m,
    dist_std = inv_dist_std * d^2); each point is displaced along its viewing ray by its own
    inverse-depth noise. ``outlier_share`` of the points are wrong (floating in free space
    in front of the surface, or anywhere over the walkway) with the same kind of
    uncertainties, so only geometry can tell them apart.
    """

    per_second: float = 2000.0
    outlier_share: float = 0.05
    max_distance_m: float = 15.0
    inv_dist_std_median: float = 0.003
    inv_dist_std_log_sigma: float = 1.3

    def __post_init__(self):
        if self.per_second < 0:
            raise ValueError(f"points per second must be >= 0, got {self.per_second}")
        if not 0.0 <= self.outlier_share < 1.0:
            raise ValueError(f"outlier_share must be in [0, 1), got {self.outlier_share}")


@dataclass(frozen=True)
class SynthOptions:
    """What to synthesise. The RGB stream runs at ``fps`` (20 in the paper's recording
    profile); ``frame_stride`` renders every n-th frame of it only (the recording then holds
    fps / n frames per second, e.g. the frames of 20 fps clips with dilation 6)."""

    seed: int = 0
    duration_s: float = 60.0
    image_size: int = 512  # frame width, px: the factory calibration rescaled (Gen1 square)
    camera: str = "gen1"  # "gen1" (1408x1408, sensor sideways) or "gen2" (2016x1512, upright)
    fps: float = 20.0  # RGB stream rate; frame i is at FIRST_FRAME_NS + round(i * 1e9 / fps)
    frame_stride: int = 1
    antialias: int = 1  # sub-samples per pixel side
    image_format: str = "jpg"  # "jpg" (quality 95) or "png"
    scene: SceneOptions = field(default_factory=SceneOptions)
    walker: WalkOptions = field(default_factory=WalkOptions)
    points: PointOptions = field(default_factory=PointOptions)

    def __post_init__(self):
        if not 0 < self.duration_s <= 3600:
            raise ValueError(f"duration must be in (0, 3600] s, got {self.duration_s}")
        if not 1.0 <= self.fps <= 120.0:
            raise ValueError(f"fps must be in [1, 120], got {self.fps}")
        if self.frame_stride < 1:
            raise ValueError(f"frame_stride must be >= 1, got {self.frame_stride}")
        if self.image_format not in ("jpg", "png"):
            raise ValueError(f"image_format must be jpg or png, got {self.image_format!r}")
        render.rgb_calibration(self.image_size, self.camera)  # validates camera and size
        if self.antialias < 1 or self.antialias > 4:
            raise ValueError(f"antialias must be in [1, 4], got {self.antialias}")
        if self.duration_s * self.fps / self.frame_stride < 1:
            raise ValueError("duration and frame_stride leave no frame to render")

    def to_json(self) -> dict:
        return asdict(self)

    def frame_times_ns(self, index: np.ndarray) -> np.ndarray:
        """Device times (int64 ns) of stream frames ``index``, without drift at any fps."""
        return FIRST_FRAME_NS + np.round(np.asarray(index) * (1e9 / self.fps)).astype(np.int64)


@dataclass(frozen=True)
class World:
    """The synthetic world in memory: scene, walk and every pose and time written."""

    scene: scene_mod.Scene
    walk: walk_mod.Walk
    traj_t_ns: np.ndarray  # (N,) device time of the trajectory samples
    world_T_device: np.ndarray  # (N, 4, 4) exactly as written (rounded) and read back
    traj_xyz: np.ndarray  # (N, 3) translations as written
    traj_quat_xyzw: np.ndarray  # (N, 4) quaternions as written
    frame_index: np.ndarray  # (F,) stream index (at opts.fps) of the rendered frames
    frame_t_ns: np.ndarray  # (F,) device time of the rendered frames
    frame_world_T_device: np.ndarray  # (F, 4, 4)
    device_T_camera: np.ndarray  # (4, 4)
    device_T_cpf: np.ndarray  # (4, 4) where the device sits on the walker's head (CPF)
    calibration: dict  # camera-rgb at the frame size, with device_T_cpf (calibration.json)
    graph_uid: str
    t0_ns: int  # device time of walk clock 0

    def walk_time(self, t_ns: np.ndarray) -> np.ndarray:
        return (np.asarray(t_ns) - self.t0_ns) * 1e-9


def build_world(opts: SynthOptions) -> World:
    """Scene, walk, trajectory and frame poses for ``opts`` (nothing is written)."""
    rng = np.random.default_rng(opts.seed)
    scene = scene_mod.build_static_scene(opts.scene, rng)
    speed, eye = walk_mod.draw_walker(opts.walker, rng)
    walk_s = opts.duration_s + 2 * TRAJECTORY_MARGIN_NS * 1e-9
    route = walk_mod.plan_route(scene, walk_s * 2.0)
    schedule = walk_mod.expected_schedule(scene, route, opts.walker, speed, walk_s)
    scene = scene_mod.with_people(scene, rng, schedule)
    route = walk_mod.plan_route(scene, walk_s * 2.0)  # around the standers too
    t0_ns = FIRST_FRAME_NS - TRAJECTORY_MARGIN_NS
    n_traj = int(round(walk_s * 1e9 / TRAJECTORY_DT_NS)) + 1
    traj_t_ns = t0_ns + np.arange(n_traj, dtype=np.int64) * TRAJECTORY_DT_NS
    walk = walk_mod.walk(scene, route, opts.walker, speed, eye, (traj_t_ns - t0_ns) * 1e-9, rng)
    calibration = render.rgb_calibration(opts.image_size, opts.camera)
    device_T_cpf = np.asarray(calibration["device_T_cpf"], dtype=np.float64)
    traj_xyz, traj_quat = _trajectory_text(walk.world_T_device(device_T_cpf))
    world_T_device = make_T(Rotation.from_quat(traj_quat).as_matrix(), traj_xyz)
    n_frames = int(np.floor(opts.duration_s * opts.fps + 1e-9))
    frame_index = np.arange(0, n_frames, opts.frame_stride, dtype=np.int64)
    frame_t_ns = opts.frame_times_ns(frame_index)
    frame_poses, _, inside = interpolate_poses(traj_t_ns, world_T_device, frame_t_ns)
    if not inside.all():
        raise SynthError("frame times fall outside the trajectory (internal timing error)")
    return World(
        scene=scene,
        walk=walk,
        traj_t_ns=traj_t_ns,
        world_T_device=world_T_device,
        traj_xyz=traj_xyz,
        traj_quat_xyzw=traj_quat,
        frame_index=frame_index,
        frame_t_ns=frame_t_ns,
        frame_world_T_device=frame_poses,
        device_T_camera=np.asarray(calibration["device_T_camera"], dtype=np.float64),
        device_T_cpf=np.asarray(calibration["device_T_cpf"], dtype=np.float64),
        calibration=calibration,
        graph_uid=str(uuid.UUID(bytes=np.random.default_rng([opts.seed, 2]).bytes(16), version=4)),
        t0_ns=t0_ns,
    )


# --- trajectory -----------------------------------------------------------------------------


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    q = Rotation.from_matrix(R).as_quat()
    return np.where(q[:, 3:4] < 0, -q, q)


def _trajectory_text(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translations (%.9f) and quaternions (%.12f) as written, parsed back to float."""
    t = np.array([float(f"{v:.9f}") for v in T[:, :3, 3].ravel()]).reshape(-1, 3)
    q = np.array([float(f"{v:.12f}") for v in _quat_xyzw(T[:, :3, :3]).ravel()]).reshape(-1, 4)
    return t, q


def write_trajectory(path: Path, world: World) -> None:
    """MPS ``closed_loop_trajectory.csv``: world_T_device at 1 kHz, velocities in the device
    frame (finite differences), gravity, full quality."""
    T, t, q = world.world_T_device, world.traj_xyz, world.traj_quat_xyzw
    dt = TRAJECTORY_DT_NS * 1e-9
    v_world = np.gradient(T[:, :3, 3], dt, axis=0)
    v_device = np.einsum("nji,nj->ni", T[:, :3, :3], v_world)
    rel = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])  # R_i^T R_{i+1}
    w = Rotation.from_matrix(rel).as_rotvec() / dt
    w_device = np.concatenate([w, w[-1:]], axis=0)
    t_us = world.traj_t_ns // 1000
    utc0 = 1_700_000_000_000_000_000
    g = GRAVITY_WORLD
    rows = [TRAJECTORY_COLUMNS]
    for i in range(len(T)):
        rows.append(
            f"{world.graph_uid},{t_us[i]},{utc0 + world.traj_t_ns[i]},"
            f"{t[i, 0]:.9f},{t[i, 1]:.9f},{t[i, 2]:.9f},"
            f"{q[i, 0]:.12f},{q[i, 1]:.12f},{q[i, 2]:.12f},{q[i, 3]:.12f},"
            f"{v_device[i, 0]:.6f},{v_device[i, 1]:.6f},{v_device[i, 2]:.6f},"
            f"{w_device[i, 0]:.6f},{w_device[i, 1]:.6f},{w_device[i, 2]:.6f},"
            f"{g[0]:.6f},{g[1]:.6f},{g[2]:.6f},1.0,0,"
            "0.000000,0.000000,0.000000,0.000000000,0.000000000,0.000000000,1.000000000"
        )
    path.write_text("\n".join(rows) + "\n")


# --- semidense points -----------------------------------------------------------------------


@dataclass(frozen=True)
class Points:
    uid: np.ndarray  # (M,) int64
    xyz_world: np.ndarray  # (M, 3) as written (6 decimals)
    inv_dist_std: np.ndarray  # (M,) as written
    dist_std: np.ndarray  # (M,) as written
    outlier: np.ndarray  # (M,) bool
    surface_xyz: np.ndarray  # (M, 3) the true surface point on the ray of each point
    material: np.ndarray  # (M,) material of the surface seen (-1: ground)


def make_points(
    samples: list[render.SurfaceSamples], world: World, opts: PointOptions, rng: np.random.Generator
) -> Points:
    """MPS-like semidense points from the surface pixels picked in the rendered frames.

    Each point gets an ``inv_dist_std`` from a log-normal fitted to the fixture MPS sample
    and is displaced along its viewing ray by inverse-depth noise of that size (MPS
    parametrises points by inverse distance); ``dist_std = inv_dist_std * d^2``.
    ``outlier_share`` of them are made wrong, with the same kind of uncertainties: half
    float in free space in front of their surface, half anywhere over the walkway.
    """
    scene = world.scene
    samples = [smp for smp in samples if len(smp.depth)]
    if not samples:
        zeros3 = np.zeros((0, 3))
        return Points(
            np.zeros(0, np.int64),
            zeros3,
            np.zeros(0),
            np.zeros(0),
            np.zeros(0, bool),
            zeros3,
            np.zeros(0, np.int64),
        )
    depth = np.concatenate([smp.depth for smp in samples])
    dirs = np.concatenate([smp.direction for smp in samples])
    origins = np.concatenate([np.repeat(smp.origin[None], len(smp.depth), 0) for smp in samples])
    material = np.concatenate([smp.material for smp in samples])
    surface = origins + dirs * depth[:, None]
    m = len(depth)
    inv_std = opts.inv_dist_std_median * np.exp(opts.inv_dist_std_log_sigma * rng.normal(size=m))
    # Inverse-depth noise; clamped so that the depth stays positive.
    inv_depth = np.maximum(1.0 / depth + inv_std * rng.normal(size=m), 1.0 / 60.0)
    measured = 1.0 / inv_depth
    outlier = rng.uniform(size=m) < opts.outlier_share
    floating = rng.uniform(size=m) < 0.5
    floaters = outlier & floating
    measured[floaters] = depth[floaters] * rng.uniform(0.25, 0.75, floaters.sum())
    xyz = origins + dirs * measured[:, None]
    anywhere = outlier & ~floating
    hw = scene.half_width
    xyz[anywhere] = np.stack(
        [
            rng.uniform(-2.0, scene.options.length_m + 2.0, anywhere.sum()),
            rng.uniform(-hw, hw, anywhere.sum()),
            rng.uniform(0.0, 4.0, anywhere.sum()),
        ],
        1,
    )
    dist = np.linalg.norm(xyz - origins, axis=1)
    dist_std = inv_std * dist**2
    uid = 10 + np.cumsum(rng.integers(1, 4, m))  # increasing, with gaps, as MPS uids
    # Kept exactly as written: 6 decimals for positions, 6 significant digits for the stds.
    xyz_w = np.array([float(f"{v:.6f}") for v in xyz.ravel()]).reshape(-1, 3)
    inv_w = np.array([float(f"{v:.6g}") for v in inv_std])
    dist_w = np.array([float(f"{v:.6g}") for v in dist_std])
    return Points(uid, xyz_w, inv_w, dist_w, outlier, surface, material)


def write_points(path: Path, world: World, points: Points) -> None:
    """MPS ``semidense_points.csv.gz`` (same columns as ``global_points.csv.gz``)."""
    lines = [POINT_COLUMNS]
    g = world.graph_uid
    for i in range(len(points.uid)):
        x, y, z = points.xyz_world[i]
        lines.append(
            f"{points.uid[i]},{g},{x:.6f},{y:.6f},{z:.6f},"
            f"{points.inv_dist_std[i]:.6g},{points.dist_std[i]:.6g}"
        )
    # mtime=0 keeps the gzip bytes a function of the content only.
    with (
        open(path, "wb") as raw,
        gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=6, mtime=0) as fh,
    ):
        fh.write(("\n".join(lines) + "\n").encode())


# --- frames -----------------------------------------------------------------------------------

_WORKER: dict = {}


def _render_frames(indices: list[int]) -> list[tuple]:
    """Render and write frames ``indices`` (runs in a worker, state in ``_WORKER``); each
    frame draws its point samples from its own generator, so workers do not change them."""
    w = _WORKER
    world, renderer, rgb_dir, opts = w["world"], w["renderer"], w["rgb_dir"], w["opts"]
    fmt = opts.image_format
    per_frame = opts.points.per_second * opts.frame_stride / opts.fps
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if fmt == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    out = []
    for i in indices:
        rng = np.random.default_rng([opts.seed, 3, int(world.frame_index[i])])
        world_T_camera = world.frame_world_T_device[i] @ world.device_T_camera
        r = renderer.render(
            world.scene,
            world_T_camera,
            float(world.walk_time(world.frame_t_ns[i])),
            n_samples=int(rng.poisson(per_frame)) if per_frame > 0 else 0,
            rng=rng,
            max_depth=opts.points.max_distance_m,
        )
        ok, buf = cv2.imencode(f".{fmt}", cv2.cvtColor(r.image, cv2.COLOR_RGB2BGR), params)
        if not ok:
            raise OutputError(f"cannot encode frame {i}")
        (rgb_dir / f"{world.frame_index[i]:06d}.{fmt}").write_bytes(buf.tobytes())
        out.append((i, (r.person_pixels, r.head_pixels, r.head_boxes), r.samples))
    return out


def render_frames(
    world: World, opts: SynthOptions, rgb_dir: Path, workers: int = 1, progress: bool = True
) -> tuple[dict[int, tuple], list[render.SurfaceSamples]]:
    """Render every frame of ``world`` into ``rgb_dir``. Returns per-frame person pixel
    counts and head boxes, and the surface samples for the points, in frame order."""
    if workers < 1:
        raise SynthError(f"workers must be at least 1, got {workers}")
    camera = render.fisheye_from_dict(world.calibration)
    _WORKER.update(
        world=world,
        renderer=render.FisheyeRenderer(camera, opts.antialias),
        rgb_dir=rgb_dir,
        opts=opts,
    )
    n = len(world.frame_t_ns)
    chunks = [list(range(s, min(n, s + 8))) for s in range(0, n, 8)]
    pixels: dict[int, tuple] = {}
    samples: dict[int, render.SurfaceSamples] = {}
    bar = tqdm(total=n, desc="render", unit="frame", disable=not progress)
    try:
        if workers == 1:
            results = map(_render_frames, chunks)
        else:
            import multiprocessing as mp

            pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"))
            results = pool.map(_render_frames, chunks)
        for items in results:
            for i, px, smp in items:
                pixels[i] = px
                if smp is not None:
                    samples[i] = smp
            bar.update(len(items))
    finally:
        if workers > 1:
            pool.shutdown(cancel_futures=True)
        bar.close()
        _WORKER.clear()
    return pixels, [samples[i] for i in sorted(samples)]


# --- ground truth -----------------------------------------------------------------------------


def _distance_to_people(head_xyz: np.ndarray, people, state: render.PeopleState) -> np.ndarray:
    """Distance (P,) from a point to each person's body cylinder or head ellipsoid bound."""
    out = np.zeros(len(people))
    for j, p in enumerate(people):
        radial = max(0.0, float(np.linalg.norm(head_xyz[:2] - state.xy[j])) - p.radius)
        top = p.body_top + state.bob[j]
        vertical = max(0.0, head_xyz[2] - top, -head_xyz[2])
        body = float(np.hypot(radial, vertical))
        head = max(0.0, float(np.linalg.norm(head_xyz - state.head_center[j])) - max(p.HEAD_RADII))
        out[j] = min(body, head)
    return out


def ground_truth_tables(world: World, pixels: dict[int, tuple]) -> tuple[pa.Table, pa.Table]:
    """Per-frame and per-(frame, person) ground truth."""
    scene, walk = world.scene, world.walk
    people = scene.people
    device_T_cpf = world.device_T_cpf
    frames = {
        k: []
        for k in (
            "index",
            "t_ns",
            "walk_t_s",
            "mode",
            "speed_mps",
            "head_yaw_offset_deg",
            "nearest_person_m",
            "nearest_person_id",
            "visible_person_ids",
            "n_visible",
            "reacting_to_person_id",
            "world_T_device",
            "world_T_camera",
            "world_T_cpf",
        )
    }
    rows = {
        k: []
        for k in (
            "index",
            "t_ns",
            "person_id",
            "kind",
            "x",
            "y",
            "z",
            "distance_m",
            "visible",
            "pixels",
            "head_pixels",
            "head_u0",
            "head_v0",
            "head_u1",
            "head_v1",
        )
    }
    for i, t_ns in enumerate(world.frame_t_ns):
        t_s = float(world.walk_time(t_ns))
        sim_i = min(int(round(t_s / walk_mod.SIM_DT)), len(walk.sim_t_s) - 1)
        world_T_device = world.frame_world_T_device[i]
        world_T_cpf = world_T_device @ device_T_cpf
        head = world_T_cpf[:3, 3]
        state = render.people_state(people, t_s)
        dist = _distance_to_people(head, people, state)
        person_px, head_px, head_box = pixels[i]
        visible = person_px > 0
        forward = world_T_cpf[:3, 2]
        yaw_off = np.degrees(
            walk_mod._wrap(np.arctan2(forward[1], forward[0]) - walk.body_heading[sim_i])
        )
        frames["index"].append(int(world.frame_index[i]))
        frames["t_ns"].append(int(t_ns))
        frames["walk_t_s"].append(t_s)
        frames["mode"].append(walk_mod.MODES[walk.mode[sim_i]])
        frames["speed_mps"].append(float(walk.speed[sim_i]))
        frames["head_yaw_offset_deg"].append(float(yaw_off))
        frames["nearest_person_m"].append(float(dist.min()) if len(dist) else float("inf"))
        frames["nearest_person_id"].append(int(np.argmin(dist)) if len(dist) else -1)
        frames["visible_person_ids"].append([int(j) for j in np.flatnonzero(visible)])
        frames["n_visible"].append(int(visible.sum()))
        frames["reacting_to_person_id"].append(int(walk.conflict[sim_i]))
        frames["world_T_device"].append(world_T_device.ravel().tolist())
        frames["world_T_camera"].append((world_T_device @ world.device_T_camera).ravel().tolist())
        frames["world_T_cpf"].append(world_T_cpf.ravel().tolist())
        for j, p in enumerate(people):
            rows["index"].append(int(world.frame_index[i]))
            rows["t_ns"].append(int(t_ns))
            rows["person_id"].append(p.person_id)
            rows["kind"].append(p.kind)
            x, y, z = state.head_center[j]
            rows["x"].append(float(x))
            rows["y"].append(float(y))
            rows["z"].append(float(z))
            rows["distance_m"].append(float(dist[j]))
            rows["visible"].append(bool(visible[j]))
            rows["pixels"].append(int(person_px[j]))
            rows["head_pixels"].append(int(head_px[j]))
            for k, name in enumerate(("head_u0", "head_v0", "head_u1", "head_v1")):
                rows[name].append(int(head_box[j, k]))
    frame_schema = pa.schema(
        [
            ("index", pa.int64()),
            ("t_ns", pa.int64()),
            ("walk_t_s", pa.float64()),
            ("mode", pa.string()),
            ("speed_mps", pa.float64()),
            ("head_yaw_offset_deg", pa.float64()),
            ("nearest_person_m", pa.float64()),
            ("nearest_person_id", pa.int64()),
            ("visible_person_ids", pa.list_(pa.int64())),
            ("n_visible", pa.int64()),
            ("reacting_to_person_id", pa.int64()),
            ("world_T_device", pa.list_(pa.float64(), 16)),
            ("world_T_camera", pa.list_(pa.float64(), 16)),
            ("world_T_cpf", pa.list_(pa.float64(), 16)),
        ]
    )
    people_schema = pa.schema(
        [
            ("index", pa.int64()),
            ("t_ns", pa.int64()),
            ("person_id", pa.int64()),
            ("kind", pa.string()),
            ("x", pa.float64()),
            ("y", pa.float64()),
            ("z", pa.float64()),
            ("distance_m", pa.float64()),
            ("visible", pa.bool_()),
            ("pixels", pa.int64()),
            ("head_pixels", pa.int64()),
            ("head_u0", pa.int64()),
            ("head_v0", pa.int64()),
            ("head_u1", pa.int64()),
            ("head_v1", pa.int64()),
        ]
    )
    return pa.table(frames, schema=frame_schema), pa.table(rows, schema=people_schema)


def points_table(points: Points) -> pa.Table:
    return pa.table(
        {
            "uid": pa.array(points.uid, pa.int64()),
            "x": points.xyz_world[:, 0],  # as written to semidense_points.csv.gz
            "y": points.xyz_world[:, 1],
            "z": points.xyz_world[:, 2],
            "inv_dist_std": points.inv_dist_std,
            "dist_std": points.dist_std,
            "outlier": pa.array(points.outlier, pa.bool_()),
            "surface_x": points.surface_xyz[:, 0],
            "surface_y": points.surface_xyz[:, 1],
            "surface_z": points.surface_xyz[:, 2],
            "error_m": np.linalg.norm(points.xyz_world - points.surface_xyz, axis=1),
            "material": pa.array(
                ["ground" if m < 0 else scene_mod.MATERIAL_NAMES[m] for m in points.material],
                pa.string(),
            ),
        }
    )


# --- the folder -------------------------------------------------------------------------------


def _manifest(opts: SynthOptions, world: World, counts: dict) -> dict:
    return {
        "generator": GENERATOR,
        "format_version": FORMAT_VERSION,
        "toolkit_version": __version__,
        "seed": opts.seed,
        "options": opts.to_json(),
        "graph_uid": world.graph_uid,
        "device_T_cpf": world.device_T_cpf.tolist(),
        "walker": {
            "preferred_speed_mps": world.walk.preferred_speed,
            "eye_height_m": world.walk.eye_height,
        },
        "time": {
            "first_frame_ns": int(world.frame_t_ns[0]),
            "fps": opts.fps,
            "frame_stride": opts.frame_stride,
            "trajectory_start_ns": int(world.traj_t_ns[0]),
            "trajectory_end_ns": int(world.traj_t_ns[-1]),
            "walk_clock_zero_ns": world.t0_ns,
        },
        "counts": counts,
        "scene": world.scene.to_json(),
        "complete": True,
    }


def is_complete(root: Path, opts: SynthOptions) -> bool:
    """Whether ``root`` holds a finished synthetic recording made with ``opts``."""
    path = Path(root) / "ground_truth" / "scene.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return (
        meta.get("generator") == GENERATOR
        and meta.get("format_version") == FORMAT_VERSION
        and meta.get("complete") is True
        and meta.get("options") == json.loads(json.dumps(opts.to_json()))
    )


def _scene(root: Path) -> dict:
    try:
        scene = json.loads((root / "ground_truth" / "scene.json").read_text())
    except (OSError, ValueError):
        return {}
    return scene if isinstance(scene, dict) else {}


def _is_ours(root: Path) -> bool:
    return _scene(root).get("generator") == GENERATOR


@dataclass(frozen=True)
class SynthResult:
    path: Path
    status: str  # "written" or "skipped" (complete with the same options)
    frames: int
    seconds: float


def synthesize(
    out_dir: Path,
    opts: SynthOptions,
    name: str | None = None,
    workers: int = 1,
    progress: bool = True,
    overwrite: bool = False,
) -> SynthResult:
    """Write a synthetic recording to ``out_dir/name``.

    A complete recording made with the same options is kept as it is; one made with other
    options is rebuilt only with ``overwrite``. A folder there that is not a synthetic
    recording is never touched. The folder is built beside it and renamed when complete.
    """
    start = time.perf_counter()
    out_dir = Path(out_dir)
    name = name or f"synth_seed{opts.seed}"
    if not name or "/" in name or name.startswith("."):
        raise SynthError(f"bad recording name {name!r}")
    root = out_dir / name
    if is_complete(root, opts):
        frames = json.loads((root / "ground_truth" / "scene.json").read_text())["counts"]["frames"]
        return SynthResult(root, "skipped", int(frames), 0.0)
    complete_other = _is_ours(root) and _scene(root).get("complete") is True
    replace = overwrite or not complete_other  # an incomplete one of ours is redone
    check_output(root, SYNTHETIC, replace)
    try:
        with building(root, SYNTHETIC, replace) as tmp:
            for d in ("rgb", "mps/slam", "ground_truth"):
                (tmp / d).mkdir(parents=True)
            world = _write_recording(tmp, opts, workers, progress)
    except OSError as exc:
        raise OutputError(f"cannot write the recording ({exc.strerror or exc})", root) from exc
    return SynthResult(root, "written", len(world.frame_t_ns), time.perf_counter() - start)


def _write_recording(tmp: Path, opts: SynthOptions, workers: int, progress: bool) -> World:
    rgb_dir, slam_dir, gt_dir = tmp / "rgb", tmp / "mps" / "slam", tmp / "ground_truth"
    world = build_world(opts)
    write_trajectory(slam_dir / "closed_loop_trajectory.csv", world)
    (rgb_dir / "calibration.json").write_text(json.dumps(world.calibration, indent=1))
    with (rgb_dir / "frames.csv").open("w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(["index", "t_ns"])
        writer.writerows(zip(world.frame_index.tolist(), world.frame_t_ns.tolist(), strict=True))
    pixels, samples = render_frames(world, opts, rgb_dir, workers, progress)
    points = make_points(samples, world, opts.points, np.random.default_rng([opts.seed, 1]))
    write_points(slam_dir / "semidense_points.csv.gz", world, points)
    frames_gt, people_gt = ground_truth_tables(world, pixels)
    pq.write_table(frames_gt, gt_dir / "frames.parquet")
    pq.write_table(people_gt, gt_dir / "people.parquet")
    pq.write_table(points_table(points), gt_dir / "points.parquet")
    counts = {
        "frames": len(world.frame_t_ns),
        "trajectory_rows": len(world.traj_t_ns),
        "points": int(len(points.uid)),
        "outliers": int(points.outlier.sum()),
        "people": len(world.scene.people),
    }
    # Written last: its presence (with "complete") marks a finished recording.
    (gt_dir / "scene.json").write_text(json.dumps(_manifest(opts, world, counts), indent=1))
    return world


def synthetic_recording(
    out_dir: Path,
    opts: SynthOptions,
    name: str | None = None,
    workers: int = 1,
    progress: bool = True,
    location: str = "synthetic",
):
    """Write (or reuse) a synthetic recording and open it as a ``Recording``."""
    result = synthesize(out_dir, opts, name=name, workers=workers, progress=progress)
    return open_synthetic_recording(result.path, location=location)


def open_synthetic_recording(root: Path, name: str | None = None, location: str = "synthetic"):
    """The ``Recording`` of a synthetic folder, through the same reader as any frame folder."""
    from and_dataset.sources.folder import open_folder_recording

    return open_folder_recording(Path(root), name=name, location=location)


def replace(opts: SynthOptions, **changes) -> SynthOptions:
    """``opts`` with top-level or nested changes (``scene__crowd_per_100m2=...``); invalid
    values raise ``SynthError`` with the reason."""
    nested: dict[str, dict] = {}
    top = {}
    for key, value in changes.items():
        if "__" in key:
            part, sub = key.split("__", 1)
            nested.setdefault(part, {})[sub] = value
        else:
            top[key] = value
    try:
        for part, sub in nested.items():
            top[part] = dataclasses.replace(getattr(opts, part), **sub)
        return dataclasses.replace(opts, **top)
    except ValueError as exc:
        raise SynthError(str(exc)) from exc


__all__ = [
    "PointOptions",
    "SceneOptions",
    "SynthError",
    "SynthOptions",
    "SynthResult",
    "WalkOptions",
    "World",
    "build_world",
    "is_complete",
    "open_synthetic_recording",
    "replace",
    "synthesize",
    "synthetic_recording",
]
