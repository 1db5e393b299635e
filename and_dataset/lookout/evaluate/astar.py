"""A* on a 2D occupancy grid of the point cloud, for the ``astar_lin_ext`` baseline.

The grid lies on the canonical ground plane (X left, Z forward) at the model's XZ voxel
size. The walker's body is a vertical cylinder of radius ``clearance_m`` from its feet to
``head_m`` above its eyes (the canonical origin): a cell is blocked when a point in that
height band lies in it or within ``clearance_m`` of its centre. The feet are the ground
under the walker's own past positions (the median height of the points there, ``feet_of``).
Points the walker's body went through (its past positions; the goal, where it will stand)
and points its past frames saw through (``free_space``) are noise of the reconstruction:
they block nothing, but a cell near one costs ``noise_weight`` times more to cross, so the
path keeps off them where it can. A cell nearer than ``comfort_m`` (the metric's largest
radius, 0.35 m) to any point up to that height above the eyes costs ``comfort_weight``
times more as well: the path keeps the metric's distance where a short detour allows it.
When no path exists (or only one longer than the walker can walk in the horizon), the
clearance shrinks (``shrink``), sideways and upwards (down to the top of the head), before
the goal is called unreachable. The search is 8-connected (no
corner cutting) with the octile heuristic.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, fields

import numpy as np
from scipy.spatial import cKDTree

from and_dataset.core.errors import AndError
from and_dataset.lookout.evaluate.free_space import View, seen_through
from and_dataset.lookout.model.config import ModelConfig

SQRT2 = float(np.sqrt(2.0))
# The model's default voxel (Z, Y, X) size; X = Z there.
MODEL_VOXEL_X_M = float(next(f.default for f in fields(ModelConfig) if f.name == "voxel_m")[2])
# Where the ground under the walker is looked for: eye heights of 1.0 to 2.2 m.
GROUND_SEARCH_M = (-2.2, -1.0)
GROUND_MIN_POINTS = 3
# The smallest grid cell, m: a finer grid around a 3 m margin would not fit in memory.
MIN_CELL_M = 0.01


@dataclass(frozen=True)
class AStarConfig:
    """The A* baseline's options; cell size = the model's XZ voxel size."""

    cell_m: float = MODEL_VOXEL_X_M  # grid cell: the model's voxel X / Z size
    clearance_m: float = 0.25  # body radius: cells closer than this to a point are blocked
    head_m: float = 0.25  # the band's top above the eyes (the body clearance, upwards)
    head_top_m: float = 0.12  # the top of the head above the eyes: the band's top at no clearance
    step_m: float = 0.2  # the band's bottom above the feet: kerbs and steps are walked over
    # Eye height above the feet, m; None: from the ground points under the past positions
    eye_height_m: float | None = None
    default_eye_height_m: float = 1.6  # an adult's standing eye height, when no ground point
    # lies under the past positions (counted: ``PathResult.feet_measured`` False)
    shrink: tuple[float, ...] = (0.5, 0.0)  # clearances (x clearance_m) tried when blocked
    carve: bool = True  # the points inside the walker's body at the past and the goal: noise
    see_through: bool = True  # the points the past frames' depth maps see through: noise
    noise_weight: float = 4.0  # extra cost per metre within the clearance of a noise point
    comfort_m: float = 0.35  # cells nearer a point (up to this above the eyes) cost more
    comfort_weight: float = 0.0  # their extra cost per metre (0: no comfort zone)
    smooth: bool = True  # straighten the cell path where the straight line stays on free cells
    margin_m: float = 3.0  # grid around the start and goal
    max_speed_mps: float | None = 2.0  # human maximum walking speed; None: no limit

    def __post_init__(self):
        if not self.cell_m >= MIN_CELL_M or self.clearance_m < 0 or self.margin_m < 0:
            raise AndError(f"A* cell must be >= {MIN_CELL_M:g} m, clearance and margin >= 0 m")
        if self.step_m < 0 or not self.default_eye_height_m > self.step_m:
            raise AndError("A* step must be >= 0 m and below the default eye height")
        if self.eye_height_m is not None and not self.eye_height_m > self.step_m:
            raise AndError("A* eye height must be above the step height")
        if any(not 0 <= f < 1 for f in self.shrink) or list(self.shrink) != sorted(
            self.shrink, reverse=True
        ):
            raise AndError("A* shrink factors must decrease, each in [0, 1)")
        if self.max_speed_mps is not None and not self.max_speed_mps > 0:
            raise AndError("A* maximum speed must be > 0 m/s (or None: no limit)")
        if not self.noise_weight >= 0:
            raise AndError("A* noise weight must be >= 0")
        if not self.comfort_weight >= 0 or not self.comfort_m >= 0:
            raise AndError("A* comfort distance and weight must be >= 0")
        if not 0 <= self.head_top_m <= self.head_m:
            raise AndError("A* head top must be in [0, head_m] m above the eyes")

    def band_top_m(self, clearance_m: float) -> float:
        """The band's top above the eyes at a (shrunk) clearance: the upward clearance
        shrinks with the radius, from ``head_m`` down to the top of the head."""
        if self.clearance_m <= 0:
            return self.head_m
        return self.head_top_m + (self.head_m - self.head_top_m) * clearance_m / self.clearance_m

    @property
    def clearances_m(self) -> tuple[float, ...]:
        """The clearances tried in turn: the body radius, then the shrunk ones."""
        out = [self.clearance_m]
        for f in self.shrink:
            if f * self.clearance_m < out[-1]:
                out.append(f * self.clearance_m)
        return tuple(out)


@dataclass(frozen=True)
class Grid:
    occupied: np.ndarray  # (nz, nx) bool, row = Z, column = X: the body's centre cannot be there
    origin_xz: np.ndarray  # (2,) X, Z of cell (0, 0)'s centre
    cell_m: float
    noisy: np.ndarray | None = None  # (nz, nx) bool: near a noise point (costs more)
    close: np.ndarray | None = None  # (nz, nx) bool: inside a point's comfort zone (costs more)

    def cell_of(self, xz: np.ndarray) -> tuple[int, int]:
        """(row, col) of a canonical (X, Z) position."""
        col, row = np.round((np.asarray(xz) - self.origin_xz) / self.cell_m).astype(int)
        return int(row), int(col)

    def centre(self, row: int, col: int) -> np.ndarray:
        return self.origin_xz + self.cell_m * np.array([col, row], dtype=np.float64)

    def inside(self, row: int, col: int) -> bool:
        return 0 <= row < self.occupied.shape[0] and 0 <= col < self.occupied.shape[1]


@dataclass(frozen=True)
class PathResult:
    reachable: bool
    xz: np.ndarray  # (P, 2) path from start to goal (exact end points); empty if unreachable
    length_m: float
    reason: str = ""  # why not reachable
    clearance_m: float = float("nan")  # the clearance the path keeps (shrunk when needed)
    feet_y: float = float("nan")  # canonical height of the feet
    feet_measured: bool = False  # the feet from ground points (False: the default eye height)
    carved: int = 0  # band points inside the walker's body (noise)
    seen_through: int = 0  # other band points the past frames saw through (noise)


def feet_of(xyz_canon: np.ndarray, walked_xz: np.ndarray, cfg: AStarConfig) -> tuple[float, bool]:
    """``(feet height, measured)``: the median height of the points at 1.0-2.2 m below the
    eyes within the body radius of the walked positions (``walked_xz`` (P, 2)), where only
    the ground can be; ``-default_eye_height_m`` (measured False) when too few are there."""
    if cfg.eye_height_m is not None:
        return -cfg.eye_height_m, True
    y = xyz_canon[:, 1]
    low = xyz_canon[(y >= GROUND_SEARCH_M[0]) & (y <= GROUND_SEARCH_M[1])]
    under = low[_near_polyline(low[:, [0, 2]], walked_xz, max(cfg.clearance_m, cfg.cell_m))]
    if len(under) < GROUND_MIN_POINTS:
        return -cfg.default_eye_height_m, False
    return float(np.median(under[:, 1])), True


def _near_polyline(xz: np.ndarray, line_xz: np.ndarray, radius: float) -> np.ndarray:
    """(N,) bool: points (N, 2) closer than ``radius`` to the polyline (P, 2) or its points."""
    near = np.zeros(len(xz), bool)
    line_xz = np.asarray(line_xz, dtype=np.float64).reshape(-1, 2)
    if not len(xz) or not len(line_xz):
        return near
    for a, b in zip(line_xz, np.concatenate([line_xz[1:], line_xz[-1:]]), strict=True):
        ab = b - a
        t = np.clip((xz - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        near |= np.linalg.norm(xz - (a + t[:, None] * ab), axis=1) < radius
    return near


@dataclass(frozen=True)
class Obstacles:
    """The band's points on the ground plane: obstacles (M, 2) and noise (K, 2), with their
    heights (M,) and (K,)."""

    xz: np.ndarray
    noise_xz: np.ndarray
    feet_y: float
    feet_measured: bool
    carved: int
    seen_through: int = 0
    y: np.ndarray | None = None
    noise_y: np.ndarray | None = None

    def below(self, top_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(obstacles, noise) XZ of the points at most ``top_m`` above the eyes."""
        if self.y is None or self.noise_y is None:
            return self.xz, self.noise_xz
        return self.xz[self.y <= top_m], self.noise_xz[self.noise_y <= top_m]


