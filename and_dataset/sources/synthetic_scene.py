"""A procedural street scene for synthetic recordings: analytic primitives and walking people.

World frame as MPS: metres, Z up, ground at z = 0. The walkway runs along +X between two rows
of building fronts at ``|y| = walkway_width / 2``; cross streets (roads along Y, with zebra
crossings and kerbs) cut it every ``block_m``. Pillars, benches and planters stand on the
walkway; people walk along it, cross it, or stand. Everything is a box, a vertical cylinder
or (for heads) an ellipsoid, so rays can be cast against it in closed form.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass

import numpy as np

# Material ids (the renderer shades by these).
GROUND, FACADE, KERB, PILLAR, BENCH, PLANTER, BODY, HEAD = range(8)
MATERIAL_NAMES = ("ground", "facade", "kerb", "pillar", "bench", "planter", "body", "head")


@dataclass(frozen=True)
class SceneOptions:
    """Scene size and crowd; defaults make a busy pedestrian street with two road crossings."""

    length_m: float = 80.0  # walkway length along X
    walkway_width_m: float = 8.0  # between the two building fronts
    block_m: float = 28.0  # distance between cross streets
    road_width_m: float = 7.0
    zebra_width_m: float = 4.0  # width (along Y) of the marked crossing, kerb dropped there
    tile_m: float = 0.6  # checkerboard paving tile
    crowd_per_100m2: float = 1.5  # people per 100 m^2 of walkway
    planters_per_100m: float = 6.0  # obstacles standing in the walking lanes
    # awnings / signs hanging across the walkway, undersides 1.9-2.1 m up (walkers pass under
    # them, heads close to their points: a tighter scene for Col_stt); 0 leaves none
    overhangs_per_100m: float = 0.0

    def __post_init__(self):
        if self.length_m < 20:
            raise ValueError(f"length_m must be at least 20 m, got {self.length_m}")
        if not 6.0 <= self.walkway_width_m <= 30.0:
            raise ValueError(f"walkway_width_m must be in [6, 30], got {self.walkway_width_m}")
        if self.crowd_per_100m2 < 0 or self.planters_per_100m < 0 or self.overhangs_per_100m < 0:
            raise ValueError(
                "crowd_per_100m2, planters_per_100m and overhangs_per_100m must be >= 0"
            )
        if self.zebra_width_m >= self.walkway_width_m - 1.0:
            raise ValueError("zebra_width_m must leave room for kerbs on the walkway")
        if self.block_m < self.road_width_m + 4.0:
            raise ValueError("block_m must exceed road_width_m by at least 4 m")
        if self.tile_m <= 0.05 or self.road_width_m < 3.0:
            raise ValueError("tile_m must exceed 0.05 m and road_width_m 3 m")


@dataclass(frozen=True)
class Boxes:
    """Axis-aligned boxes."""

    lo: np.ndarray  # (N, 3)
    hi: np.ndarray  # (N, 3)
    material: np.ndarray  # (N,) int
    color: np.ndarray  # (N, 3) base colour in [0, 1]
    seed: np.ndarray  # (N,) int, per-instance texture variation


@dataclass(frozen=True)
class Cylinders:
    """Vertical cylinders (axis along Z) with a flat top."""

    xy: np.ndarray  # (N, 2) axis position
    radius: np.ndarray  # (N,)
    z0: np.ndarray  # (N,)
    z1: np.ndarray  # (N,)
    material: np.ndarray  # (N,)
    color: np.ndarray  # (N, 3)
    seed: np.ndarray  # (N,)


@dataclass(frozen=True)
class Person:
    """One pedestrian walking back and forth along ``path_xy`` (a stander has a 1-point path)."""

    person_id: int
    kind: str  # "stroller" (along the walkway), "crosser" (across it), "stander"
    path_xy: np.ndarray  # (K, 2) polyline
    speed: float  # m/s
    pause_s: float  # wait at each end of the path
    phase_s: float  # time offset into the back-and-forth cycle
    height: float  # top of head, m
    radius: float  # body cylinder radius
    facing: float  # heading of a stander, rad
    shirt: np.ndarray  # (3,)
    trousers: np.ndarray  # (3,)
    skin: np.ndarray  # (3,)
    hair: np.ndarray  # (3,)

    # A head is an ellipsoid: forward, sideways and vertical semi-axes (m).
    HEAD_RADII = (0.095, 0.08, 0.115)

    @property
    def head_z(self) -> float:
        return self.height - self.HEAD_RADII[2]

    @property
    def body_top(self) -> float:
        return self.height - 2 * self.HEAD_RADII[2] - 0.02

    def _cumlen(self) -> np.ndarray:
        seg = np.linalg.norm(np.diff(self.path_xy, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    def _arc(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length along the path and the walking direction sign (+1, -1, 0 at rest)."""
        length = self._cumlen()[-1]
        if length <= 0 or self.speed <= 0:
            return np.zeros_like(t), np.zeros_like(t)
        walk = length / self.speed
        cycle = 2 * (walk + self.pause_s)
        u = np.mod(t + self.phase_s, cycle)
        s = np.where(u < walk, u * self.speed, length)
        d = np.where(u < walk, 1.0, 0.0)
        back = u >= walk + self.pause_s
        ub = u - walk - self.pause_s
        s = np.where(back, np.where(ub < walk, length - ub * self.speed, 0.0), s)
        d = np.where(back, np.where(ub < walk, -1.0, 0.0), d)
        return s, d

    def _at_arc(self, s: np.ndarray) -> np.ndarray:
        cum = self._cumlen()
        x = np.interp(s, cum, self.path_xy[:, 0])
        y = np.interp(s, cum, self.path_xy[:, 1])
        return np.stack([x, y], axis=-1)

    def state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (T, 2), heading (T,) and speed (T,) at times ``t`` (s, walk clock)."""
        t = np.asarray(t, dtype=np.float64)
        s, d = self._arc(t)
        xy = self._at_arc(s)
        if len(self.path_xy) < 2:
            return xy, np.full(t.shape, self.facing), np.zeros(t.shape)
        # Heading from a centred difference along the path, so bends turn smoothly.
        ahead = self._at_arc(s + 0.3 * np.where(d == 0, 1.0, d))
        behind = self._at_arc(s - 0.3 * np.where(d == 0, 1.0, d))
        delta = ahead - behind
        heading = np.arctan2(delta[..., 1], delta[..., 0])
        # At rest at an end, face back along the path (about to return).
        end = self.path_xy[-1] - self.path_xy[-2]
        start = self.path_xy[1] - self.path_xy[0]
        at_end = (d == 0) & (s > 0)
        at_start = (d == 0) & (s <= 0)
        heading = np.where(at_end, np.arctan2(end[1], end[0]), heading)
        heading = np.where(at_start, np.arctan2(start[1], start[0]), heading)
        return xy, heading, np.abs(d) * self.speed

    def to_json(self) -> dict:
        out = {k: v for k, v in asdict(self).items() if not isinstance(v, np.ndarray)}
        out.update(
            path_xy=np.round(self.path_xy, 4).tolist(),
            shirt=self.shirt.tolist(),
            trousers=self.trousers.tolist(),
            skin=self.skin.tolist(),
            hair=self.hair.tolist(),
            head_radii=list(self.HEAD_RADII),
        )
        return out


@dataclass(frozen=True)
class Scene:
    """Static primitives, the ground layout, the people, and the walker's lanes."""

    options: SceneOptions
    boxes: Boxes
    box_kinds: tuple[str, ...]
    cylinders: Cylinders
    cylinder_kinds: tuple[str, ...]
    roads: np.ndarray  # (R, 2) x ranges of the cross streets
    people: tuple[Person, ...]
    sun_dir: np.ndarray  # (3,) unit vector towards the sun

    @property
    def half_width(self) -> float:
        return self.options.walkway_width_m / 2.0

    def obstacle_footprints(self) -> np.ndarray:
        """XY rectangles (N, 4: x0, y0, x1, y1) of every static thing a walker must avoid,
        standing people included."""
        b = self.boxes
        low = (b.lo[:, 2] < 1.9) & (b.material != KERB)
        rects = [np.concatenate([b.lo[low, :2], b.hi[low, :2]], axis=1)]
        c = self.cylinders
        rects.append(np.concatenate([c.xy - c.radius[:, None], c.xy + c.radius[:, None]], axis=1))
        for p in self.people:
            if p.kind == "stander":
                r = p.radius + 0.25  # personal space
                rects.append(np.concatenate([p.path_xy[0] - r, p.path_xy[0] + r])[None])
        return np.concatenate(rects, axis=0)

    def walkway_footprints(self) -> np.ndarray:
        """The obstacle footprints that stand on the walkway (not the buildings along it)."""
        rects = self.obstacle_footprints()
        hw = self.half_width - 1e-6
        return rects[(rects[:, 1] < hw) & (rects[:, 3] > -hw)]

    def to_json(self) -> dict:
        b, c = self.boxes, self.cylinders
        return {
            "frame": "MPS world: metres, Z up, ground z = 0",
            "options": asdict(self.options),
            "roads_x": self.roads.tolist(),
            "sun_dir": self.sun_dir.tolist(),
            "boxes": [
                {
                    "kind": k,
                    "lo": np.round(b.lo[i], 6).tolist(),
                    "hi": np.round(b.hi[i], 6).tolist(),
                    "material": MATERIAL_NAMES[b.material[i]],
                    "color": np.round(b.color[i], 4).tolist(),
                }
                for i, k in enumerate(self.box_kinds)
            ],
            "cylinders": [
                {
                    "kind": k,
                    "xy": np.round(c.xy[i], 6).tolist(),
                    "radius": float(c.radius[i]),
                    "z0": float(c.z0[i]),
                    "z1": float(c.z1[i]),
                    "material": MATERIAL_NAMES[c.material[i]],
                }
                for i, k in enumerate(self.cylinder_kinds)
            ],
            "people": [p.to_json() for p in self.people],
        }


