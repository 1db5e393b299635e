"""Per-pixel labels the renderer knows exactly: class and depth of every pixel of an upright
pinhole frame, with its RGB, for pretraining the ``synthetic-pretrained`` backbone.

Frames are rendered at the model's input camera directly (a centred pinhole, ``size`` x
``size`` at ``focal`` px, the upright camera ingest stores), not through the fisheye and the
undistortion. The RGB averages ``supersample`` x ``supersample`` rays per pixel (as the area
resize of the loader does); class and depth come from the pixel-centre ray. Depth is the
camera z-depth in metres (0 where the ray meets nothing: sky), the stored depth's meaning.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from and_dataset.geometry.camera import turn_R, upright_turn
from and_dataset.geometry.se3 import inverse
from and_dataset.synthetic.primitives import GROUND_ID, SKY_ID, people_state, primitives_at
from and_dataset.synthetic.raycast import cast_culled
from and_dataset.synthetic.scene import FACADE, KERB, Scene
from and_dataset.synthetic.shading import shade

CLASSES = ("sky", "ground", "facade", "obstacle", "person")
SKY, GROUND, FACADE_CLASS, OBSTACLE, PERSON = range(len(CLASSES))


@dataclass(frozen=True)
class LabelledFrame:
    """One upright pinhole frame and what each pixel shows."""

    image: np.ndarray  # (S, S, 3) uint8
    label: np.ndarray  # (S, S) uint8 index into CLASSES
    depth: np.ndarray  # (S, S) float32 camera z-depth, m; 0 = sky


def pinhole_rays(size: int, focal: float, supersample: int = 1) -> np.ndarray:
    """Unit rays (3, size * size * supersample^2) of a centred pinhole, X right, Y down, Z
    forward, pixel-major (the sub-samples of a pixel are consecutive)."""
    c = (size - 1) / 2.0
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    v, u, ov, ou = np.meshgrid(np.arange(size), np.arange(size), offs, offs, indexing="ij")
    x, y = (u + ou - c) / focal, (v + ov - c) / focal
    rays = np.stack([x.ravel(), y.ravel(), np.ones(x.size)])
    return rays / np.linalg.norm(rays, axis=0, keepdims=True)


def classes_of(prims, pid: np.ndarray) -> np.ndarray:
    """The CLASSES index of each primitive id a ray hit: kerbs count as ground (walked over),
    every other box but facades, and every static cylinder, as obstacles."""
    n_box, n_cyl, _ = prims.counts
    out = np.full(pid.shape, OBSTACLE, dtype=np.uint8)
    out[pid == SKY_ID] = SKY
    out[pid == GROUND_ID] = GROUND
    box = (pid >= 0) & (pid < n_box)
    material = prims.box_material[pid[box]]
    out[np.flatnonzero(box)[material == FACADE]] = FACADE_CLASS
    out[np.flatnonzero(box)[material == KERB]] = GROUND
    cyl = (pid >= n_box) & (pid < n_box + n_cyl)
    out[np.flatnonzero(cyl)[prims.cyl_person[pid[cyl] - n_box] >= 0]] = PERSON
    out[pid >= n_box + n_cyl] = PERSON  # heads
    return out


def render_labelled(
    scene: Scene,
    world_T_camera: np.ndarray,
    t_s: float,
    size: int,
    focal: float,
    supersample: int = 2,
) -> LabelledFrame:
    """The scene at walk time ``t_s`` through the pinhole at ``world_T_camera`` (4, 4; camera
    X right, Y down, Z forward)."""
    if size < 1 or focal <= 0 or supersample < 1:
        raise ValueError(f"need size >= 1, focal > 0, supersample >= 1; got {size}, {focal}")
    prims = primitives_at(scene, people_state(scene.people, t_s))
    R, o = world_T_camera[:3, :3], world_T_camera[:3, 3]
    centre = pinhole_rays(size, focal, 1)
    t, pid = cast_culled(prims, o, R @ centre)
    depth = np.where(pid == SKY_ID, 0.0, t * centre[2]).astype(np.float32)
    label = classes_of(prims, pid)
    sub = pinhole_rays(size, focal, supersample)
    d = (R @ sub).astype(np.float32)
    ts, ps = cast_culled(prims, o, d)
    rgb = shade(scene, prims, o, d, ts, ps).reshape(size * size, supersample**2, 3).mean(1)
    image = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8).reshape(size, size, 3)
    return LabelledFrame(image, label.reshape(size, size), depth.reshape(size, size))


def upright_world_T_cameras(world) -> np.ndarray:
    """(F, 4, 4) the upright camera (as ingest stores it) at each rendered frame of a
    ``synthetic.World``."""
    turn = upright_turn(inverse(world.device_T_camera) @ world.device_T_cpf)
    turn4 = np.eye(4)
    turn4[:3, :3] = turn_R(turn)
    return world.frame_world_T_device @ (world.device_T_camera @ turn4)
