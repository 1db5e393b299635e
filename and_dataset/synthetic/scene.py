"""A procedural street scene for synthetic recordings: analytic primitives and walking people.

World frame as MPS: metres, Z up, ground at z = 0. The walkway runs along +X between two rows
of building fronts at ``|y| = walkway_width / 2``; cross streets (roads along Y, with zebra
crossings and kerbs) cut it every ``block_m``. Pillars, benches and planters stand on the
walkway; people walk along it, cross it, or stand. Everything is a box, a vertical cylinder
or (for heads) an ellipsoid, so rays can be cast against it in closed form.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

# Material ids (the renderer shades by these).
GROUND, FACADE, KERB, PILLAR, BENCH, PLANTER, BODY, HEAD = range(8)
MATERIAL_NAMES = ("ground", "facade", "kerb", "pillar", "bench", "planter", "body", "head")
LAYOUTS = ("straight", "junctions", "corners")
JUNCTION_LAYOUTS = ("junctions", "corners")  # side streets (synthetic.junctions)
# Upper bounds, far above any street the presets or benches use (at most 160 m, 6 people
# per 100 m^2, 12 obstacles and 100 lane walkers per 100 m): beyond them a scene takes
# memory or time without end (people are placed and rendered one by one).
MAX_LENGTH_M = 2000.0  # the walker turns at the end walls: no walk needs a longer street
MAX_PER_100 = 100.0  # people per 100 m^2; obstacles, awnings, lane walkers per 100 m
MAX_PEOPLE = 3000  # the crowd and the lane walkers together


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
    # people walking the walker's own lanes end to end, both ways (head-on meetings and
    # people ahead of or behind it in its lane, whatever the timing); 0 leaves none
    lane_walkers_per_100m: float = 0.0
    # share of the walker's expected passes (one every 8 m) met by an extra crosser timed
    # to cross 2.5-4 m ahead of it, so that it must stop or hurry; 0 leaves none
    timed_crossers: float = 0.0
    # people step aside for the walker when it comes towards them, keeping this gap (m)
    # between the bodies (synthetic.give_way); 0: they walk their paths whatever it does
    give_way_m: float = 0.0
    # "straight": one walkway along X with road crossings and U-turns at the end walls;
    # "junctions" (synthetic.junctions): the walkway meets dead-end side streets the walker
    # turns into, with other facades and obstacles (a street family for testing only);
    # "corners": the same walkways and fences, with the straight family's look (paving,
    # fronts, furniture, sun) and yellow fences (a family for training)
    layout: str = "straight"

    def __post_init__(self):
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, got {self.layout!r}")
        sides = self.layout in JUNCTION_LAYOUTS
        if sides and not (self.walkway_width_m <= 10.0 <= self.length_m - 30):
            raise ValueError(
                f"the {self.layout} layout needs walkway_width_m <= 10 and length_m >= 40"
            )
        if not 20 <= self.length_m <= MAX_LENGTH_M:
            raise ValueError(f"length_m must be in [20, {MAX_LENGTH_M:g}] m, got {self.length_m}")
        if not 6.0 <= self.walkway_width_m <= 30.0:
            raise ValueError(f"walkway_width_m must be in [6, 30], got {self.walkway_width_m}")
        densities = {
            "crowd_per_100m2": self.crowd_per_100m2,
            "planters_per_100m": self.planters_per_100m,
            "overhangs_per_100m": self.overhangs_per_100m,
            "lane_walkers_per_100m": self.lane_walkers_per_100m,
        }
        bad = {k: v for k, v in densities.items() if not 0 <= v <= MAX_PER_100}
        if bad:
            raise ValueError(
                f"{' and '.join(bad)} must be in [0, {MAX_PER_100:g}], got "
                f"{', '.join(f'{v:g}' for v in bad.values())}"
            )
        people = round(self.crowd_per_100m2 * self.length_m * self.walkway_width_m / 100.0)
        people += round(self.lane_walkers_per_100m * self.length_m / 100.0)
        if people > MAX_PEOPLE:
            raise ValueError(
                f"the street would hold {people} people (crowd_per_100m2 over the walkway "
                f"plus lane_walkers_per_100m along it), more than {MAX_PEOPLE}; lower the "
                "crowd, the lane walkers or length_m"
            )
        if not 0.0 <= self.give_way_m <= 2.0:
            raise ValueError(f"give_way_m must be in [0, 2], got {self.give_way_m}")
        if not 0.0 <= self.timed_crossers <= 1.0:
            raise ValueError(f"timed_crossers must be in [0, 1], got {self.timed_crossers}")
        if self.zebra_width_m >= self.walkway_width_m - 1.0:
            raise ValueError("zebra_width_m must leave room for kerbs on the walkway")
        if self.block_m < self.road_width_m + 4.0:
            raise ValueError("block_m must exceed road_width_m by at least 4 m")
        if self.tile_m <= 0.05 or self.road_width_m < 3.0:
            raise ValueError("tile_m must exceed 0.05 m and road_width_m 3 m")

    def to_json(self) -> dict:
        """The options as written to scene.json; the default layout is left out, so that
        straight streets keep the bytes they had before there were layouts."""
        out = asdict(self)
        if self.layout == "straight":
            del out["layout"]
        return out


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
    # (times (K,), offsets (K, 2)): side-steps for the walker (``synthetic.give_way``),
    # added to the path's position by linear interpolation; None: the path as it is
    dodge: tuple[np.ndarray, np.ndarray] | None = None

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
        if self.dodge is not None:
            dt, dxy = self.dodge
            xy = xy + np.stack(
                [np.interp(t, dt, dxy[:, k], left=0.0, right=0.0) for k in range(2)], axis=-1
            )
        return xy, heading, np.abs(d) * self.speed

    def to_json(self) -> dict:
        out = {
            k: v for k, v in asdict(self).items() if not isinstance(v, np.ndarray) and k != "dodge"
        }
        if self.dodge is not None:
            out.update(dodge_t=self.dodge[0].tolist(), dodge_xy=self.dodge[1].tolist())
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
    # The walkways of a junctions layout (None: the one straight walkway |y| < half_width),
    # one row each: ox, oy, ux, uy, a0, a1, hw: the strip o + a u + e n for a in [a0, a1],
    # |e| <= hw, n = (-uy, ux); row 0 is the main walkway along +X
    streets: np.ndarray | None = None
    route_seed: int = 0  # which side streets the walker turns into (junctions layout)

    @property
    def half_width(self) -> float:
        return self.options.walkway_width_m / 2.0

    def street_rects(self) -> np.ndarray:
        """(S, 4: x0, y0, x1, y1) the walkways of a junctions layout as XY rectangles."""
        out = []
        for ox, oy, ux, uy, a0, a1, hw in self.streets:
            ends = np.array([[ox + ux * a0, oy + uy * a0], [ox + ux * a1, oy + uy * a1]])
            side = np.abs(np.array([-uy, ux])) * hw
            out.append(np.concatenate([ends.min(0) - side, ends.max(0) + side]))
        return np.array(out).reshape(-1, 4)

    def walkable(self, xy: np.ndarray, margin: float) -> np.ndarray:
        """(N,) whether points ``xy`` (N, 2) lie on a walkway at least ``margin`` from its
        building fronts (the straight walkway's ends count as open)."""
        if self.streets is None:
            return np.abs(xy[:, 1]) < self.half_width - margin
        ok = np.zeros(len(xy), dtype=bool)
        for ox, oy, ux, uy, a0, a1, hw in self.streets:
            rel = xy - np.array([ox, oy])
            a, e = rel @ np.array([ux, uy]), rel @ np.array([-uy, ux])
            ok |= (a >= a0) & (a <= a1) & (np.abs(e) < hw - margin)
        return ok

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
        if self.streets is not None:  # those that overlap a walkway
            near = np.zeros(len(rects), dtype=bool)
            for x0, y0, x1, y1 in self.street_rects():
                near_k = (rects[:, 0] < x1 - 1e-6) & (rects[:, 2] > x0 + 1e-6)
                near_k &= (rects[:, 1] < y1 - 1e-6) & (rects[:, 3] > y0 + 1e-6)
                near |= near_k
            return rects[near]
        return rects[(rects[:, 1] < hw) & (rects[:, 3] > -hw)]

    def to_json(self) -> dict:
        b, c = self.boxes, self.cylinders
        return {
            "frame": "MPS world: metres, Z up, ground z = 0",
            "options": self.options.to_json(),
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
        } | ({} if self.streets is None else {"streets": np.round(self.streets, 6).tolist()})