# --- layout ----------------------------------------------------------------------------


def road_ranges(opts: SceneOptions) -> np.ndarray:
    """X ranges of the cross streets, leaving at least 8 m of walkway at both ends."""
    xs = []
    x = opts.block_m
    while x + opts.road_width_m <= opts.length_m - 8.0:
        xs.append((x, x + opts.road_width_m))
        x += opts.block_m
    return np.asarray(xs, dtype=np.float64).reshape(-1, 2)


def _in_roads(x0: float, x1: float, roads: np.ndarray, margin: float) -> bool:
    return bool(np.any((x1 > roads[:, 0] - margin) & (x0 < roads[:, 1] + margin)))


class _Builder:
    def __init__(self):
        self.box_rows: list[tuple] = []
        self.cyl_rows: list[tuple] = []

    def box(self, kind, lo, hi, material, color, seed):
        self.box_rows.append((kind, lo, hi, material, color, seed))

    def cylinder(self, kind, xy, radius, z0, z1, material, color, seed):
        self.cyl_rows.append((kind, xy, radius, z0, z1, material, color, seed))

    def boxes(self) -> tuple[Boxes, tuple[str, ...]]:
        rows = self.box_rows
        return (
            Boxes(
                lo=np.array([r[1] for r in rows], dtype=np.float64).reshape(-1, 3),
                hi=np.array([r[2] for r in rows], dtype=np.float64).reshape(-1, 3),
                material=np.array([r[3] for r in rows], dtype=np.int64),
                color=np.array([r[4] for r in rows], dtype=np.float64).reshape(-1, 3),
                seed=np.array([r[5] for r in rows], dtype=np.int64),
            ),
            tuple(r[0] for r in rows),
        )

    def cylinders(self) -> tuple[Cylinders, tuple[str, ...]]:
        rows = self.cyl_rows
        return (
            Cylinders(
                xy=np.array([r[1] for r in rows], dtype=np.float64).reshape(-1, 2),
                radius=np.array([r[2] for r in rows], dtype=np.float64),
                z0=np.array([r[3] for r in rows], dtype=np.float64),
                z1=np.array([r[4] for r in rows], dtype=np.float64),
                material=np.array([r[5] for r in rows], dtype=np.int64),
                color=np.array([r[6] for r in rows], dtype=np.float64).reshape(-1, 3),
                seed=np.array([r[7] for r in rows], dtype=np.int64),
            ),
            tuple(r[0] for r in rows),
        )


