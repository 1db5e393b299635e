"""Contact sheet of ingested frames and a bird's-eye view of trajectory over point cloud."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from and_dataset.core.errors import OutputError
from and_dataset.ingest.ingested import IngestedRecording


def sheet_positions(frames: int, cols: int = 6, rows: int = 4) -> np.ndarray:
    """The positions (0 .. ``frames`` - 1) of the stored frames a contact sheet of ``cols`` x
    ``rows`` shows: evenly spaced, first and last included."""
    return np.linspace(0, frames - 1, min(frames, cols * rows)).round().astype(int)


def contact_sheet(
    ing: IngestedRecording, path: Path, cols: int = 6, rows: int = 4, thumb: int = 200
) -> Path:
    """Evenly spaced stored frames in a grid (``sheet_positions``), each titled with its
    time (white on a dark band)."""
    picks = sheet_positions(len(ing), cols, rows)
    sheet = np.full((rows * (thumb + 4) + 4, cols * (thumb + 4) + 4, 3), 24, np.uint8)
    t0 = ing.t_ns[0]
    for k, i in enumerate(picks):
        img = cv2.resize(ing.image(int(i)), (thumb, thumb), interpolation=cv2.INTER_AREA)
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        label = f"{(ing.t_ns[i] - t0) / 1e9:5.1f}s"
        title_band(img, label.strip())
        r, c = divmod(k, cols)
        y, x = 4 + r * (thumb + 4), 4 + c * (thumb + 4)
        sheet[y : y + thumb, x : x + thumb] = img
    _write(path, sheet)
    return path


@dataclass(frozen=True)
class TopView:
    """A top view's world-to-pixel map. Point ``p`` lands on pixel (column, row)

        u = (p . e1 - lo[0]) * scale,   v = (height - 1) - (p . e2 - lo[1]) * scale,

    ``scale = px_per_cell / cell_m`` pixels per metre; ``e1`` (picture right) and ``e2``
    (picture up) are horizontal, ``up`` points against gravity. Height-map cells are
    ``px_per_cell`` pixels square: cell (gx, gy) covers u in [gx, gx + 1) * px_per_cell."""

    e1: np.ndarray
    e2: np.ndarray
    up: np.ndarray
    lo: np.ndarray  # (2,) metres along e1, e2 at the picture's left / bottom edge
    cell_m: float
    nx: int
    ny: int
    px_per_cell: int

    @property
    def scale(self) -> float:
        return self.px_per_cell / self.cell_m

    @property
    def width(self) -> int:
        return self.nx * self.px_per_cell

    @property
    def height(self) -> int:
        return self.ny * self.px_per_cell

    def to_px(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 3) points to (N, 2) float pixel coordinates (u right, v down)."""
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        u = (xyz @ self.e1 - self.lo[0]) * self.scale
        v = (self.height - 1) - (xyz @ self.e2 - self.lo[1]) * self.scale
        return np.stack([u, v], axis=1)

    def as_json(self) -> dict:
        return {
            "e1": self.e1.tolist(),
            "e2": self.e2.tolist(),
            "up": self.up.tolist(),
            "lo": self.lo.tolist(),
            "scale_px_per_m": self.scale,
            "width": self.width,
            "height": self.height,
            "mapping": "u = (p.e1 - lo[0]) * scale; v = (height - 1) - (p.e2 - lo[1]) * scale",
        }


