"""A* on hand-built point clouds with known answers: the body's width, the grid's cell, the
band from the feet to above the eyes, and the noise the walker's body and sight went
through."""

from __future__ import annotations

import numpy as np
import pytest

from and_dataset.geometry.camera import Pinhole
from and_dataset.lookout.evaluate import astar
from and_dataset.lookout.evaluate.free_space import View, seen_through

EYE = 1.7  # the walker's eyes above its feet; canonical Y = 0 at the eyes


def ground(x=(-4.0, 4.0), z=(-1.0, 6.0), step=0.2) -> np.ndarray:
    """Ground points (canonical Y = -EYE) on a grid."""
    xs, zs = np.meshgrid(np.arange(x[0], x[1] + 1e-9, step), np.arange(z[0], z[1] + 1e-9, step))
    return np.stack([xs.ravel(), np.full(xs.size, -EYE), zs.ravel()], 1)


def wall(x0, x1, z=2.0, y=(-1.5, 0.1), spacing=0.05) -> np.ndarray:
    """A wall across the walk: X in [x0, x1] at depth z, heights y (canonical)."""
    xs, ys = np.meshgrid(np.arange(x0, x1 + 1e-9, spacing), np.arange(y[0], y[1] + 1e-9, 0.1))
    return np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], 1)


def gap(width: float, centre: float = 0.0, reach: float = 2.0) -> np.ndarray:
    """Two walls from ``reach`` m either side of a gap of ``width`` m at X = ``centre``."""
    half = width / 2
    return np.concatenate(
        [wall(centre - reach, centre - half), wall(centre + half, centre + reach), ground()]
    )


def through_gap(res: astar.PathResult, centre: float = 0.0) -> bool:
    """Whether the path crosses the wall's depth (Z = 2) within 0.3 m of the gap's centre."""
    z = res.xz[:, 1]
    k = np.flatnonzero((z[:-1] < 2.0) & (z[1:] >= 2.0))[0]
    a, b = res.xz[k], res.xz[k + 1]
    x = a[0] + (2.0 - a[1]) / (b[1] - a[1]) * (b[0] - a[0])
    return abs(x - centre) < 0.3


@pytest.mark.parametrize("cell", [0.10, 0.25])
def test_a_half_metre_body_passes_a_60_cm_gap_and_not_a_40_cm_one(cell):
    cfg = astar.AStarConfig(cell_m=cell)
    wide = astar.plan(gap(0.6), [0, 0], [0, 4], cfg)
    assert wide.reachable and wide.clearance_m == 0.25 and through_gap(wide)
    assert wide.length_m == pytest.approx(4.0)
    narrow = astar.plan(gap(0.4), [0, 0], [0, 4], cfg)
    # Round the 2 m walls instead, the body's radius beyond their ends.
    assert narrow.reachable and narrow.clearance_m == 0.25 and not through_gap(narrow)
    assert narrow.length_m >= 2 * np.hypot(2.25, 2.0) - 1e-9
    # Walls beyond the grid: the 40 cm gap is the only way, taken with a shrunk clearance
    # (and reported so); without shrinking the goal is unreachable.
    long = gap(0.4, reach=10.0)
    shrunk = astar.plan(long, [0, 0], [0, 4], cfg)
    assert shrunk.reachable and shrunk.clearance_m == 0.125 and through_gap(shrunk)
    fixed = astar.AStarConfig(cell_m=cell, shrink=())
    assert not astar.plan(long, [0, 0], [0, 4], fixed).reachable
    assert astar.plan(gap(0.6, reach=10.0), [0, 0], [0, 4], fixed).reachable


def test_the_grid_has_the_models_resolution():
    # A 60 cm gap centred between two 25 cm cell centres: a 10 cm grid has a centre 27.5 and
    # 32.5 cm from its sides (the body fits); on the 25 cm grid the nearest centres are
    # 17.5 cm from a side, so the path goes round.
    fine = astar.plan(gap(0.6, 0.125), [0, 0], [0, 4], astar.AStarConfig(cell_m=0.10))
    assert through_gap(fine, 0.125)
    coarse = astar.plan(gap(0.6, 0.125), [0, 0], [0, 4], astar.AStarConfig(cell_m=0.25))
    assert coarse.reachable and not through_gap(coarse, 0.125)
    # Every vertex but the exact end points is a cell centre of the 25 cm lattice (the grid
    # starts margin_m = 3 m before the start, a whole number of cells).
    inner = coarse.xz[1:-1] / 0.25
    assert len(inner) and np.allclose(inner, np.round(inner), atol=1e-9)
    # Unsmoothed, its steps are the 8 neighbours' (a cell or a diagonal).
    raw = astar.plan(gap(0.6, 0.125), [0, 0], [0, 4], astar.AStarConfig(cell_m=0.25, smooth=False))
    steps = np.linalg.norm(np.diff(raw.xz[1:-1], axis=0), axis=1)
    assert len(steps) > 10
    assert np.allclose(np.sort(np.unique(steps.round(9))), [0.25, 0.25 * np.sqrt(2)])
    assert coarse.length_m < raw.length_m