def _facades(b: _Builder, opts: SceneOptions, roads: np.ndarray, rng: np.random.Generator):
    """Building fronts on both sides, between cross streets, plus end walls across the walkway."""
    hw = opts.walkway_width_m / 2
    edges = np.concatenate([[-6.0], roads.ravel(), [opts.length_m + 6.0]]).reshape(-1, 2)
    for side in (-1.0, 1.0):
        for x0, x1 in edges:
            x = x0
            while x < x1 - 0.5:
                w = min(float(rng.uniform(6.0, 14.0)), x1 - x)
                if x1 - (x + w) < 3.0:
                    w = x1 - x
                height = float(rng.uniform(7.0, 18.0))
                depth = 12.0
                y0, y1 = (hw, hw + depth) if side > 0 else (-hw - depth, -hw)
                color = rng.uniform([0.45, 0.3, 0.25], [0.85, 0.75, 0.65])
                b.box(
                    "building",
                    (x, y0, 0.0),
                    (x + w, y1, height),
                    FACADE,
                    color,
                    rng.integers(1 << 30),
                )
                x += w
    for x0, x1 in ((-12.0, -6.0), (opts.length_m + 6.0, opts.length_m + 12.0)):
        color = rng.uniform([0.45, 0.3, 0.25], [0.85, 0.75, 0.65])
        b.box(
            "building",
            (x0, -hw - 12, 0.0),
            (x1, hw + 12, 16.0),
            FACADE,
            color,
            rng.integers(1 << 30),
        )


