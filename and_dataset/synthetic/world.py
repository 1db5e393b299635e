"""The synthetic world in memory: scene, walk, trajectory and frame poses (nothing written)."""

from __future__ import annotations

import uuid
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from and_dataset.geometry.se3 import interpolate_poses, make_T
from and_dataset.synthetic import crowd, junctions, street
from and_dataset.synthetic import walker as walk_mod
from and_dataset.synthetic.devices import rgb_calibration
from and_dataset.synthetic.give_way import give_way
from and_dataset.synthetic.options import (
    FIRST_FRAME_NS,
    TRAJECTORY_DT_NS,
    TRAJECTORY_MARGIN_NS,
    SynthError,
    SynthOptions,
)
from and_dataset.synthetic.route import Route
from and_dataset.synthetic.scene import JUNCTION_LAYOUTS, Scene


@dataclass(frozen=True)
class World:
    """The synthetic world in memory: scene, walk and every pose and time written."""

    scene: Scene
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


@dataclass(frozen=True)
class WalkSetup:
    """What the walk is simulated in and with: the scene with its people (before they give
    way to the walker), the route, the walker, and the seed's generator as the walk finds it."""

    scene: Scene
    route: Route
    speed: float
    eye_height: float
    rng: np.random.Generator
    t0_ns: int  # device time of walk clock 0
    traj_t_ns: np.ndarray  # (N,) device time of the trajectory samples


def plan_walk(opts: SynthOptions) -> WalkSetup:
    """The scene, people, route and walker of ``opts``, drawn from its seed in order."""
    rng = np.random.default_rng(opts.seed)
    if opts.scene.layout in JUNCTION_LAYOUTS:
        scene = junctions.build_junction_scene(opts.scene, rng)
    else:
        scene = street.build_static_scene(opts.scene, rng)
    speed, eye = walk_mod.draw_walker(opts.walker, rng)
    walk_s = opts.duration_s + 2 * TRAJECTORY_MARGIN_NS * 1e-9
    route = walk_mod.plan_route(scene, walk_s * 2.0)
    schedule = walk_mod.expected_schedule(scene, route, opts.walker, speed, walk_s)
    scene = crowd.with_people(scene, rng, schedule)
    route = walk_mod.plan_route(scene, walk_s * 2.0)  # around the standers too
    t0_ns = FIRST_FRAME_NS - TRAJECTORY_MARGIN_NS
    n_traj = int(round(walk_s * 1e9 / TRAJECTORY_DT_NS)) + 1
    traj_t_ns = t0_ns + np.arange(n_traj, dtype=np.int64) * TRAJECTORY_DT_NS
    return WalkSetup(scene, route, speed, eye, rng, t0_ns, traj_t_ns)


def build_world(opts: SynthOptions) -> World:
    """Scene, walk, trajectory and frame poses for ``opts`` (nothing is written)."""
    setup = plan_walk(opts)
    scene, rng, t0_ns, traj_t_ns = setup.scene, setup.rng, setup.t0_ns, setup.traj_t_ns
    walk_t_s = (traj_t_ns - t0_ns) * 1e-9
    walk = walk_mod.walk(
        scene, setup.route, opts.walker, setup.speed, setup.eye_height, walk_t_s, rng
    )
    scene = give_way(scene, walk.t_s, walk.world_T_cpf[:, :2, 3])  # people step aside too
    calibration = rgb_calibration(opts.image_size, opts.camera)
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


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    q = Rotation.from_matrix(R).as_quat()
    return np.where(q[:, 3:4] < 0, -q, q)


def _trajectory_text(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translations (%.9f) and quaternions (%.12f) as written, parsed back to float."""
    t = np.array([float(f"{v:.9f}") for v in T[:, :3, 3].ravel()]).reshape(-1, 3)
    q = np.array([float(f"{v:.12f}") for v in _quat_xyzw(T[:, :3, :3]).ravel()]).reshape(-1, 4)
    return t, q