def bar(height_above_feet: float) -> np.ndarray:
    """A bar across the whole walk (X from -10 to 10 m) at depth 2 m and one height."""
    y = height_above_feet - EYE
    return np.concatenate([wall(-10.0, 10.0, y=(y, y)), ground()])


def test_the_band_runs_from_the_feet_to_above_the_eyes():
    fixed = astar.AStarConfig(shrink=())
    for height, blocks in [(1.9, True), (2.3, False), (0.12, False), (0.45, True)]:
        res = astar.plan(bar(height), [0, 0], [0, 4], fixed)
        # The feet are measured from the ground under the walker (1.7 m below the eyes).
        assert res.feet_measured and res.feet_y == pytest.approx(-EYE)
        assert res.reachable is not blocks, f"a bar at {height} m"
    # With the default shrinking, the upward clearance shrinks too, down to the top of the
    # head (12 cm above the eyes): a bar 20 cm above the eyes is passed under at half the
    # clearance (the band's top then 18.5 cm above the eyes; counted), one 10 cm above them
    # never.
    under = astar.plan(bar(1.9), [0, 0], [0, 4], astar.AStarConfig())
    assert under.reachable and under.clearance_m == 0.125 and under.length_m == pytest.approx(4)
    assert not astar.plan(bar(1.8), [0, 0], [0, 4], astar.AStarConfig()).reachable
    # Without ground under the walker the feet are the default eye height below (counted).
    only_bar = wall(-10.0, 10.0, y=(0.2, 0.2))
    res = astar.plan(only_bar, [0, 0], [0, 4], fixed)
    assert not res.feet_measured and res.feet_y == -1.6 and not res.reachable


def test_noise_where_the_walker_stood_or_will_stand_blocks_nothing():
    rng = np.random.default_rng(0)
    past = np.stack([np.zeros(8), np.linspace(-2.1, 0.0, 8)], 1)  # walked up to the start
    goal = np.array([0.0, 4.0])
    # Points inside the body (0.2 m of the walked line and of the goal), at body heights.
    along = np.concatenate([past, goal[None]])[rng.integers(0, 9, 40)]
    off = rng.uniform(-0.14, 0.14, (40, 2))
    noise = np.stack([along[:, 0] + off[:, 0], rng.uniform(-1.4, 0.2, 40), along[:, 1] + off[:, 1]])
    # A ring of wall round the walked line and the goal, open only along them.
    pts = np.concatenate([noise.T, ground(), gap(0.6, reach=10.0)])
    cfg = astar.AStarConfig(shrink=())
    res = astar.plan(pts, past[-1], goal, cfg, past)
    assert res.reachable and res.carved == 40 and through_gap(res)
    # Without carving they block the start's and the goal's cells' neighbours.
    uncarved = astar.plan(pts, past[-1], goal, astar.AStarConfig(shrink=(), carve=False), past)
    assert not uncarved.reachable


def test_points_the_past_frames_saw_through_are_noise():
    # A camera at the eyes looking along +Z (canonical: X left, Y up; camera: X right, Y
    # down) that saw a wall 6 m ahead everywhere in its image.
    pin = Pinhole(64, 64, 16.0, 16.0, 31.5, 31.5)  # 126 degrees across
    pose = np.diag([-1.0, -1.0, 1.0, 1.0])
    view = View(pin, pose, np.full((64, 64), 6.0, np.float32))
    pts = np.array([[0.0, -0.5, 3.0], [0.1, 0.0, 5.95], [0.0, 0.0, 7.0], [0.0, 0.0, -1.0]])
    # In front of the wall: seen through; on it, behind it or behind the camera: kept.
    assert seen_through(pts, [view]).tolist() == [True, False, False, False]
    # A second view that sees the first point on a surface keeps it.
    near = View(pin, pose, np.full((64, 64), 3.0, np.float32))
    assert seen_through(pts, [view, near]).tolist() == [False, False, False, False]
    # A floater cluster on the walk ahead, seen through: the path goes straight on.
    floaters = np.array([[x, -0.5, 2.0] for x in np.arange(-3.0, 3.01, 0.05)])
    cloud = np.concatenate([floaters, ground()])
    cfg = astar.AStarConfig(shrink=())
    assert not astar.plan(cloud, [0, 0], [0, 4], cfg).reachable
    res = astar.plan(cloud, [0, 0], [0, 4], cfg, views=[view])
    assert res.reachable and res.seen_through == len(floaters)
    assert res.length_m == pytest.approx(4.0)
    # They still cost more to cross (straight through: 4 m + 4 x the 0.5 m across their
    # clearance): with a way round them (2 x 2.14 m, on the grid's steps), the path takes it.
    short = np.array([[x, -0.5, 2.0] for x in np.arange(-0.5, 0.51, 0.05)])
    res = astar.plan(np.concatenate([short, ground()]), [0, 0], [0, 4], cfg, views=[view])
    assert res.reachable and not through_gap(res)
    assert 2 * np.hypot(0.75, 2.0) <= res.length_m < 4.0 + 4.0 * 0.5