def _kerbs(b: _Builder, opts: SceneOptions, roads: np.ndarray):
    """Kerbs along both road edges on the walkway, dropped over the zebra crossing."""
    hw, zw = opts.walkway_width_m / 2, opts.zebra_width_m / 2
    for x0, x1 in roads:
        for xe in (x0 - 0.15, x1):
            for ya, yb in ((-hw, -zw), (zw, hw)):
                b.box("kerb", (xe, ya, 0.0), (xe + 0.15, yb, 0.12), KERB, (0.78, 0.77, 0.74), 0)


def _street_furniture(b: _Builder, opts: SceneOptions, roads: np.ndarray, rng: np.random.Generator):
    """Pillars (lamp posts, colonnade) and benches along the building lines, planters in lanes."""
    hw = opts.walkway_width_m / 2
    x = 3.0
    while x < opts.length_m - 2.0:
        for side in (-1.0, 1.0):
            xp = x + float(rng.uniform(-0.6, 0.6))
            if _in_roads(xp - 1.0, xp + 1.0, roads, 1.0):
                continue
            r = float(rng.uniform(0.12, 0.25))
            yp = side * (hw - 0.7)
            color = rng.uniform([0.2, 0.2, 0.2], [0.7, 0.7, 0.75])
            b.cylinder(
                "pillar",
                (xp, yp),
                r,
                0.0,
                float(rng.uniform(3.0, 4.5)),
                PILLAR,
                color,
                rng.integers(1 << 30),
            )
            # A bench between this pillar and the next, half the time.
            if rng.random() < 0.5 and not _in_roads(xp + 1.0, xp + 4.0, roads, 1.5):
                yb = side * (hw - 1.25)
                depth = 0.45
                y0, y1 = yb - depth / 2, yb + depth / 2
                bx0 = xp + 1.2
                wood = rng.uniform([0.45, 0.28, 0.15], [0.65, 0.42, 0.25])
                b.box(
                    "bench",
                    (bx0, y0, 0.0),
                    (bx0 + 1.6, y1, 0.45),
                    BENCH,
                    wood,
                    rng.integers(1 << 30),
                )
                # Backrest on the side towards the building.
                yr = (y1 - 0.08, y1) if side > 0 else (y0, y0 + 0.08)
                b.box(
                    "bench",
                    (bx0, yr[0], 0.45),
                    (bx0 + 1.6, yr[1], 0.85),
                    BENCH,
                    wood,
                    rng.integers(1 << 30),
                )
        x += float(rng.uniform(5.0, 7.0))
    # Planters in the walking lanes make walkers reroute.
    n = int(round(opts.planters_per_100m * opts.length_m / 100.0))
    placed: list[tuple[float, float]] = []
    for _ in range(20 * n):
        if len(placed) >= n:
            break
        xp = float(rng.uniform(8.0, opts.length_m - 8.0))
        yp = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 1.6))
        if _in_roads(xp - 0.6, xp + 0.6, roads, 6.0):
            continue
        if any(abs(xp - q[0]) < 7.0 for q in placed):
            continue
        placed.append((xp, yp))
        s = float(rng.uniform(0.45, 0.6))
        color = rng.uniform([0.25, 0.35, 0.2], [0.45, 0.6, 0.35])
        b.box(
            "planter",
            (xp - s, yp - s, 0.0),
            (xp + s, yp + s, float(rng.uniform(0.5, 0.9))),
            PLANTER,
            color,
            rng.integers(1 << 30),
        )


