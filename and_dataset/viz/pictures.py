"""Contact sheet of ingested frames and a bird's-eye view of trajectory over point cloud."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from and_dataset.ingested import IngestedRecording


def contact_sheet(
    ing: IngestedRecording, path: Path, cols: int = 6, rows: int = 4, thumb: int = 200
) -> Path:
    """Evenly spaced stored frames in a grid, each labelled with its time."""
    n = min(len(ing), cols * rows)
    picks = np.linspace(0, len(ing) - 1, n).round().astype(int)
    sheet = np.full((rows * (thumb + 4) + 4, cols * (thumb + 4) + 4, 3), 24, np.uint8)
    t0 = ing.t_ns[0]
    for k, i in enumerate(picks):
        img = cv2.resize(ing.image(int(i)), (thumb, thumb), interpolation=cv2.INTER_AREA)
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        label = f"{(ing.t_ns[i] - t0) / 1e9:5.1f}s"
        cv2.putText(img, label, (6, thumb - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3)
        cv2.putText(img, label, (6, thumb - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
        r, c = divmod(k, cols)
        y, x = 4 + r * (thumb + 4), 4 + c * (thumb + 4)
        sheet[y : y + thumb, x : x + thumb] = img
    _write(path, sheet)
    return path


def birdseye(
    ing: IngestedRecording,
    path: Path,
    cell_m: float = 0.1,
    px_per_cell: int = 4,
    goals_world: np.ndarray | None = None,
) -> Path:
    """Top view: the point cloud's height map (highest point per cell above the ground,
    colour scale), the camera path in white (green start, red end), clip goals in yellow."""
    up = -ing.gravity_world[0] / np.linalg.norm(ing.gravity_world[0])
    # A horizontal basis of the world, so any gravity direction gives a top view.
    a = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0])
    e1 = np.cross(a, up)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    pts = ing.points.astype(np.float64)
    cams = ing.world_T_camera[ing.pose_valid, :3, 3]
    both = np.concatenate([pts, cams]) if len(pts) else cams
    u_all, v_all = both @ e1, both @ e2
    # Bounds: the bulk of the points (outliers trimmed) and the whole camera path.
    lo = (
        np.minimum(
            [np.percentile(u_all, 0.5), np.percentile(v_all, 0.5)],
            [(cams @ e1).min(), (cams @ e2).min()],
        )
        - 1.0
    )
    hi = (
        np.maximum(
            [np.percentile(u_all, 99.5), np.percentile(v_all, 99.5)],
            [(cams @ e1).max(), (cams @ e2).max()],
        )
        + 1.0
    )
    nx, ny = (np.ceil((hi - lo) / cell_m).astype(int) + 1).clip(1, 600)
    cell = max((hi[0] - lo[0]) / (nx - 1), (hi[1] - lo[1]) / (ny - 1))
    grid = np.full((ny, nx), -np.inf)
    if len(pts):
        h = pts @ up
        h = h - np.percentile(h, 5)  # ground level about zero
        gx = ((pts @ e1 - lo[0]) / cell).astype(int)
        gy = (ny - 1) - ((pts @ e2 - lo[1]) / cell).astype(int)
        ok = (gx >= 0) & (gx < nx) & (gy >= 0) & (gy < ny)
        np.maximum.at(grid, (gy[ok], gx[ok]), h[ok])
    seen = np.isfinite(grid)
    level = np.zeros((ny, nx), np.uint8)
    level[seen] = np.clip(grid[seen] / 3.0 * 255, 0, 255).astype(np.uint8)  # 0..3 m
    canvas = cv2.applyColorMap(level, cv2.COLORMAP_VIRIDIS)
    canvas[~seen] = (16, 16, 16)
    canvas = cv2.resize(
        canvas, (nx * px_per_cell, ny * px_per_cell), interpolation=cv2.INTER_NEAREST
    )
    scale = px_per_cell / cell

    def to_px(xyz):
        return np.stack(
            [(xyz @ e1 - lo[0]) * scale, (ny * px_per_cell - 1) - (xyz @ e2 - lo[1]) * scale], 1
        )

    if goals_world is not None and len(goals_world):
        for p in to_px(goals_world).round().astype(int):
            cv2.circle(canvas, (int(p[0]), int(p[1])), 2, (0, 220, 255), -1, cv2.LINE_AA)
    path_px = to_px(cams).round().astype(np.int32)
    cv2.polylines(canvas, [path_px.reshape(-1, 1, 2)], False, (255, 255, 255), 2, cv2.LINE_AA)
    cv2.circle(canvas, (int(path_px[0, 0]), int(path_px[0, 1])), 6, (0, 200, 0), -1)
    cv2.circle(canvas, (int(path_px[-1, 0]), int(path_px[-1, 1])), 6, (0, 0, 230), -1)
    H = canvas.shape[0]
    bar = int(round(5 * scale))
    cv2.line(canvas, (10, H - 12), (10 + bar, H - 12), (255, 255, 255), 3)
    cv2.putText(
        canvas,
        "5 m   colour: height 0-3 m",
        (14 + bar, H - 8),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    _write(path, canvas)
    return path


def _write(path: Path, image: np.ndarray) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"cannot write {path}")