def obstacles(
    xyz_canon: np.ndarray,
    walked_xz: np.ndarray,
    goal_xz: np.ndarray,
    cfg: AStarConfig,
    views: list[View] | None = None,
) -> Obstacles:
    """The points the body would meet, from canonical points (N, 3): those from the step
    height above the feet to ``head_m`` above the eyes (``comfort_m`` with a comfort zone).
    Noise among them: those inside the body (radius ``clearance_m``) along the walked
    positions (P, 2) and at the goal (with ``carve``), and those the past ``views`` saw
    through (with ``see_through``)."""
    xyz_canon = np.asarray(xyz_canon, dtype=np.float64).reshape(-1, 3)
    feet, measured = feet_of(xyz_canon, walked_xz, cfg)
    y = xyz_canon[:, 1]
    top = max(cfg.head_m, cfg.comfort_m if cfg.comfort_weight > 0 else 0.0)
    band = xyz_canon[(y >= feet + cfg.step_m) & (y <= top)]
    xz = band[:, [0, 2]]
    inside = np.zeros(len(band), bool)
    if cfg.carve and cfg.clearance_m > 0:
        inside = _near_polyline(xz, walked_xz, cfg.clearance_m)
        inside |= _near_polyline(xz, goal_xz, cfg.clearance_m)
    seen = np.zeros(len(band), bool)
    if cfg.see_through and views:
        seen = seen_through(band, views) & ~inside
    noise = inside | seen
    counts = (int(inside.sum()), int(seen.sum()))
    yb = band[:, 1]
    return Obstacles(xz[~noise], xz[noise], feet, measured, *counts, yb[~noise], yb[noise])