def _overhangs(b: _Builder, opts: SceneOptions, roads: np.ndarray, rng: np.random.Generator):
    """Slatted awnings and signs across the walkway between the pillar rows, undersides
    1.9-2.1 m above the ground (above ``obstacle_footprints``' 1.9 m: walkers pass under)."""
    hw = opts.walkway_width_m / 2
    n = int(round(opts.overhangs_per_100m * opts.length_m / 100.0))
    placed: list[float] = []
    for _ in range(20 * n):
        if len(placed) >= n:
            break
        x0 = float(rng.uniform(2.0, opts.length_m - 6.0))
        length = float(rng.uniform(1.5, 4.0))
        if _in_roads(x0, x0 + length, roads, 1.0) or any(abs(x0 - q) < 3.0 for q in placed):
            continue
        placed.append(x0)
        z0 = float(rng.uniform(1.9, 2.1))
        wood = rng.uniform([0.35, 0.25, 0.15], [0.7, 0.5, 0.35])
        b.box(
            "overhang",
            (x0, -hw + 1.0, z0),
            (x0 + length, hw - 1.0, z0 + float(rng.uniform(0.08, 0.25))),
            BENCH,
            wood,
            rng.integers(1 << 30),
        )


# --- lanes and detours -----------------------------------------------------------------


def detour_profile(
    x: np.ndarray,
    y_lane: float,
    rects: np.ndarray,
    clearance: float,
    y_min: float,
    y_max: float,
    slope: float = 0.35,
) -> np.ndarray:
    """Lateral position y(x) of a lane that passes every rectangle with ``clearance``.

    Each rectangle overlapping the lane is passed on the side that needs less shift (and fits
    between ``y_min`` and ``y_max``); the profile ramps in and out with |dy/dx| <= ``slope``.
    """
    upper = np.full(x.shape, np.inf)
    lower = np.full(x.shape, -np.inf)
    for x0, y0, x1, y1 in rects:
        if y1 + clearance <= y_lane - 1e-9 or y0 - clearance >= y_lane + 1e-9:
            continue
        span = (x >= x0 - clearance) & (x <= x1 + clearance)
        if not span.any():
            continue
        go_left = y1 + clearance  # pass with the rectangle on the right (larger y)
        go_right = y0 - clearance
        left_ok, right_ok = go_left <= y_max, go_right >= y_min
        if left_ok and (not right_ok or go_left - y_lane <= y_lane - go_right):
            lower[span] = np.maximum(lower[span], go_left)
        elif right_ok:
            upper[span] = np.minimum(upper[span], go_right)
    # Slope-limited envelopes: upper(x) = min_i upper_i + slope |x - x_i| (lower alike).
    upper = np.minimum(
        slope * x + np.minimum.accumulate(upper - slope * x),
        -slope * x + np.minimum.accumulate((upper + slope * x)[::-1])[::-1],
    )
    lower = np.maximum(
        -slope * x + np.maximum.accumulate(lower + slope * x),
        slope * x + np.maximum.accumulate((lower - slope * x)[::-1])[::-1],
    )
    return np.clip(y_lane, lower, upper)


