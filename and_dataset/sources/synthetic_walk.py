"""A walker's head trajectory through a synthetic scene, with the behaviours LookOut learns.

The walker follows lanes along the walkway (rerouted around planters), yields (slows,
stops, waits, looks at them) when a person is about to cross its path, side-steps people
standing or walking in its lane, and stops at every marked road to look left, right and
left again before crossing; the head bobs and sways with the gait, glances around and
pitches down near kerbs.

The head pose is Aria's central pupil frame (CPF: X left, Y up, Z forward, between the
eyes); the device sits on it by the factory ``device_T_cpf`` of the device rendered
(``synthetic_devices``: Gen1, device frame ``camera-slam-left``, or Gen2,
``slam-front-left``), so ``world_T_device = world_T_cpf @ inverse(device_T_cpf)``, as the
real devices define the CPF. With the CPF level, the Gen1 factory RGB extrinsics point the
RGB camera about 8 degrees down (Gen2: about 6); with the walker's nominal
head pitch of -3 degrees the camera looks about 11 degrees down, close to the median of the
real MPS sample walk (about -9 degrees), and the device X axis points down (0.98 of gravity
on that walk), as on a real head.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

from and_dataset.geometry.se3 import inverse, make_T
from and_dataset.sources.synthetic_devices import ARIA_DEVICE_T_CPF  # noqa: F401 (re-export)
from and_dataset.sources.synthetic_scene import Scene

# CPF axes in a forward-left-up head frame: CPF X = left, Y = up, Z = forward.
FLU_R_CPF = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

SIM_DT = 0.05  # s, the behaviour simulation step (20 Hz)
LATERAL_SPEED = 0.7  # m/s, side-steps
LATERAL_ACCEL = 2.5  # m/s^2
MODES = ("walk", "reroute", "avoid", "yield", "look", "cross", "turn", "start")


@dataclass(frozen=True)
class WalkOptions:
    """The walker; ``None`` draws a value from human ranges with the seed."""

    speed_mps: float | None = None  # preferred walking speed, drawn in [1.15, 1.45]
    eye_height_m: float | None = None  # drawn in [1.55, 1.75]
    head_pitch_deg: float = -3.0  # nominal CPF pitch while walking (negative = down)
    look_before_crossing: bool = True
    glance_every_s: float = 6.0  # mean time between random glances (0 disables)

    def __post_init__(self):
        if self.glance_every_s < 0:
            raise ValueError(f"glance_every_s must be >= 0, got {self.glance_every_s}")
        if self.speed_mps is not None and not 0.5 <= self.speed_mps <= 2.2:
            raise ValueError(f"speed_mps must be in [0.5, 2.2], got {self.speed_mps}")
        if self.eye_height_m is not None and not 1.0 <= self.eye_height_m <= 2.1:
            raise ValueError(f"eye_height_m must be in [1.0, 2.1], got {self.eye_height_m}")


@dataclass(frozen=True)
class Route:
    """The walker's planned path: dense samples with arc length, and road crossings."""

    xy: np.ndarray  # (K, 2)
    s: np.ndarray  # (K,) arc length
    lane_y: np.ndarray  # (K,) the lane before rerouting (NaN on U-turns)
    crossings: np.ndarray  # (C, 2): arc length of the stop point and of the far side

    def _lerp(self, table: np.ndarray, s) -> np.ndarray:
        """``table`` (K, 2) at arc lengths ``s``: the samples are evenly spaced."""
        u = np.clip(np.asarray(s, dtype=np.float64) / self.s[1], 0.0, len(self.s) - 1.000001)
        i = u.astype(np.int64)
        f = (u - i)[..., None]
        return table[i] * (1.0 - f) + table[i + 1] * f

    def at(self, s: np.ndarray) -> np.ndarray:
        return self._lerp(self.xy, s)

    def tangent(self, s: np.ndarray) -> np.ndarray:
        """Unit direction of travel, from the positions 0.25 m behind and ahead."""
        d = self._lerp(self._chords, s)
        return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)

    @cached_property
    def _chords(self) -> np.ndarray:
        return self.at(self.s + 0.25) - self.at(self.s - 0.25)


