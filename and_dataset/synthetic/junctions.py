"""The street families with side streets (``SceneOptions.layout``): the main walkway
along +X meets dead-end side streets (T-junctions and crossroads) that the walker turns
into. Fences close the main walkway just past one or two junctions (``closures``): there,
and only there, the walker turns into the side street, and it comes out away from the
fence, so every turn has a cause in view before it begins.

``junctions``, for testing on streets unlike the training ones: cooler, narrower building
fronts under another sun, grey setts, red site hoardings, and trees, bins, kiosks,
bollards and round planters where the straight family has pillars, benches and square
planters. ``corners``, for training: the same kind of walkways and turns with the
straight family's look (its fronts, paving, furniture and sun) and yellow fences, so a
model can learn that a street closed ahead means a turn without seeing the test family.

Each walkway is a strip ``o + a u + e n`` (``Scene.streets``); its furniture is placed in
the strip's own frame (a along it, e across it) and turned into the world by multiples of
90 degrees, so boxes stay axis-aligned.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from and_dataset.synthetic import street as straight
from and_dataset.synthetic.scene import BENCH, FACADE, PILLAR, PLANTER, Scene, SceneOptions
from and_dataset.synthetic.street import _Builder, _overhangs, _unit, in_roads

MAIN_ROW_DEPTH_M = 12.0  # building depth along the main walkway, as the straight family
SIDE_ROW_DEPTH_M = 5.0  # building depth along the side streets
END_GAP_M = 6.0  # walkway beyond the walker's lanes before an end wall
FENCE_GAP_M = 0.6  # a closing fence stands this far past the side street's mouth
FENCE_HEIGHT_M = 2.0  # a site hoarding: the walkway beyond is out of sight


def layout(opts: SceneOptions, rng: np.random.Generator) -> np.ndarray:
    """The walkways (rows as ``Scene.streets``): the main one, then the side streets at
    junctions 16-26 m apart, each on one side or (three times in ten) on both."""
    hw, length = opts.walkway_width_m / 2, opts.length_m
    rows = [(0.0, 0.0, 1.0, 0.0, -END_GAP_M, length + END_GAP_M, hw)]
    c = 10.0 + hw + float(rng.uniform(0.0, 6.0))
    while c <= length - 10.0 - hw:
        pick = rng.random()
        sides = (-1.0,) if pick < 0.35 else (1.0,) if pick < 0.7 else (-1.0, 1.0)
        for side in sides:
            side_len = float(rng.uniform(20.0, 32.0))
            rows.append((c, side * hw, 0.0, side, 0.0, side_len, hw))
        c += float(rng.uniform(2 * hw + 10.0, 2 * hw + 16.0))
    return np.array(rows, dtype=np.float64)


def _facade_colour(rng: np.random.Generator) -> np.ndarray:
    """Cool stone, render and slate (blue >= green >= red), unlike the straight family's
    warm brick and sandstone."""
    if rng.random() < 0.3:
        return np.sort(rng.uniform([0.24, 0.28, 0.32], [0.42, 0.47, 0.52]))
    return np.sort(rng.uniform([0.55, 0.6, 0.66], [0.8, 0.86, 0.92]))


@dataclasses.dataclass(frozen=True)
class _Look:
    """What a family's buildings, furniture, fences and sun look like."""

    colour: object  # rng -> (3,) a building's colour
    width_m: tuple[float, float]  # of a building along its row
    height_m: tuple[float, float]
    furniture: object  # (builder, strip options, mouths, rng): a strip's furniture
    fence: tuple[float, float, float]
    sun: tuple[float, float, float]


def _row(b: _Builder, along: int, a0: float, a1: float, c0: float, c1: float, rng, look):
    """Buildings filling [a0, a1] along world axis ``along``, [c0, c1] across."""
    a = a0
    while a < a1 - 0.5:
        w = min(float(rng.uniform(*look.width_m)), a1 - a)
        if a1 - (a + w) < 2.5:
            w = a1 - a
        lo, hi = [0.0, 0.0, 0.0], [0.0, 0.0, float(rng.uniform(*look.height_m))]
        lo[along], hi[along] = a, a + w
        lo[1 - along], hi[1 - along] = c0, c1
        b.box("building", tuple(lo), tuple(hi), FACADE, look.colour(rng), rng.integers(1 << 30))
        a += w