def _people(
    opts: SceneOptions,
    roads: np.ndarray,
    rects: np.ndarray,
    rng: np.random.Generator,
    crossing_times: list[tuple[float, float, float]],
) -> tuple[Person, ...]:
    """Strollers along the walkway, crossers across it, standers; ``crossing_times`` lists
    (x, y, t) where the walker is expected, so that crossers cross in front of it."""
    hw = opts.walkway_width_m / 2
    n = int(round(opts.crowd_per_100m2 * opts.length_m * opts.walkway_width_m / 100.0))
    kinds = rng.choice(["stroller", "crosser", "stander"], size=n, p=[0.5, 0.3, 0.2])
    people = []
    xs = np.arange(0.5, opts.length_m - 0.5, 0.1)
    crossing_times = list(crossing_times)
    for pid, kind in enumerate(kinds):
        height = float(rng.uniform(1.55, 1.92))
        radius = float(rng.uniform(0.17, 0.23))
        speed = float(rng.uniform(0.9, 1.45))
        pause = float(rng.uniform(1.0, 6.0))
        facing = float(rng.uniform(-np.pi, np.pi))
        phase = float(rng.uniform(0.0, 100.0))
        if kind == "stroller":
            # Inner lanes: the building-side strip belongs to pillars and benches.
            lane = float(rng.uniform(-hw + 2.2, hw - 2.2))
            ys = detour_profile(xs, lane, rects, radius + 0.35, -hw + 2.0, hw - 2.0)
            step = max(1, len(xs) // 200)
            path = np.stack([xs[::step], ys[::step]], axis=1)
            x0, x1 = sorted(rng.uniform(0.5, opts.length_m - 0.5, size=2))
            keep = (path[:, 0] >= x0 - 15) & (path[:, 0] <= x1 + 15)
            path = path[keep] if keep.sum() >= 2 else path
        elif kind == "crosser":
            path = None
            for _ in range(50):
                if crossing_times and rng.random() < 0.8:
                    xw, yw, tw = crossing_times.pop(int(rng.integers(len(crossing_times))))
                    xc = xw + float(rng.uniform(2.5, 4.0))
                else:
                    xc, yw, tw = float(rng.uniform(2.0, opts.length_m - 2.0)), 0.0, None
                ok_x = not _in_roads(xc - 0.8, xc + 0.8, roads, 0.5)
                clear = ~((rects[:, 0] < xc + radius + 0.3) & (rects[:, 2] > xc - radius - 0.3))
                if ok_x and clear.all():
                    path = np.array([[xc, -hw + 0.5], [xc, hw - 0.5]])
                    if rng.random() < 0.5:
                        path = path[::-1].copy()
                    if tw is not None:
                        # Reach the walker's lane just after the walker would reach xc - 1.5 m.
                        t_lane = tw + (xc - xw - 1.5) / 1.3 + float(rng.uniform(-0.3, 0.7))
                        phase = float(abs(yw - path[0, 1]) / speed - t_lane)
                    break
            if path is None:
                kind = "stander"
        if kind == "stander":
            # Stand clear of obstacles and other standers, so that walkers can pass around.
            taken = np.array([q.path_xy[0] for q in people if q.kind == "stander"]).reshape(-1, 2)
            for _ in range(100):
                p = np.array(
                    [rng.uniform(2.0, opts.length_m - 2.0), rng.uniform(-hw + 0.8, hw - 0.8)]
                )
                # Keep 6 m (along X) from obstacles in the inner lanes, so that a walker
                # passing one has room to pass the next.
                inner = (rects[:, 1] < hw - 2.0) & (rects[:, 3] > -hw + 2.0)
                margin = np.where(inner, 6.0, 1.6)
                far = (p[0] < rects[:, 0] - margin) | (p[0] > rects[:, 2] + margin)
                far |= (p[1] < rects[:, 1] - 1.6) | (p[1] > rects[:, 3] + 1.6)
                alone = np.all(np.linalg.norm(taken - p, axis=1) > 3.0)
                if far.all() and alone and not _in_roads(p[0], p[0], roads, 2.0):
                    break
            path = p[None, :]
            speed, pause = 0.0, 0.0
        people.append(
            Person(
                person_id=pid,
                kind=str(kind),
                path_xy=np.asarray(path, dtype=np.float64),
                speed=speed,
                pause_s=pause,
                phase_s=phase,
                height=height,
                radius=radius,
                facing=facing,
                shirt=rng.uniform(0.05, 0.95, size=3),
                trousers=rng.uniform(0.05, 0.45, size=3),
                skin=_skin(rng),
                hair=rng.uniform(0.03, 0.35, size=1).repeat(3) * np.array([1.0, 0.8, 0.6]),
            )
        )
    return tuple(people)


def _skin(rng: np.random.Generator) -> np.ndarray:
    tone = float(rng.uniform(0.3, 1.0))
    return np.array([0.95, 0.76, 0.62]) * tone + np.array([0.35, 0.22, 0.15]) * (1 - tone)


def build_static_scene(opts: SceneOptions, rng: np.random.Generator) -> Scene:
    """The static scene (buildings, kerbs, pillars, benches, planters), without people."""
    roads = road_ranges(opts)
    b = _Builder()
    _facades(b, opts, roads, rng)
    _kerbs(b, opts, roads)
    _street_furniture(b, opts, roads, rng)
    if opts.overhangs_per_100m > 0:  # no draws otherwise: older scenes stay byte-identical
        _overhangs(b, opts, roads, rng)
    boxes, box_kinds = b.boxes()
    cylinders, cylinder_kinds = b.cylinders()
    return Scene(
        options=opts,
        boxes=boxes,
        box_kinds=box_kinds,
        cylinders=cylinders,
        cylinder_kinds=cylinder_kinds,
        roads=roads,
        people=(),
        sun_dir=_unit(np.array([0.4, -0.55, 0.75])),
    )


def with_people(
    scene: Scene, rng: np.random.Generator, walker_schedule: list[tuple[float, float, float]] = ()
) -> Scene:
    """``scene`` populated; ``walker_schedule`` holds (x, y, t) of the walker's expected passes,
    used to send most crossers across the walkway just in front of it."""
    people = _people(scene.options, scene.roads, scene.walkway_footprints(), rng, walker_schedule)
    return dataclasses.replace(scene, people=people)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)