def _near_points(pts: np.ndarray, lo: np.ndarray, shape, cfg: AStarConfig, clearance: float):
    """(nz, nx) bool: cells holding one of the points (M, 2) or closer than ``clearance``."""
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    idx = np.round((pts - lo) / cfg.cell_m).astype(int)  # col (X), row (Z)
    keep = np.all((idx >= 0) & (idx < shape), axis=1)
    out = np.zeros((shape[1], shape[0]), bool)
    out[idx[keep, 1], idx[keep, 0]] = True
    if clearance > 0 and len(pts):
        rows, cols = np.mgrid[0 : shape[1], 0 : shape[0]]
        centres = lo + cfg.cell_m * np.stack([cols.ravel(), rows.ravel()], axis=1)
        d, _ = cKDTree(pts).query(centres, k=1, distance_upper_bound=clearance)
        out |= (d < clearance).reshape(out.shape)
    return out


def occupancy_grid(
    obstacle_xz: np.ndarray,
    start_xz: np.ndarray,
    goal_xz: np.ndarray,
    cfg: AStarConfig,
    clearance_m: float | None = None,
    noise_xz: np.ndarray | None = None,
    comfort_xz: np.ndarray | None = None,
) -> Grid:
    """The grid (Z rows, X columns) around start and goal: a cell is occupied when one of the
    points (M, 2) lies in it or closer than the clearance to its centre; ``noisy`` where a
    noise point (K, 2) is that near (and the cell is not occupied); ``close`` where one of
    ``comfort_xz`` is nearer than ``cfg.comfort_m`` (and the cell is free)."""
    clearance = cfg.clearance_m if clearance_m is None else clearance_m
    lo = np.minimum(start_xz, goal_xz) - cfg.margin_m
    hi = np.maximum(start_xz, goal_xz) + cfg.margin_m
    shape = np.ceil((hi - lo) / cfg.cell_m).astype(int) + 1  # X, Z
    occupied = _near_points(obstacle_xz, lo, shape, cfg, clearance)
    noisy = None
    if noise_xz is not None and len(noise_xz):
        noisy = _near_points(noise_xz, lo, shape, cfg, clearance) & ~occupied
    close = None
    if comfort_xz is not None and len(comfort_xz):
        close = _near_points(comfort_xz, lo, shape, cfg, cfg.comfort_m) & ~occupied
    return Grid(occupied, lo.astype(np.float64), cfg.cell_m, noisy, close)