def _facades(b: _Builder, streets: np.ndarray, rng: np.random.Generator, look: _Look):
    """Building rows along the main walkway, broken at the side streets; rows along each
    side street beyond the corner buildings; end walls across every walkway."""
    _, _, _, _, m0, m1, hw = streets[0]
    for side in (-1.0, 1.0):
        mouths = sorted(r[0] for r in streets[1:] if r[3] == side)
        edges = np.array([m0, *[v for c in mouths for v in (c - hw, c + hw)], m1]).reshape(-1, 2)
        near, far = sorted((side * hw, side * (hw + MAIN_ROW_DEPTH_M)))
        for a0, a1 in edges:
            _row(b, 0, a0, a1, near, far, rng, look)
    for x0, x1 in ((m0 - 6.0, m0), (m1, m1 + 6.0)):
        lo, hi = (x0, -hw - MAIN_ROW_DEPTH_M, 0.0), (x1, hw + MAIN_ROW_DEPTH_M, 16.0)
        b.box("building", lo, hi, FACADE, look.colour(rng), rng.integers(1 << 30))
    for c, oy, _, side, _, a1, shw in streets[1:]:
        y_near, y_end = oy + side * MAIN_ROW_DEPTH_M, oy + side * a1
        for x0, x1 in (
            (c - shw - SIDE_ROW_DEPTH_M, c - shw),
            (c + shw, c + shw + SIDE_ROW_DEPTH_M),
        ):
            _row(b, 1, min(y_near, y_end), max(y_near, y_end), x0, x1, rng, look)
        y0, y1 = sorted((y_end, y_end + side * 6.0))
        lo, hi = (c - shw - SIDE_ROW_DEPTH_M, y0, 0.0), (c + shw + SIDE_ROW_DEPTH_M, y1, 14.0)
        b.box("building", lo, hi, FACADE, look.colour(rng), rng.integers(1 << 30))


def _furniture(b: _Builder, opts: SceneOptions, roads: np.ndarray, rng: np.random.Generator):
    """In a strip's own frame (x along it, y across): trees on one side, bins and kiosks on
    the other, and in the lanes bollard pairs or round planters (``planters_per_100m``)."""
    hw, length = opts.walkway_width_m / 2, opts.length_m
    side = float(rng.choice([-1.0, 1.0]))
    x = 4.0 + float(rng.uniform(0.0, 3.0))
    while x < length - 2.0:
        if not in_roads(x - 1.2, x + 1.2, roads, 1.5):
            y, top = side * (hw - 0.8), float(rng.uniform(2.4, 2.8))
            bark = rng.uniform([0.3, 0.2, 0.12], [0.45, 0.32, 0.2])
            b.cylinder("tree", (x, y), float(rng.uniform(0.14, 0.2)), 0.0, top, PILLAR, bark, 0)
            s = float(rng.uniform(0.9, 1.2))
            leaves = rng.uniform([0.2, 0.35, 0.15], [0.35, 0.55, 0.25])
            lo, hi = (x - s, y - s, top), (x + s, y + s, top + float(rng.uniform(1.2, 1.8)))
            b.box("canopy", lo, hi, PLANTER, leaves, rng.integers(1 << 30))
        x += float(rng.uniform(8.0, 12.0))
    x = 6.0 + float(rng.uniform(0.0, 4.0))
    while x < length - 2.0:
        if not in_roads(x - 0.8, x + 0.8, roads, 1.5):
            y = -side * (hw - 0.55)
            if rng.random() < 0.25:
                tone = rng.uniform([0.5, 0.2, 0.15], [0.75, 0.35, 0.25])
                lo, hi = (x - 0.6, y - 0.45, 0.0), (x + 0.6, y + 0.45, 2.4)
                b.box("kiosk", lo, hi, BENCH, tone, rng.integers(1 << 30))
            else:
                tone = rng.uniform([0.1, 0.2, 0.12], [0.25, 0.35, 0.25])
                r = float(rng.uniform(0.25, 0.32))
                b.cylinder("bin", (x, y), r, 0.0, float(rng.uniform(0.9, 1.1)), PILLAR, tone, 0)
        x += float(rng.uniform(10.0, 16.0))
    n = int(round(opts.planters_per_100m * length / 100.0))
    placed: list[float] = []
    for _ in range(20 * n):
        if len(placed) >= n or length < 17.0:
            break
        xp = float(rng.uniform(8.0, length - 8.0))
        yp = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 1.6))
        if in_roads(xp - 0.7, xp + 0.7, roads, 6.0) or any(abs(xp - q) < 7.0 for q in placed):
            continue
        placed.append(xp)
        if rng.random() < 0.5:
            steel = rng.uniform([0.3, 0.3, 0.32], [0.55, 0.55, 0.6])
            for dx in (-0.6, 0.6):
                b.cylinder("bollard", (xp + dx, yp), 0.11, 0.0, 0.95, PILLAR, steel, 0)
        else:
            pot = rng.uniform([0.45, 0.42, 0.4], [0.7, 0.65, 0.6])
            r, h = float(rng.uniform(0.45, 0.6)), float(rng.uniform(0.6, 0.9))
            b.cylinder("planter", (xp, yp), r, 0.0, h, PLANTER, pot, rng.integers(1 << 30))


