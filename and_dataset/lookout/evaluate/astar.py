"""A* on a 2D occupancy grid of the point cloud, for the ``astar_lin_ext`` baseline.

The grid lies on the canonical ground plane (X left, Z forward): a cell is occupied when
a point within a height band around the walker's head falls in it (obstacles the body
would meet; the ground and overhead points are left out), optionally grown by a body
clearance. The search is 8-connected (no corner cutting) with the octile heuristic.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, fields

import numpy as np
from scipy.ndimage import binary_dilation

from and_dataset.core.errors import AndError
from and_dataset.lookout.model.config import ModelConfig

SQRT2 = float(np.sqrt(2.0))
# The model's default voxel (Z, Y, X) size; X = Z there.
MODEL_VOXEL_X_M = float(next(f.default for f in fields(ModelConfig) if f.name == "voxel_m")[2])


@dataclass(frozen=True)
class AStarConfig:
    """The A* baseline's options; cell size = the model's voxel size (10 cm)."""

    cell_m: float = MODEL_VOXEL_X_M  # grid cell: the model's voxel X / Z size (0.10 m)
    band_m: tuple[float, float] = (-1.3, 0.3)  # canonical Y range of obstacle points (head at 0)
    clearance_m: float = 0.0  # grow obstacles by this radius (0: cells with points only)
    margin_m: float = 3.0  # grid around the start and goal
    max_speed_mps: float | None = 2.0  # human maximum walking speed; None: no limit
    min_points: int = 1  # points in a cell to call it occupied

    def __post_init__(self):
        if not self.cell_m > 0 or self.clearance_m < 0 or self.margin_m < 0:
            raise AndError("A* cell must be > 0 m, clearance and margin >= 0 m")
        if self.band_m[0] >= self.band_m[1] or self.min_points < 1:
            raise AndError("A* height band must be (low, high) with low < high; min_points >= 1")
        if self.max_speed_mps is not None and not self.max_speed_mps > 0:
            raise AndError("A* maximum speed must be > 0 m/s (or None: no limit)")


@dataclass(frozen=True)
class Grid:
    occupied: np.ndarray  # (nz, nx) bool, row = Z, column = X
    origin_xz: np.ndarray  # (2,) X, Z of cell (0, 0)'s centre
    cell_m: float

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


def occupancy_grid(
    xyz_canon: np.ndarray, start_xz: np.ndarray, goal_xz: np.ndarray, cfg: AStarConfig
) -> Grid:
    """The grid (Z rows, X columns) around start and goal from canonical points (N, 3)."""
    lo = np.minimum(start_xz, goal_xz) - cfg.margin_m
    hi = np.maximum(start_xz, goal_xz) + cfg.margin_m
    shape = np.ceil((hi - lo) / cfg.cell_m).astype(int) + 1  # X, Z
    occupied = np.zeros((shape[1], shape[0]), bool)
    y = xyz_canon[:, 1]
    pts = xyz_canon[(y >= cfg.band_m[0]) & (y <= cfg.band_m[1])][:, [0, 2]]
    idx = np.round((pts - lo) / cfg.cell_m).astype(int)  # col (X), row (Z)
    keep = np.all((idx >= 0) & (idx < shape), axis=1)
    counts = np.zeros_like(occupied, dtype=np.int64)
    np.add.at(counts, (idx[keep, 1], idx[keep, 0]), 1)
    occupied = counts >= cfg.min_points
    r = int(np.ceil(cfg.clearance_m / cfg.cell_m - 1e-9))
    if r > 0:
        yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
        disk = (yy**2 + xx**2) * cfg.cell_m**2 <= cfg.clearance_m**2 + 1e-12
        occupied = binary_dilation(occupied, structure=disk)
    return Grid(occupied, lo.astype(np.float64), cfg.cell_m)


def astar(grid: Grid, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
    """Cells from start to goal (8-connected, no corner cutting); [] when unreachable.

    The start and goal cells are searched even when occupied (the walker stands there).
    """
    occ = grid.occupied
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
                new = cost + (SQRT2 if dr and dc else 1.0)
                if new < g.get(nxt, np.inf):
                    g[nxt], parent[nxt] = new, cell
                    heapq.heappush(heap, (new + h(*nxt), new, nxt))
    return []


def plan(xyz_canon: np.ndarray, start_xz, goal_xz, cfg: AStarConfig) -> PathResult:
    """A path on the ground plane from ``start_xz`` to ``goal_xz`` around the points."""
    start_xz, goal_xz = np.asarray(start_xz, float), np.asarray(goal_xz, float)
    grid = occupancy_grid(xyz_canon, start_xz, goal_xz, cfg)
    s, g = grid.cell_of(start_xz), grid.cell_of(goal_xz)
    cells = astar(grid, s, g)
    if not cells:
        return PathResult(False, np.zeros((0, 2)), float("inf"), "goal enclosed by obstacles")
    xz = np.array([grid.centre(r, c) for r, c in cells])
    xz[0], xz[-1] = start_xz, goal_xz
    if len(xz) == 1:
        xz = np.stack([start_xz, goal_xz])
    return PathResult(True, xz, float(np.linalg.norm(np.diff(xz, axis=0), axis=1).sum()))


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