def astar(
    grid: Grid,
    start: tuple[int, int],
    goal: tuple[int, int],
    noise_weight: float = 0.0,
    comfort_weight: float = 0.0,
) -> list[tuple[int, int]]:
    """Cells from start to goal (8-connected, no corner cutting); [] when unreachable.

    The start and goal cells are searched even when occupied (the walker stands there).
    A step into a ``noisy`` cell costs ``1 + noise_weight`` times its length, into a
    ``close`` one ``1 + comfort_weight`` times (both: the sum of the extras).
    """
    occ = grid.occupied
    cost_of = np.ones(occ.shape)
    if grid.noisy is not None:
        cost_of += noise_weight * grid.noisy
    if grid.close is not None:
        cost_of += comfort_weight * grid.close
    factor = cost_of.tolist()  # Python floats: the loop below is the search's hot path
    nz, nx = occ.shape

    def free(r: int, c: int) -> bool:
        return 0 <= r < nz and 0 <= c < nx and (not occ[r, c] or (r, c) in (start, goal))

    def h(r: int, c: int) -> float:
        dr, dc = abs(r - goal[0]), abs(c - goal[1])
        return (dr + dc) + (SQRT2 - 2.0) * min(dr, dc)

    g = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(h(*start), 0.0, start)]
    closed = set()
    while heap:
        _, cost, cell = heapq.heappop(heap)
        if cell in closed:
            continue
        if cell == goal:
            path = [cell]
            while path[-1] in parent:
                path.append(parent[path[-1]])
            return path[::-1]
        closed.add(cell)
        r, c = cell
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if (dr == 0 and dc == 0) or not free(r + dr, c + dc):
                    continue
                if dr and dc and not (free(r + dr, c) and free(r, c + dc)):
                    continue  # no squeezing diagonally between two occupied cells
                nxt = (r + dr, c + dc)
                step = (SQRT2 if dr and dc else 1.0) * factor[nxt[0]][nxt[1]]
                new = cost + step
                if new < g.get(nxt, np.inf):
                    g[nxt], parent[nxt] = new, cell
                    heapq.heappush(heap, (new + h(*nxt), new, nxt))
    return []


def _line_is_free(grid: Grid, a: tuple[int, int], b: tuple[int, int], close_ok: bool) -> bool:
    """Whether the straight line between two cells' centres crosses only free cells that are
    not noisy, nor close unless ``close_ok`` (sampled every quarter cell, the end cells left
    out)."""
    n = int(np.ceil(4 * max(abs(b[0] - a[0]), abs(b[1] - a[1])))) + 1
    t = np.linspace(0.0, 1.0, n)[:, None]
    rc = np.unique(np.round((1 - t) * np.array(a) + t * np.array(b)).astype(int), axis=0)
    rc = rc[~np.all(rc == a, axis=1) & ~np.all(rc == b, axis=1)]
    bad = grid.occupied[rc[:, 0], rc[:, 1]]
    for extra in (grid.noisy, None if close_ok else grid.close):
        if extra is not None:
            bad = bad | extra[rc[:, 0], rc[:, 1]]
    return not bad.any()