LOOKS = {
    "junctions": _Look(
        colour=_facade_colour,
        width_m=(4.0, 9.0),
        height_m=(9.0, 22.0),
        furniture=_furniture,
        fence=(0.85, 0.2, 0.12),  # site-hoarding red, unlike anything else on the street
        sun=(-0.5, 0.35, 0.7),
    ),
    "corners": _Look(  # the straight family's (street.build_static_scene)
        colour=straight.warm_colour,
        width_m=straight.BUILDING_WIDTH_M,
        height_m=straight.BUILDING_HEIGHT_M,
        furniture=straight._street_furniture,
        fence=(0.92, 0.78, 0.1),  # barrier yellow, unlike anything on either family
        sun=straight.SUN,
    ),
}


def _fences(b: _Builder, streets: np.ndarray, rng: np.random.Generator, colour):
    """Fences across the main walkway just past two junctions, next but one at most (one
    fence where there is one junction): past the nearer one on its -X side, past the
    farther one on its +X side, so the walker keeps between them (``closures``)."""
    hw = streets[0, 6]
    centres = sorted(set(streets[1:, 0]))
    if not centres:
        return
    if len(centres) == 1:
        picks = [(centres[0], float(rng.choice([-1.0, 1.0])))]
    else:
        i = int(rng.integers(0, len(centres) - 1))
        j = int(rng.integers(i + 1, min(i + 3, len(centres))))  # at most one between
        picks = [(centres[i], -1.0), (centres[j], 1.0)]
    for c, d in picks:
        x = c + d * (hw + FENCE_GAP_M)
        lo, hi = (x - 0.08, -hw, 0.0), (x + 0.08, hw, FENCE_HEIGHT_M)
        b.box("fence", lo, hi, BENCH, np.array(colour), 0)


def fence_xs(scene: Scene) -> list[float]:
    """X of every fence across the main walkway (none on a straight street)."""
    b = scene.boxes
    return [
        float(b.lo[i, 0] + b.hi[i, 0]) / 2 for i, k in enumerate(scene.box_kinds) if k == "fence"
    ]


def closures(scene: Scene) -> dict[float, float]:
    """The junctions whose main walkway is fenced off past them: {heading along X (+1 or
    -1): the junction's X}, for each side that has one."""
    hw, centres = scene.streets[0, 6], set(scene.streets[1:, 0])
    out = {}
    for x in fence_xs(scene):
        c = min(centres, key=lambda v: abs(abs(x - v) - hw - FENCE_GAP_M))
        out[float(np.sign(x - c))] = float(c)
    return out


def _into_world(dst: _Builder, src: _Builder, street: np.ndarray):
    """``src``'s primitives (strip frame: x along, y across) placed on ``street``."""
    ox, oy, ux, uy = street[:4]

    def world(a, e):
        return ox + a * ux - e * uy, oy + a * uy + e * ux

    for kind, lo, hi, material, color, seed in src.box_rows:
        corners = np.array([world(lo[0], lo[1]), world(hi[0], hi[1])])
        lo_w, hi_w = corners.min(0), corners.max(0)
        dst.box(kind, (*lo_w, lo[2]), (*hi_w, hi[2]), material, color, seed)
    for kind, xy, radius, z0, z1, material, color, seed in src.cyl_rows:
        dst.cylinder(kind, world(*xy), radius, z0, z1, material, color, seed)


def strip_options(opts: SceneOptions, streets: np.ndarray, k: int) -> SceneOptions:
    """The scene options of walkway ``k`` seen as a straight street of its own length (the
    main walkway: the street's length, its end walls beyond it as in the straight family)."""
    length = opts.length_m if k == 0 else float(streets[k, 5])
    return dataclasses.replace(opts, layout="straight", length_m=length)


def strip_mouths(streets: np.ndarray, k: int) -> np.ndarray:
    """(R, 2) ranges along walkway ``k`` where other walkways open into it (kept free of
    furniture, like the straight family's roads)."""
    if k > 0:
        return np.array([[-20.0, 0.0]])
    hw = streets[0, 6]
    return np.array([[c - hw, c + hw] for c in sorted(set(streets[1:, 0]))]).reshape(-1, 2)


def build_junction_scene(opts: SceneOptions, rng: np.random.Generator) -> Scene:
    """The static scene of a layout with side streets, without people."""
    look = LOOKS[opts.layout]
    streets = layout(opts, rng)
    b = _Builder()
    _facades(b, streets, rng, look)
    for k, street in enumerate(streets):
        local, roads = _Builder(), strip_mouths(streets, k)
        look.furniture(local, strip_options(opts, streets, k), roads, rng)
        if opts.overhangs_per_100m > 0:
            _overhangs(local, strip_options(opts, streets, k), roads, rng)
        _into_world(b, local, street)
    _fences(b, streets, rng, look.fence)
    boxes, box_kinds = b.boxes()
    cylinders, cylinder_kinds = b.cylinders()
    return Scene(
        options=opts,
        boxes=boxes,
        box_kinds=box_kinds,
        cylinders=cylinders,
        cylinder_kinds=cylinder_kinds,
        roads=np.zeros((0, 2)),
        people=(),
        sun_dir=_unit(np.array(look.sun)),
        streets=streets,
        route_seed=int(rng.integers(1 << 30)),
    )
