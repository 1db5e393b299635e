"""The walker's route through a junctions layout: along the main walkway between the fences
that close it (``junctions.closures``; an end wall where a side has none), into the side
street at each fence (a rounded corner; the one on the walker's right at a crossroads), to
the side street's end and back, and out again away from the fence, with U-turns at end
walls. Every turn has its cause in view before it begins: a fence, an end wall. Lanes keep
right and detour around obstacles as on a straight street."""

from __future__ import annotations

import numpy as np

from and_dataset.synthetic.crowd import detour_profile
from and_dataset.synthetic.junctions import closures
from and_dataset.synthetic.route import Route
from and_dataset.synthetic.scene import Scene

CORNER_RADIUS_M = 1.5  # street corners; U-turns take the lane as radius
STEP_M = 0.1


def _vertices(scene: Scene, lane: float, distance_m: float) -> tuple[list, list]:
    """Corner points of the lane polyline, and for each segment after a vertex the
    (street index, lateral lane offset in its frame) it follows, or None (a U-turn)."""
    streets = scene.streets
    hw = streets[0, 6]
    fenced = closures(scene)
    x0, x1 = 3.0, scene.options.length_m - 4.0
    if -1.0 in fenced:  # start past the fenced junction on the -X side, walking +X
        x0 = fenced[-1.0] + hw + 1.0
    verts, labels = [np.array([x0, -lane])], []
    heading, total = 1.0, 0.0

    def add(p, label):
        nonlocal total
        total += float(np.abs(p - verts[-1]).sum())
        labels.append(label)
        verts.append(np.asarray(p, dtype=np.float64))

    while total < distance_m + 20.0:
        main = (0, -heading * lane)
        if heading not in fenced:  # to the end wall and back
            end = (x1 + lane) if heading > 0 else (x0 - lane)
            add((end, -heading * lane), main)
            add((end, heading * lane), None)
            heading = -heading
            continue
        c = fenced[heading]
        sides = {float(streets[k, 3]): k for k in range(1, len(streets)) if streets[k, 0] == c}
        side = -heading if -heading in sides else heading  # keep right where it can
        k = sides[side]
        y_turn = side * (hw + streets[k, 5] - 4.0)
        add((c + side * lane, -heading * lane), main)  # the corner into the side street
        add((c + side * lane, y_turn), (k, -lane))
        add((c - side * lane, y_turn), None)
        heading = -heading  # out again, away from the fence
        add((c - side * lane, -heading * lane), (k, lane))
    return verts, labels


def _frame(street: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    o, u = street[:2], street[2:4]
    return o, u, np.array([-u[1], u[0]])


def _leg(scene: Scene, rects: np.ndarray, p: np.ndarray, q: np.ndarray, label) -> tuple:
    """Samples (xy, nominal lane xy) of a straight piece from p to q; a lane piece detours
    around the obstacles of its street."""
    n = max(int(np.ceil(np.abs(q - p).sum() / STEP_M)), 1)
    f = np.arange(n)[:, None] / n
    nominal = p + (q - p) * f
    if label is None:
        return nominal, np.full(nominal.shape, np.nan)
    k, e0 = label
    street = scene.streets[k]
    o, u, nrm = _frame(street)
    rel = rects.reshape(-1, 2, 2) - o  # (N, corner, xy) in the street's frame
    a, e = rel @ u, rel @ nrm
    local = np.stack([a.min(1), e.min(1), a.max(1), e.max(1)], axis=1)
    along = (nominal - o) @ u
    ymax = street[6] - 2.0
    grid = np.arange(along.min() - 1.0, along.max() + 1.0 + STEP_M, STEP_M)
    lateral = np.interp(along, grid, detour_profile(grid, e0, local, 0.75, -ymax, ymax))
    return o + along[:, None] * u + lateral[:, None] * nrm, nominal


def plan_junction_route(scene: Scene, lane: float, distance_m: float, spacing: float) -> Route:
    """The walker's route (``Route``, ``lane_xy`` NaN on corners and U-turns) over at least
    ``distance_m`` of the junctions layout, ``spacing`` m between samples."""
    verts, labels = _vertices(scene, lane, distance_m)
    rects = scene.obstacle_footprints()
    xy, nominal, street = [], [], []
    start = verts[0]
    for i in range(1, len(verts)):
        v, nxt = verts[i], verts[i + 1] if i + 1 < len(verts) else None
        d1 = (v - verts[i - 1]) / np.linalg.norm(v - verts[i - 1])
        r, d2 = 0.0, None
        if nxt is not None:
            d2 = (nxt - v) / np.linalg.norm(nxt - v)
            r = min(
                CORNER_RADIUS_M, np.linalg.norm(v - verts[i - 1]) / 2, np.linalg.norm(nxt - v) / 2
            )
        end = v - d1 * r
        pts, lane_pts = _leg(scene, rects, start, end, labels[i - 1])
        xy.append(pts)
        nominal.append(lane_pts)
        street.append(np.full(len(pts), -1 if labels[i - 1] is None else labels[i - 1][0]))
        if d2 is None:
            break
        centre = v - d1 * r + d2 * r
        theta = np.linspace(0.0, np.pi / 2, max(int(np.ceil(r * np.pi / 2 / STEP_M)), 2))[:-1]
        arc = centre + r * (-np.cos(theta)[:, None] * d2 + np.sin(theta)[:, None] * d1)
        xy.append(arc)
        nominal.append(np.full(arc.shape, np.nan))
        street.append(np.full(len(arc), -1))
        start = v + d2 * r
    xy, nominal, street = np.concatenate(xy), np.concatenate(nominal), np.concatenate(street)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    xy, nominal, street, s = xy[keep], nominal[keep], street[keep], s[keep]
    s_new = np.arange(0.0, s[-1], spacing)
    out = np.stack([np.interp(s_new, s, xy[:, k]) for k in range(2)], 1)
    lane_xy = np.stack(
        [np.interp(s_new, s, np.nan_to_num(nominal[:, k], nan=1e6)) for k in range(2)], 1
    )
    lane_xy[(np.abs(lane_xy) > 1e5).any(axis=1)] = np.nan
    street = street[np.clip(np.searchsorted(s, s_new), 0, len(s) - 1)]
    street[np.isnan(lane_xy[:, 0])] = -1
    lateral = np.full(len(s_new), np.nan)
    for k in np.unique(street[street >= 0]):
        o, _, nrm = _frame(scene.streets[k])
        on = street == k
        lateral[on] = (lane_xy[on] - o) @ nrm
    return Route(
        xy=out,
        s=s_new,
        lane_y=lateral,
        crossings=np.zeros((0, 2)),
        lane_xy=lane_xy,
        street=street.astype(np.int64),
    )