def shortcut(grid: Grid, cells: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """The cell path with corners cut where the straight line is free (greedy string
    pulling: from each kept cell, the farthest later cell in a straight free line). The line
    may cross close cells only where the cells it replaces do."""
    close = [grid.close is not None and bool(grid.close[c]) for c in cells]
    out, i = [cells[0]], 0
    while i < len(cells) - 1:
        j = len(cells) - 1
        while j > i + 1 and not _line_is_free(grid, cells[i], cells[j], any(close[i + 1 : j])):
            j -= 1
        out.append(cells[j])
        i = j
    return out


def plan(
    xyz_canon: np.ndarray,
    start_xz,
    goal_xz,
    cfg: AStarConfig,
    past_xz=None,
    max_length_m: float | None = None,
    views: list[View] | None = None,
) -> PathResult:
    """A path on the ground plane from ``start_xz`` to ``goal_xz`` around the points.

    ``past_xz`` (P, 2): the walker's past positions (default: the start only), where the
    body stood; ``views``: its past frames with depth (``free_space``). The clearance
    shrinks through ``cfg.clearances_m`` until a path exists that is at most
    ``max_length_m`` long (the walker reached the goal in the horizon at human speed: a
    longer way round is not the one it took); when every clearance's path is longer, the
    shortest is kept.
    """
    start_xz, goal_xz = np.asarray(start_xz, float), np.asarray(goal_xz, float)
    walked = start_xz[None] if past_xz is None else np.asarray(past_xz, float).reshape(-1, 2)
    obs = obstacles(xyz_canon, walked, goal_xz[None], cfg, views)
    about = {"feet_y": obs.feet_y, "feet_measured": obs.feet_measured, "carved": obs.carved}
    about["seen_through"] = obs.seen_through
    comfort = np.concatenate(obs.below(cfg.comfort_m)) if cfg.comfort_weight > 0 else None
    best = None
    for clearance in cfg.clearances_m:
        hard, noise = obs.below(cfg.band_top_m(clearance))
        grid = occupancy_grid(hard, start_xz, goal_xz, cfg, clearance, noise, comfort)
        ends = grid.cell_of(start_xz), grid.cell_of(goal_xz)
        cells = astar(grid, *ends, cfg.noise_weight, cfg.comfort_weight)
        if not cells:
            continue
        cells = shortcut(grid, cells) if cfg.smooth else cells
        xz = np.array([grid.centre(r, c) for r, c in cells])
        xz[0], xz[-1] = start_xz, goal_xz
        if len(xz) == 1:
            xz = np.stack([start_xz, goal_xz])
        length = float(np.linalg.norm(np.diff(xz, axis=0), axis=1).sum())
        if best is None or length < best.length_m - 1e-9:
            best = PathResult(True, xz, length, clearance_m=clearance, **about)
        if max_length_m is None or length <= max_length_m:
            break
    if best is None:
        why = "goal enclosed by obstacles"
        return PathResult(False, np.zeros((0, 2)), float("inf"), why, **about)
    return best


def positions_along(
    path_xz: np.ndarray, times_s: np.ndarray, max_speed_mps: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (T2, 2) and their arc lengths (T2,) along a path at future times (s after
    the start), evenly in time.

    The walk reaches the path's end at the last time, unless that needs more than
    ``max_speed_mps``: then it walks at that speed and stops short.
    """
    seg = np.linalg.norm(np.diff(path_xz, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = cum[-1]
    speed = length / times_s[-1]
    if max_speed_mps is not None:
        speed = min(speed, max_speed_mps)
    s = np.minimum(speed * np.asarray(times_s), length)
    return np.stack([np.interp(s, cum, path_xz[:, k]) for k in range(2)], axis=1), s