@dataclass(frozen=True)
class Walk:
    """The walk: head poses at the trajectory rate and behaviour labels at 20 Hz."""

    t_s: np.ndarray  # (N,) walk clock of the poses, s
    world_T_cpf: np.ndarray  # (N, 4, 4)
    sim_t_s: np.ndarray  # (M,) 20 Hz behaviour clock
    mode: np.ndarray  # (M,) index into MODES
    body_xy: np.ndarray  # (M, 2)
    body_heading: np.ndarray  # (M,) rad
    head_yaw_offset: np.ndarray  # (M,) head yaw relative to the body, rad
    speed: np.ndarray  # (M,) m/s
    conflict: np.ndarray  # (M,) id of the person the walker reacts to, -1 if none
    preferred_speed: float
    eye_height: float

    def world_T_device(self, device_T_cpf: np.ndarray) -> np.ndarray:
        """(N, 4, 4) the device frame of a device worn with CPF ``device_T_cpf``."""
        return self.world_T_cpf @ inverse(device_T_cpf)


def walker_lane(scene: Scene) -> float:
    """Walking lanes are at y = -lane (outbound, +X) and y = +lane (back): keep right."""
    return min(1.0, scene.half_width - 2.2)


def plan_route(scene: Scene, distance_m: float, spacing: float = 0.05) -> Route:
    """Out along y = -lane, U-turn, back along y = +lane, ... until ``distance_m`` is covered;
    lanes detour around static obstacles."""
    from and_dataset.sources.synthetic_scene import detour_profile

    opts = scene.options
    lane = walker_lane(scene)
    x0, x1 = 3.0, opts.length_m - 4.0
    radius = lane
    rects = scene.obstacle_footprints()
    ymax = scene.half_width - 2.0
    xs = np.arange(x0, x1 + 1e-9, 0.1)
    out_y = detour_profile(xs, -lane, rects, 0.75, -ymax, ymax)
    back_y = detour_profile(xs, lane, rects, 0.75, -ymax, ymax)
    pieces, lanes = [], []
    arc = np.linspace(-np.pi / 2, np.pi / 2, 40)
    total = 0.0
    leg_len = (x1 - x0) + np.pi * radius
    while total < distance_m + 10.0:
        pieces += [
            np.stack([xs, out_y], 1),
            np.stack([x1 + radius * np.cos(arc), radius * np.sin(arc)], 1),
        ]
        lanes += [np.full(len(xs), -lane), np.full(len(arc), np.nan)]
        pieces += [
            np.stack([xs[::-1], back_y[::-1]], 1),
            np.stack([x0 - radius * np.cos(arc), -radius * np.sin(arc)], 1),
        ]
        lanes += [np.full(len(xs), lane), np.full(len(arc), np.nan)]
        total += 2 * leg_len
    xy = np.concatenate(pieces)
    lane_y = np.concatenate(lanes)
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    xy, lane_y = xy[keep], lane_y[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    # Resample evenly.
    s_new = np.arange(0.0, s[-1], spacing)
    xy = np.stack([np.interp(s_new, s, xy[:, 0]), np.interp(s_new, s, xy[:, 1])], 1)
    lane_y = np.interp(s_new, s, np.nan_to_num(lane_y, nan=1e6))
    lane_y[np.abs(lane_y) > 1e5] = np.nan
    crossings = []
    for rx0, rx1 in scene.roads:
        for direction in (1.0, -1.0):
            near, far = (rx0 - 0.5, rx1 + 0.5) if direction > 0 else (rx1 + 0.5, rx0 - 0.5)
            dx = np.diff(xy[:, 0])
            on_lane = ~np.isnan(lane_y[:-1])
            hits = np.flatnonzero(
                on_lane
                & (np.sign(dx) == direction)
                & ((xy[:-1, 0] - near) * (xy[1:, 0] - near) <= 0)
            )
            for h in hits:
                fh = h + int(np.argmax(((xy[h:, 0] - far) * direction) >= 0))
                crossings.append((s_new[h], s_new[fh]))
    crossings = np.array(sorted(crossings), dtype=np.float64).reshape(-1, 2)
    return Route(xy=xy, s=s_new, lane_y=lane_y, crossings=crossings)


def expected_schedule(
    scene: Scene,
    route: Route,
    opts: WalkOptions,
    speed: float,
    duration_s: float,
    every_m: float = 8.0,
) -> list[tuple[float, float, float]]:
    """(x, y, t) of the walker every ``every_m`` of its lanes, from a walk through the scene
    without people (the same seed-free simulation); crossers are timed with it."""
    empty = dataclasses.replace(scene, people=())
    log = simulate(empty, route, opts, speed, duration_s, np.random.default_rng(0))
    out = []
    for s_mark in np.arange(every_m, log["s"][-1], every_m):
        i = int(np.argmax(log["s"] >= s_mark))
        j = min(int(np.searchsorted(route.s, s_mark)), len(route.s) - 1)
        if np.isnan(route.lane_y[j]):
            continue
        out.append((float(log["x"][i]), float(route.lane_y[j]), float(log["t"][i])))
    return out


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _keyframes(t: float, keys: list[tuple[float, float]]) -> float:
    """Value at ``t`` of a piecewise smoothstep through (time, value) keys."""
    if t <= keys[0][0]:
        return keys[0][1]
    for (ta, va), (tb, vb) in zip(keys[:-1], keys[1:], strict=True):
        if t <= tb:
            return va + (vb - va) * float(_smoothstep(np.array((t - ta) / max(tb - ta, 1e-9))))
    return keys[-1][1]


class _PeopleTable:
    """People positions on the 20 Hz grid, for the walker's look-ahead."""

    def __init__(self, scene: Scene, t_end: float):
        self.t = np.arange(0.0, t_end + 4.0, SIM_DT)
        n = len(scene.people)
        self.xy = np.zeros((len(self.t), n, 2))
        self.heading = np.zeros((len(self.t), n))
        self.speed = np.zeros((len(self.t), n))
        self.radius = np.array([p.radius for p in scene.people]).reshape(n)
        for j, p in enumerate(scene.people):
            self.xy[:, j], self.heading[:, j], self.speed[:, j] = p.state(self.t)

    def at(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = min(i, len(self.t) - 1)
        return self.xy[i], self.heading[i], self.speed[i]


def simulate(
    scene: Scene,
    route: Route,
    opts: WalkOptions,
    speed: float,
    duration_s: float,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """The 20 Hz behaviour simulation: arc length, lateral offset, speed, mode, gaze."""
    n_steps = int(np.ceil(duration_s / SIM_DT)) + 1
    people = _PeopleTable(scene, n_steps * SIM_DT)
    hw = scene.half_width
    rects = scene.obstacle_footprints()
    zebra = scene.options.zebra_width_m / 2
    horizon = np.arange(1, 13) * 5  # look-ahead steps: 0.25 .. 3.0 s
    safe = 0.25 + 0.6  # walker radius + margin, plus the person's radius
    s, e, e_target, v, ve = 0.0, 0.0, 0.0, 0.0, 0.0
    heading = float(np.arctan2(*route.tangent(np.array(0.0))[::-1]))
    crossing_i = 0
    look_start, look_keys = None, None
    crossing_now = False
    clear_for = 0.0
    yield_to, yield_since = -1, 0.0  # the crosser the walker stops for
    glance_until, glance_yaw = -1.0, 0.0
    next_glance = float(rng.exponential(opts.glance_every_s)) if opts.glance_every_s > 0 else np.inf
    log = {
        k: np.zeros(n_steps)
        for k in ("s", "e", "v", "x", "y", "heading", "yaw_target", "pitch_target")
    }
    log["mode"] = np.zeros(n_steps, dtype=np.int64)
    log["conflict"] = np.full(n_steps, -1, dtype=np.int64)  # person the walker reacts to
    for i in range(n_steps):
        t = i * SIM_DT
        mode = "walk"
        v_des = speed
        yaw_target = 0.0
        pitch_target = 0.0
        tangent = route.tangent(np.array(s))
        normal = np.array([-tangent[1], tangent[0]])
        # Road crossings: brake to the stop point, look, then cross.
        if crossing_i < len(route.crossings):
            s_stop, s_far = route.crossings[crossing_i]
            if not crossing_now:
                gap = s_stop - s
                if gap < 3.0:
                    pitch_target = np.radians(-14.0) * float(_smoothstep(np.array(1.0 - gap / 3.0)))
                if opts.look_before_crossing:
                    v_des = min(v_des, np.sqrt(2.0 * 0.9 * max(gap, 0.0)))
                    if gap < 0.08 and v < 0.15:
                        if look_start is None:
                            look_start = t
                            left1, right1, left2 = np.radians(
                                rng.uniform([55, 55, 20], [80, 80, 45])
                            )
                            look_keys = [
                                (0.0, 0.0),
                                (0.55, left1),
                                (1.05, left1),
                                (1.7, -right1),
                                (2.25, -right1),
                                (2.75, left2),
                                (3.05, left2),
                                (3.45, 0.0),
                            ]
                        mode = "look"
                        v_des = 0.0
                        yaw_target = _keyframes(t - look_start, look_keys)
                        if t - look_start >= look_keys[-2][0]:
                            crossing_now, look_start = True, None
                elif gap < 0.3:
                    crossing_now = True
            if crossing_now:
                mode = "cross"
                v_des = speed * 1.1
                if s_far - s < 2.5:
                    pitch_target = np.radians(-10.0)
                if s >= s_far:
                    crossing_now = False
                    crossing_i += 1
        lane_y = np.interp(s, route.s, np.nan_to_num(route.lane_y, nan=1e6))
        on_turn = lane_y > 1e5
        if mode == "walk" and on_turn:
            mode = "turn"
        elif mode == "walk" and abs(route.at(np.array(s))[1] - lane_y) > 0.1:
            mode = "reroute"
        # People: look ahead 3 s with the walker at (at least) 70 % of its speed.
        pxy, phead, pspeed = people.at(i)
        conflict = None
        if len(scene.people):
            # Standing at a kerb the walker predicts itself standing; otherwise walking on.
            v_pred = v if mode == "look" else max(v, 0.7 * speed)
            w_future = route.at(s + v_pred * horizon * SIM_DT) + e * normal
            p_future = people.xy[np.minimum(i + horizon, len(people.t) - 1)]  # (12, P, 2)
            d = np.linalg.norm(p_future - w_future[:, None, :], axis=-1) - people.radius
            now = (
                np.linalg.norm(pxy - (route.at(np.array(s)) + e * normal), axis=-1) - people.radius
            )
            d = np.concatenate([now[None], d], axis=0)
            hit = d < safe
            if hit.any():
                k, j = np.unravel_index(np.argmax(hit.reshape(-1)), hit.shape)
                conflict = (int(k), int(j))
        looking = mode == "look"
        if conflict is not None and yield_to < 0 and not looking:
            k, j = conflict
            u = np.array([np.cos(phead[j]), np.sin(phead[j])])
            if pspeed[j] > 0.3 and abs(float(u @ tangent)) < 0.65:
                # A person crossing the walker's path: stop short of their track, or, when
                # already too close to stop before it, hurry across ahead of them.
                pos_now = route.at(np.array(s)) + e * normal
                ahead_m = float((pxy[j] - pos_now) @ tangent)
                clear = safe + people.radius[j] + 0.1
                if ahead_m - clear - v * v / (2 * 1.2) > -0.3:
                    yield_to, yield_since = j, t
                else:
                    mode = "avoid"
                    v_des = max(v_des, 1.2 * speed)
                    log["conflict"][i] = j
                    clear_for = 0.0
                    conflict = None
        if yield_to >= 0:
            # Stop short of the crosser's track and wait until they are past.
            j = yield_to
            pos_now = route.at(np.array(s)) + e * normal
            ahead_m = float((pxy[j] - pos_now) @ tangent)
            across = float((pxy[j] - pos_now) @ normal)
            moving = np.array([np.cos(phead[j]), np.sin(phead[j])]) @ normal * pspeed[j]
            clear = safe + people.radius[j] + 0.1
            passed = (across * np.sign(moving) > clear) or abs(moving) < 0.2
            if passed or ahead_m < -0.3 or t - yield_since > 12.0:
                yield_to = -1
            else:
                mode = "yield"
                log["conflict"][i] = j
                clear_for = 0.0
                v_des = min(v_des, np.sqrt(2.0 * 1.2 * max(ahead_m - clear, 0.0)))
                conflict = None  # handled
                rel = pxy[j] - pos_now
                gaze = _wrap(np.arctan2(rel[1], rel[0]) - heading)
                yaw_target = float(np.clip(gaze, -1.1, 1.1)) * 0.8
        if conflict is not None:
            k, j = conflict
            log["conflict"][i] = j
            clear_for = 0.0
            u = np.array([np.cos(phead[j]), np.sin(phead[j])])
            # Side-step: pass the person on the side with room, clear of static things;
            # where there is not room enough, step as far aside as there is and slow down.
            ahead = int(horizon[max(k - 1, 0)])
            s_k = s + v_pred * ahead * SIM_DT
            base_k = route.at(np.array(s_k))
            normal_k = _normal(route, s_k)
            e_p = float((people.xy[min(i + ahead, len(people.t) - 1), j] - base_k) @ normal_k)
            need = safe + people.radius[j] + 0.1
            cands = _free_offsets(route, (s, s_k), rects, hw, zebra if crossing_now else None)
            cands = _reachable(cands, e)
            wide = cands[np.abs(cands - e_p) >= need] if len(cands) else cands
            if len(wide):
                e_target = float(wide[np.argmin(np.abs(wide - e))])
                mode = "avoid" if mode in ("walk", "reroute", "turn") else mode
                # Slow down when the side-step cannot be made before the encounter.
                t_meet = float(horizon[k - 1]) * SIM_DT if k > 0 else 0.0
                if _side_step_time(abs(e_target - e)) > t_meet - 0.2:
                    v_des = min(v_des, 0.0 if k <= 2 else 0.4 * speed)
            else:
                if len(cands):
                    e_target = float(cands[np.argmax(np.abs(cands - e_p))])
                if not looking:
                    # No room to pass: follow a person going the same way, slow down for
                    # one coming towards the walker, stop when contact is near.
                    mode = "yield"
                    same_way = float(u @ tangent) > 0.5 and pspeed[j] > 0.3
                    if same_way and k > 2:
                        v_des = min(v_des, pspeed[j] * 0.9)
                    else:
                        v_des = 0.0 if k <= 4 else min(v_des, 0.5 * speed)
            if not looking:
                rel = pxy[j] - (route.at(np.array(s)) + e * normal)
                gaze = _wrap(np.arctan2(rel[1], rel[0]) - heading)
                yaw_target = float(np.clip(gaze, -1.1, 1.1)) * 0.8
        elif yield_to < 0:
            clear_for += SIM_DT
            if clear_for > 1.0:
                e_target = 0.0
        # Whatever the people ask for, keep the offset clear of static things just ahead
        # (the route itself is: nothing to check while on it).
        if abs(e) > 0.02 or abs(e_target) > 0.02:
            arcs = tuple(s + max(v, 0.5) * np.array([0.0, 0.5, 1.0, 1.5]))
            here = route.at(np.array(s))
            near = rects[(rects[:, 2] > here[0] - 6.0) & (rects[:, 0] < here[0] + 6.0)]
            zone = zebra if crossing_now else None
            free = _reachable(_free_offsets(route, arcs, near, hw, zone), e)
            if len(free) and np.min(np.abs(free - e_target)) > 0.05:
                e_target = float(free[np.argmin(np.abs(free - e_target))])
        if opts.look_before_crossing and mode == "look":
            pass
        elif t >= next_glance and mode in ("walk", "reroute"):
            glance_yaw = float(rng.choice([-1, 1]) * np.radians(rng.uniform(15, 35)))
            glance_until = t + float(rng.uniform(0.6, 1.5))
            next_glance = glance_until + float(rng.exponential(opts.glance_every_s))
        if t < glance_until and mode in ("walk", "reroute", "turn"):
            yaw_target = glance_yaw
        if t < 1.0:
            mode = "start"
        # Integrate: bounded acceleration and lateral rate.
        accel = 0.8 if v_des > v else 1.6
        v = v + float(np.clip(v_des - v, -accel * SIM_DT, accel * SIM_DT))
        # Lateral motion with bounded speed and acceleration: side-steps are S-curves.
        ve_des = float(np.clip(3.0 * (e_target - e), -LATERAL_SPEED, LATERAL_SPEED))
        ve = ve + float(np.clip(ve_des - ve, -LATERAL_ACCEL * SIM_DT, LATERAL_ACCEL * SIM_DT))
        e = e + ve * SIM_DT
        pos_before = route.at(np.array(s)) + e * normal
        s = s + v * SIM_DT
        tangent = route.tangent(np.array(s))
        normal = np.array([-tangent[1], tangent[0]])
        pos = route.at(np.array(s)) + e * normal
        step = pos - pos_before
        if np.linalg.norm(step) > 0.2 * SIM_DT:
            heading = float(np.arctan2(step[1], step[0]))
        log["s"][i], log["e"][i], log["v"][i] = s, e, v
        log["x"][i], log["y"][i], log["heading"][i] = pos[0], pos[1], heading
        log["yaw_target"][i], log["pitch_target"][i] = yaw_target, pitch_target
        log["mode"][i] = MODES.index(mode)
    log["t"] = np.arange(n_steps) * SIM_DT
    return log


def _side_step_time(distance: float) -> float:
    """Seconds to move ``distance`` sideways from rest (bounded speed and acceleration)."""
    ramp = LATERAL_SPEED**2 / LATERAL_ACCEL
    if distance < ramp:
        return 2.0 * float(np.sqrt(distance / LATERAL_ACCEL))
    return distance / LATERAL_SPEED + LATERAL_SPEED / LATERAL_ACCEL


def _normal(route: Route, s: float) -> np.ndarray:
    tangent = route.tangent(np.array(s))
    return np.array([-tangent[1], tangent[0]])


def _free_offsets(
    route: Route, arcs: tuple[float, ...], rects: np.ndarray, half_width: float, zebra: float | None
) -> np.ndarray:
    """Lateral offsets (up to 3 m) free of static obstacles at every arc length."""
    cands = np.arange(-3.0, 3.0001, 0.1)
    ok = np.ones(len(cands), dtype=bool)
    inflated = rects + np.array([-0.5, -0.5, 0.5, 0.5])
    for s in arcs:
        xy = route.at(np.array(s)) + cands[:, None] * _normal(route, s)
        ok &= np.abs(xy[:, 1]) < half_width - 0.6
        if zebra is not None:
            ok &= np.abs(xy[:, 1]) < zebra - 0.3
        inside = (
            (xy[:, None, 0] > inflated[None, :, 0])
            & (xy[:, None, 0] < inflated[None, :, 2])
            & (xy[:, None, 1] > inflated[None, :, 1])
            & (xy[:, None, 1] < inflated[None, :, 3])
        )
        ok &= ~inside.any(axis=1)
    return cands[ok]


def _reachable(offsets: np.ndarray, e: float, step: float = 0.1) -> np.ndarray:
    """The run of consecutive free ``offsets`` that holds (or is nearest to) ``e``: the
    walker cannot pass through an obstacle to reach an offset on its other side."""
    if len(offsets) == 0:
        return offsets
    breaks = np.flatnonzero(np.diff(offsets) > step * 1.5) + 1
    runs = np.split(offsets, breaks)
    dist = [0.0 if r[0] - step / 2 <= e <= r[-1] + step / 2 else min(abs(r - e)) for r in runs]
    return runs[int(np.argmin(dist))]


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def head_poses(
    log: dict[str, np.ndarray],
    t_s: np.ndarray,
    speed: float,
    eye_height: float,
    head_pitch: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """world_T_cpf (N, 4, 4) at ``t_s`` from the 20 Hz log: smooth base motion plus gait."""
    sim_t = log["t"]
    heading = gaussian_filter1d(np.unwrap(log["heading"]), 3.0, mode="nearest")
    # Head yaw follows its target with a ~0.2 s lag, like a head-neck system.
    yaw_off = gaussian_filter1d(log["yaw_target"], 3.0, mode="nearest")
    pitch = head_pitch + gaussian_filter1d(log["pitch_target"], 6.0, mode="nearest")
    noise = gaussian_filter1d(rng.normal(size=(3, len(sim_t))), 8.0, axis=1, mode="nearest")
    noise *= np.radians([2.0, 1.0, 0.5])[:, None] / np.maximum(
        noise.std(axis=1, keepdims=True), 1e-9
    )
    x = CubicSpline(sim_t, log["x"])(t_s)
    y = CubicSpline(sim_t, log["y"])(t_s)
    yaw = CubicSpline(sim_t, heading + yaw_off + noise[0])(t_s)
    pitch = CubicSpline(sim_t, pitch + noise[1])(t_s)
    roll = CubicSpline(sim_t, noise[2])(t_s)
    v = np.interp(t_s, sim_t, log["v"])
    # Gait: cadence grows with speed; vertical bob at the step rate, sway at the stride rate.
    cadence = np.clip(1.8 + 0.5 * (v - 1.25), 1.4, 2.3)  # steps / s
    dt = np.diff(t_s, prepend=t_s[0])
    phase = np.cumsum(cadence * dt)
    amp = _smoothstep(v / 0.8) * (speed / 1.3)
    base_heading = np.interp(t_s, sim_t, heading)
    left = np.stack([-np.sin(base_heading), np.cos(base_heading)], 1)
    z = eye_height + 0.022 * amp * np.cos(2 * np.pi * phase)
    sway = 0.015 * amp * np.sin(np.pi * phase)
    x, y = x + sway * left[:, 0], y + sway * left[:, 1]
    pitch = pitch + np.radians(1.2) * amp * np.sin(2 * np.pi * phase + 0.6)
    roll = roll + np.radians(1.5) * amp * np.sin(np.pi * phase + 0.3)
    yaw = yaw + np.radians(1.0) * amp * np.sin(np.pi * phase)
    world_R_flu = _rot_z(yaw) @ _rot_y(-pitch) @ _rot_x(roll)
    return make_T(world_R_flu @ FLU_R_CPF, np.stack([x, y, z], 1))


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2
    )


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2
    )


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2
    )


def draw_walker(opts: WalkOptions, rng: np.random.Generator) -> tuple[float, float]:
    """Preferred speed and eye height: the options, or drawn from human ranges."""
    speed = opts.speed_mps if opts.speed_mps is not None else float(rng.uniform(1.15, 1.45))
    eye = opts.eye_height_m if opts.eye_height_m is not None else float(rng.uniform(1.55, 1.75))
    return speed, eye


def walk(
    scene: Scene,
    route: Route,
    opts: WalkOptions,
    speed: float,
    eye_height: float,
    t_s: np.ndarray,
    rng: np.random.Generator,
) -> Walk:
    """Simulate the walk and return head poses at ``t_s`` (walk clock, s, from 0)."""
    log = simulate(scene, route, opts, speed, float(t_s[-1]), rng)
    world_T_cpf = head_poses(log, t_s, speed, eye_height, np.radians(opts.head_pitch_deg), rng)
    return Walk(
        conflict=log["conflict"],
        t_s=t_s,
        world_T_cpf=world_T_cpf,
        sim_t_s=log["t"],
        mode=log["mode"],
        body_xy=np.stack([log["x"], log["y"]], 1),
        body_heading=log["heading"],
        head_yaw_offset=log["yaw_target"],
        speed=log["v"],
        preferred_speed=speed,
        eye_height=eye_height,
    )
