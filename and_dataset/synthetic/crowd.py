"""The people of a synthetic street (strollers, crossers, standers) and the detoured lanes
they and the walker follow around obstacles."""

from __future__ import annotations

import dataclasses

import numpy as np

from and_dataset.synthetic import junctions
from and_dataset.synthetic.scene import Person, Scene, SceneOptions
from and_dataset.synthetic.street import in_roads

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
    schedule = list(crossing_times)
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
                ok_x = not in_roads(xc - 0.8, xc + 0.8, roads, 0.5)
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
                if far.all() and alone and not in_roads(p[0], p[0], roads, 2.0):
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
                **_colours(rng),
            )
        )
    if opts.lane_walkers_per_100m > 0:  # no draws otherwise: older scenes stay byte-identical
        people += _lane_walkers(opts, rects, rng, len(people))
    if opts.timed_crossers > 0:
        people += _timed_crossers(opts, roads, rects, rng, schedule, len(people))
    return tuple(people)


def _timed_crossers(
    opts: SceneOptions,
    roads: np.ndarray,
    rects: np.ndarray,
    rng: np.random.Generator,
    schedule: list[tuple[float, float, float]],
    first_id: int,
) -> list[Person]:
    """One crosser for a ``timed_crossers`` share of the walker's expected passes (x, y, t):
    across the walkway 2.5-4 m ahead of it, reaching its lane about when it would get there
    (timed like the crowd's crossers), where no obstacle or road is in the way."""
    hw = opts.walkway_width_m / 2
    out = []
    for xw, yw, tw in schedule:
        if rng.random() >= opts.timed_crossers:
            continue
        radius, speed = float(rng.uniform(0.17, 0.23)), float(rng.uniform(0.9, 1.45))
        heading_x = 1.0 if yw < 0 else -1.0  # outbound lane y < 0 walks +X
        xc = xw + heading_x * float(rng.uniform(2.5, 4.0))
        clear = ~((rects[:, 0] < xc + radius + 0.3) & (rects[:, 2] > xc - radius - 0.3))
        if in_roads(xc - 0.8, xc + 0.8, roads, 0.5) or not clear.all():
            continue
        path = np.array([[xc, -hw + 0.5], [xc, hw - 0.5]])
        if rng.random() < 0.5:
            path = path[::-1].copy()
        t_lane = tw + (abs(xc - xw) - 1.5) / 1.3 + float(rng.uniform(-0.3, 0.7))
        out.append(
            Person(
                person_id=first_id + len(out),
                kind="crosser",
                path_xy=path,
                speed=speed,
                pause_s=float(rng.uniform(1.0, 6.0)),
                phase_s=float(abs(yw - path[0, 1]) / speed - t_lane),
                height=float(rng.uniform(1.55, 1.92)),
                radius=radius,
                facing=0.0,
                **_colours(rng),
            )
        )
    return out