def side_wall(x: float, z=(1.0, 3.0), y=(-1.5, 0.1), spacing=0.05) -> np.ndarray:
    """A wall along the walk: X = ``x``, Z in ``z``, heights ``y`` (canonical)."""
    zs, ys = np.meshgrid(np.arange(z[0], z[1] + 1e-9, spacing), np.arange(y[0], y[1] + 1e-9, 0.1))
    return np.stack([np.full(zs.size, x), ys.ravel(), zs.ravel()], 1)


def nearest_along(path_xz: np.ndarray, pts: np.ndarray, step: float = 0.01) -> float:
    """The smallest horizontal distance from the path (sampled every ``step`` m) to a point."""
    seg = np.diff(path_xz, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / step).astype(int))
    parts = zip(path_xz[:-1], seg, n, strict=True)
    xz = np.concatenate([a + np.linspace(0, 1, k + 1)[:, None] * d for a, d, k in parts])
    return float(np.min(np.linalg.norm(xz[:, None] - pts[None, :, [0, 2]], axis=2)))


def test_the_comfort_zone_keeps_the_metrics_largest_radius_where_a_detour_allows():
    # A wall along the walk 0.30 m to its left: beyond the body's 0.25 m, inside 0.35 m.
    wall_pts = side_wall(0.30)
    pts = np.concatenate([wall_pts, ground()])
    plain = astar.plan(pts, [0, 0], [0, 4], astar.AStarConfig())
    assert plain.length_m == pytest.approx(4.0)
    assert nearest_along(plain.xz, wall_pts) == pytest.approx(0.30, abs=1e-6)
    kept = astar.plan(pts, [0, 0], [0, 4], astar.AStarConfig(comfort_weight=2.0))
    assert kept.reachable and kept.clearance_m == 0.25
    assert nearest_along(kept.xz, wall_pts) >= 0.35
    assert kept.length_m < 4.2  # a sidestep of one cell, not a way round the wall
    # An awning 0.30 m above the eyes over the walk is no obstacle to the body (the band's
    # top: 0.25 m), but the head would pass within 0.35 m of it: the comfort zone goes round.
    xs, zs = np.meshgrid(np.arange(-0.5, 0.51, 0.05), np.arange(1.5, 2.51, 0.05))
    awning = np.stack([xs.ravel(), np.full(xs.size, 0.30), zs.ravel()], 1)
    pts = np.concatenate([awning, ground()])
    assert astar.plan(pts, [0, 0], [0, 4], astar.AStarConfig()).length_m == pytest.approx(4.0)
    under = astar.plan(pts, [0, 0], [0, 4], astar.AStarConfig(comfort_weight=2.0))
    assert nearest_along(under.xz, awning) >= 0.35 and under.length_m < 5.0


def test_a_corridor_narrower_than_the_comfort_zone_is_walked_straight():
    # An oblique corridor, its walls 0.32 m either side of the line from the start to the
    # goal: no way keeps 0.35 m, and the one that does not is that straight line (cut
    # through the close cells, which the cell path's staircase crosses too), not the
    # staircase, which passes nearer the walls.
    along = np.array([1.5, 4.0]) / np.hypot(1.5, 4.0)
    across = np.array([-along[1], along[0]])
    s = np.arange(-6.0, 12.0, 0.05)
    walls = []
    for side in (-1, 1):
        line = s[:, None] * along + side * 0.32 * across
        for y in np.arange(-1.5, 0.11, 0.1):
            walls.append(np.stack([line[:, 0], np.full(len(s), y), line[:, 1]], 1))
    walls = np.concatenate(walls)
    cfg = astar.AStarConfig(comfort_weight=2.0)
    res = astar.plan(np.concatenate([walls, ground()]), [0, 0], [1.5, 4.0], cfg)
    assert res.reachable and res.clearance_m == 0.25
    assert res.length_m == pytest.approx(np.hypot(1.5, 4.0))
    assert nearest_along(res.xz, walls) == pytest.approx(0.32, abs=1e-3)