def horizontal_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two horizontal unit vectors (e1, e2) with e1 x e2 = up, for any gravity direction."""
    a = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0])
    e1 = np.cross(a, up)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(up, e1)


def fit_view(
    up: np.ndarray, pts: np.ndarray, path: np.ndarray, cell_m: float, px_per_cell: int
) -> TopView:
    """A world top view holding the bulk of ``pts`` (outliers trimmed) and all of ``path``."""
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    e1, e2 = horizontal_basis(up)
    both = np.concatenate([pts, path]) if len(pts) else path
    u_all, v_all = both @ e1, both @ e2
    lo = (
        np.minimum(
            [np.percentile(u_all, 0.5), np.percentile(v_all, 0.5)],
            [(path @ e1).min(), (path @ e2).min()],
        )
        - 1.0
    )
    hi = (
        np.maximum(
            [np.percentile(u_all, 99.5), np.percentile(v_all, 99.5)],
            [(path @ e1).max(), (path @ e2).max()],
        )
        + 1.0
    )
    nx, ny = (np.ceil((hi - lo) / cell_m).astype(int) + 1).clip(1, 600)
    cell = max((hi[0] - lo[0]) / (nx - 1), (hi[1] - lo[1]) / (ny - 1))
    return TopView(e1, e2, up, lo, float(cell), int(nx), int(ny), int(px_per_cell))


def height_map(view: TopView, pts: np.ndarray, max_m: float = 3.0) -> np.ndarray:
    """(height, width, 3) BGR: the highest point per cell above the ground (5th percentile
    of the heights), viridis at level ``round(255 h / max_m)``; cells without points dark
    grey."""
    nx, ny = view.nx, view.ny
    grid = np.full((ny, nx), -np.inf)
    if len(pts):
        h = pts @ view.up
        h = h - np.percentile(h, 5)  # ground level about zero
        gx = np.floor((pts @ view.e1 - view.lo[0]) / view.cell_m).astype(int)
        gy = (ny - 1) - np.floor((pts @ view.e2 - view.lo[1]) / view.cell_m).astype(int)
        ok = (gx >= 0) & (gx < nx) & (gy >= 0) & (gy < ny)
        np.maximum.at(grid, (gy[ok], gx[ok]), h[ok])
    seen = np.isfinite(grid)
    level = np.zeros((ny, nx), np.uint8)
    level[seen] = np.clip(np.round(grid[seen] / max_m * 255), 0, 255).astype(np.uint8)
    canvas = cv2.applyColorMap(level, cv2.COLORMAP_VIRIDIS)
    canvas[~seen] = (16, 16, 16)
    return cv2.resize(canvas, (view.width, view.height), interpolation=cv2.INTER_NEAREST)


FONT = cv2.FONT_HERSHEY_SIMPLEX


def fit_text(text: str, width: int, scale: float = 0.5, smallest: float = 0.3) -> list[str]:
    """``text`` as lines that fit ``width`` pixels: the font shrunk to ``smallest`` first,
    then the words wrapped. Returns the lines; ``text_scale`` gives the scale used."""
    while scale > smallest and cv2.getTextSize(text, FONT, scale, 1)[0][0] > width:
        scale = round(scale - 0.05, 2)
    lines, line = [], ""
    for word in text.split():
        trial = f"{line} {word}".strip()
        if line and cv2.getTextSize(trial, FONT, scale, 1)[0][0] > width:
            lines.append(line)
            line = word
        else:
            line = trial
    return [*lines, line] if line else lines


def text_scale(text: str, width: int, scale: float = 0.5, smallest: float = 0.3) -> float:
    """The font scale ``fit_text`` settles on for ``text`` in ``width`` pixels."""
    while scale > smallest and cv2.getTextSize(text, FONT, scale, 1)[0][0] > width:
        scale = round(scale - 0.05, 2)
    return scale


def put_lines(canvas: np.ndarray, lines: list[str], x: int, y: int, scale: float) -> None:
    """White text with a dark outline, one line per entry, the first baseline at ``y``."""
    step = int(round(22 * scale / 0.5))
    for k, line in enumerate(lines):
        org = (x, y + k * step)
        cv2.putText(canvas, line, org, FONT, scale, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(canvas, line, org, FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)


def scale_bar(
    canvas: np.ndarray, view: TopView, label: str = "colour: height 0-3 m", bar_m: float = 5.0
) -> np.ndarray:
    """A ``bar_m`` metre bar and a caption at the bottom left, in place; a caption too long
    for the picture goes, wrapped, onto a strip added below it (the map's pixels keep their
    places). Returns the picture."""
    H, W = canvas.shape[:2]
    bar = min(int(round(bar_m * view.scale)), max(W - 20, 1))
    cv2.line(canvas, (10, H - 12), (10 + bar, H - 12), (255, 255, 255), 3)
    text = f"{bar_m:g} m   {label}"
    if cv2.getTextSize(text, FONT, 0.5, 1)[0][0] <= W - 18 - bar:
        put_lines(canvas, [text], 14 + bar, H - 8, 0.5)
        return canvas
    put_lines(canvas, [f"{bar_m:g} m"], 14 + bar, H - 8, 0.4)
    scale = text_scale(label, W - 16, 0.45, 0.35)
    lines = fit_text(label, W - 16, scale)
    step = int(round(22 * scale / 0.5))
    strip = np.full((step * len(lines) + 8, W, 3), 16, np.uint8)
    put_lines(strip, lines, 8, step, scale)
    return np.concatenate([canvas, strip], axis=0)


def legend(canvas: np.ndarray, entries: list[tuple], top: int = 4, bottom: bool = False) -> None:
    """A key on a black box at the top left (``bottom``: the bottom left): for each entry
    ``(colour, text)`` or ``(colour, text, shape)`` a sample of the colour (BGR) and what
    it marks; shapes: ``dot`` (default), ``ring``, ``box`` (an outline), ``cross``."""
    H, W = canvas.shape[:2]
    scale = min(text_scale(e[1], W - 40) for e in entries)
    step = int(round(22 * scale / 0.5))
    width = max(cv2.getTextSize(e[1], FONT, scale, 1)[0][0] for e in entries) + 34
    if bottom:
        top = H - 10 - step * len(entries) - top
    cv2.rectangle(
        canvas, (4, top), (min(4 + width, W - 1), top + 6 + step * len(entries)), (0, 0, 0), -1
    )
    for k, (colour, text, *shape) in enumerate(entries):
        y = top + 2 + step * k + step // 2
        kind = shape[0] if shape else "dot"
        if kind == "ring":
            cv2.circle(canvas, (16, y), 5, colour, 2, cv2.LINE_8)
        elif kind == "box":
            cv2.rectangle(canvas, (10, y - 5), (22, y + 5), colour, 2)
        elif kind == "cross":
            cv2.drawMarker(canvas, (16, y), colour, cv2.MARKER_TILTED_CROSS, 11, 3, cv2.LINE_8)
        else:
            cv2.circle(canvas, (16, y), 5, colour, -1, cv2.LINE_8)
        put_lines(canvas, [text], 28, y + int(5 * scale / 0.5), scale)


def title_band(canvas: np.ndarray, text: str) -> int:
    """One line of white text on a black band across the top, in place (readable over any
    picture: sky, walls, the height map). Returns the band's height."""
    W = canvas.shape[1]
    scale = text_scale(text, W - 16)
    step = int(round(22 * scale / 0.5))
    cv2.rectangle(canvas, (0, 0), (W - 1, step + 4), TITLE_BAND, -1)
    cv2.putText(canvas, text, (8, step - 2), FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return step + 5


TITLE_BAND = (0, 0, 0)
HEIGHT_MAX_M = 3.0  # the height map's colour scale, 0 to this


def height_bar(canvas: np.ndarray, max_m: float = HEIGHT_MAX_M, top: int = 0) -> None:
    """The height map's colour bar at the top right, in place: viridis from 0 m (left) to
    ``max_m`` (right), 128 px wide, labelled, on a black box whose top is at ``top``."""
    W = canvas.shape[1]
    w = min(128, W // 3)
    x0, y0 = W - w - 10, top + 22
    cv2.rectangle(canvas, (x0 - 6, top), (W - 1, y0 + 16), (0, 0, 0), -1)
    levels = np.round(np.linspace(0, 255, w)).astype(np.uint8).reshape(1, -1)
    bar = cv2.applyColorMap(levels, cv2.COLORMAP_VIRIDIS)
    canvas[y0 : y0 + 12, x0 : x0 + w] = np.repeat(bar, 12, axis=0)
    cv2.putText(canvas, "height 0", (x0, y0 - 6), FONT, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    right = f"{max_m:g} m"
    tw = cv2.getTextSize(right, FONT, 0.4, 1)[0][0]
    cv2.putText(canvas, right, (x0 + w - tw, y0 - 6), FONT, 0.4, (255, 255, 255), 1, cv2.LINE_AA)


GOAL = (255, 0, 255)  # BGR magenta: no viridis level is near it


def birdseye(
    ing: IngestedRecording,
    path: Path,
    cell_m: float = 0.1,
    px_per_cell: int = 4,
    goals_world: np.ndarray | None = None,
) -> Path:
    """Top view: the point cloud's height map (highest point per cell above the ground,
    colour bar), the camera path in white (green start, red end), clip goals as magenta
    crosses (a colour the height map never takes)."""
    pts = ing.points.astype(np.float64)
    cams = ing.world_T_camera[ing.pose_valid, :3, 3]
    view = fit_view(-ing.gravity_world[0], pts, cams, cell_m, px_per_cell)
    canvas = height_map(view, pts)
    if goals_world is not None and len(goals_world):
        for p in view.to_px(goals_world).round().astype(int):
            cv2.drawMarker(canvas, (int(p[0]), int(p[1])), GOAL, cv2.MARKER_TILTED_CROSS, 11, 3)
    path_px = view.to_px(cams).round().astype(np.int32)
    cv2.polylines(canvas, [path_px.reshape(-1, 1, 2)], False, (255, 255, 255), 2, cv2.LINE_AA)
    cv2.circle(canvas, (int(path_px[0, 0]), int(path_px[0, 1])), 6, (0, 200, 0), -1)
    cv2.circle(canvas, (int(path_px[-1, 0]), int(path_px[-1, 1])), 6, (0, 0, 230), -1)
    entries = [((0, 200, 0), "start"), ((0, 0, 230), "end"), ((255, 255, 255), "camera path")]
    if goals_world is not None and len(goals_world):
        entries.append((GOAL, "clip goals", "cross"))
    legend(canvas, entries)
    height_bar(canvas)
    canvas = scale_bar(canvas, view)
    _write(path, canvas)
    return path


def write_png(path: Path, image: np.ndarray) -> None:
    """Write a BGR image (folders made as needed)."""
    _write(path, image)


def _write(path: Path, image: np.ndarray) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OutputError("cannot write the image", path)
