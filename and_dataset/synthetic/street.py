"""The static street: building fronts, kerbs, pillars, benches, planters and overhangs,
placed from the scene options and the seed's generator."""

from __future__ import annotations

import numpy as np

from and_dataset.synthetic.scene import (
    BENCH,
    FACADE,
    KERB,
    PILLAR,
    PLANTER,
    Boxes,
    Cylinders,
    Scene,
    SceneOptions,
)

# --- layout ----------------------------------------------------------------------------


def road_ranges(opts: SceneOptions) -> np.ndarray:
    """X ranges of the cross streets, leaving at least 8 m of walkway at both ends."""
    xs = []
    x = opts.block_m
    while x + opts.road_width_m <= opts.length_m - 8.0:
        xs.append((x, x + opts.road_width_m))
        x += opts.block_m
    return np.asarray(xs, dtype=np.float64).reshape(-1, 2)


def in_roads(x0: float, x1: float, roads: np.ndarray, margin: float) -> bool:
    """Whether [x0, x1] comes within ``margin`` of a cross street (``roads`` (R, 2) x ranges)."""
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


BUILDING_WIDTH_M = (6.0, 14.0)  # the straight family's fronts, along the street
BUILDING_HEIGHT_M = (7.0, 18.0)
SUN = (0.4, -0.55, 0.75)  # towards the sun, before normalising


def warm_colour(rng: np.random.Generator) -> np.ndarray:
    """A straight-family front's colour: brick and sandstone."""
    return rng.uniform([0.45, 0.3, 0.25], [0.85, 0.75, 0.65])


def _facades(b: _Builder, opts: SceneOptions, roads: np.ndarray, rng: np.random.Generator):
    """Building fronts on both sides, between cross streets, plus end walls across the walkway."""
    hw = opts.walkway_width_m / 2
    edges = np.concatenate([[-6.0], roads.ravel(), [opts.length_m + 6.0]]).reshape(-1, 2)
    for side in (-1.0, 1.0):
        for x0, x1 in edges:
            x = x0
            while x < x1 - 0.5:
                w = min(float(rng.uniform(*BUILDING_WIDTH_M)), x1 - x)
                if x1 - (x + w) < 3.0:
                    w = x1 - x
                height = float(rng.uniform(*BUILDING_HEIGHT_M))
                depth = 12.0
                y0, y1 = (hw, hw + depth) if side > 0 else (-hw - depth, -hw)
                color = warm_colour(rng)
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
        color = warm_colour(rng)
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
            if in_roads(xp - 1.0, xp + 1.0, roads, 1.0):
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
            if rng.random() < 0.5 and not in_roads(xp + 1.0, xp + 4.0, roads, 1.5):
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
        if in_roads(xp - 0.6, xp + 0.6, roads, 6.0):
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
        if in_roads(x0, x0 + length, roads, 1.0) or any(abs(x0 - q) < 3.0 for q in placed):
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
        sun_dir=_unit(np.array(SUN)),
    )


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)