def _lane_walkers(
    opts: SceneOptions, rects: np.ndarray, rng: np.random.Generator, first_id: int
) -> list[Person]:
    """Strollers on the walker's lanes (``walker.walker_lane``: y = -lane out, +lane back),
    end to end and detoured around obstacles like the walker, so that they meet it head-on
    or walk ahead of or behind it in its lane whatever the timing."""
    hw = opts.walkway_width_m / 2
    lane = min(1.0, hw - 2.2)  # walker.walker_lane (that module imports this one)
    n = int(round(opts.lane_walkers_per_100m * opts.length_m / 100.0))
    xs = np.arange(0.5, opts.length_m - 0.5, 0.1)
    out = []
    for i in range(n):
        radius = float(rng.uniform(0.17, 0.23))
        y = float(rng.choice([-lane, lane]) + rng.uniform(-0.15, 0.15))
        ys = detour_profile(xs, y, rects, radius + 0.35, -hw + 2.0, hw - 2.0)
        step = max(1, len(xs) // 200)
        path = np.stack([xs[::step], ys[::step]], axis=1)
        out.append(
            Person(
                person_id=first_id + i,
                kind="stroller",
                path_xy=path if rng.random() < 0.5 else path[::-1].copy(),
                speed=float(rng.uniform(0.9, 1.45)),
                pause_s=float(rng.uniform(1.0, 6.0)),
                phase_s=float(rng.uniform(0.0, 200.0)),
                height=float(rng.uniform(1.55, 1.92)),
                radius=radius,
                facing=0.0,
                **_colours(rng),
            )
        )
    return out


def _colours(rng: np.random.Generator) -> dict:
    """A person's shirt, trousers, skin and hair colours (drawn in this order)."""
    return {
        "shirt": rng.uniform(0.05, 0.95, size=3),
        "trousers": rng.uniform(0.05, 0.45, size=3),
        "skin": _skin(rng),
        "hair": rng.uniform(0.03, 0.35, size=1).repeat(3) * np.array([1.0, 0.8, 0.6]),
    }


def _skin(rng: np.random.Generator) -> np.ndarray:
    tone = float(rng.uniform(0.3, 1.0))
    return np.array([0.95, 0.76, 0.62]) * tone + np.array([0.35, 0.22, 0.15]) * (1 - tone)


def with_people(
    scene: Scene, rng: np.random.Generator, walker_schedule: list[tuple[float, float, float]] = ()
) -> Scene:
    """``scene`` populated; ``walker_schedule`` holds (x, y, t) of the walker's expected passes,
    used to send most crossers across the walkway just in front of it."""
    if scene.streets is not None:
        return dataclasses.replace(scene, people=_junction_people(scene, rng, walker_schedule))
    people = _people(scene.options, scene.roads, scene.walkway_footprints(), rng, walker_schedule)
    return dataclasses.replace(scene, people=people)


def _fenced_in(path: np.ndarray, fences: list[float], radius: float) -> np.ndarray:
    """The longest run of a main-walkway path (x along it) that keeps ``radius`` + 0.3 m
    from every fence across the walkway at those x: people turn back at a fence."""
    x = path[:, 0]
    stretch = np.searchsorted(np.sort(fences), x)  # which stretch between fences
    near = np.abs(x[:, None] - np.asarray(fences)[None]).min(1, initial=np.inf) <= radius + 0.3
    stretch[near] = -1
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(stretch)) + 1, [len(x)]])
    runs = [(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if stretch[a] >= 0]
    a, b = max(runs, key=lambda r: r[1] - r[0], default=(0, 0))
    if b - a < 2:
        raise ValueError("a path on the main walkway has no stretch between its fences")
    return path[a:b]


def _junction_people(
    scene: Scene, rng: np.random.Generator, schedule: list[tuple[float, float, float]]
) -> tuple[Person, ...]:
    """The people of a junctions layout: each walkway peopled as a straight street of its
    own (in its frame: x along it, y across), at the scene's densities, then placed."""
    streets = scene.streets
    rects = scene.obstacle_footprints()
    local_schedule: list[list[tuple[float, float, float]]] = [[] for _ in streets]
    for x, y, t in schedule:  # each expected pass on the first walkway that holds it
        for k, (ox, oy, ux, uy, a0, a1, hw) in enumerate(streets):
            a, e = (x - ox) * ux + (y - oy) * uy, -(x - ox) * uy + (y - oy) * ux
            if a0 <= a <= a1 and abs(e) <= hw:
                local_schedule[k].append((a, e, t))
                break
    fences = junctions.fence_xs(scene)
    people: list[Person] = []
    for k, street in enumerate(streets):
        ox, oy, ux, uy, _, _, hw = street
        corners = rects.reshape(-1, 2, 2) - np.array([ox, oy])
        a = corners @ np.array([ux, uy])
        e = corners @ np.array([-uy, ux])
        local = np.stack([a.min(1), e.min(1), a.max(1), e.max(1)], axis=1)
        local = local[(local[:, 1] < hw - 1e-6) & (local[:, 3] > -hw + 1e-6)]
        opts = junctions.strip_options(scene.options, streets, k)
        mouths = junctions.strip_mouths(streets, k)
        for p in _people(opts, mouths, local, rng, local_schedule[k]):
            if k == 0 and len(p.path_xy) > 1:
                p = dataclasses.replace(p, path_xy=_fenced_in(p.path_xy, fences, p.radius))
            path = np.array([ox, oy]) + p.path_xy[:, :1] * [ux, uy] + p.path_xy[:, 1:] * [-uy, ux]
            people.append(
                dataclasses.replace(
                    p,
                    person_id=len(people),
                    path_xy=path,
                    facing=float(p.facing + np.arctan2(uy, ux)),
                )
            )
    return tuple(people)
