"""Ray casting of the synthetic scene through an Aria Fisheye624 RGB calibration.

Rays are cast in closed form against a ground plane, boxes, vertical cylinders and
ellipsoids, vectorised over pixels. Pixels are grouped in 16x16 tiles; a primitive is only
tested against the rays of the tiles whose cone meets its bounding sphere, so the cost
follows the area each primitive covers. Images are in the sensor orientation of the
calibration (Aria RGB frames are stored rotated; ingest turns them upright).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from and_dataset.geometry.camera import Fisheye624
from and_dataset.sources.synthetic_devices import ARIA_RGB_FACTORY, rgb_calibration  # noqa: F401
from and_dataset.sources.synthetic_scene import (
    BENCH,
    BODY,
    FACADE,
    KERB,
    PLANTER,
    Person,
    Scene,
)

GROUND_ID = -2
SKY_ID = -1


def fisheye_from_dict(calib: dict) -> Fisheye624:
    return Fisheye624(
        params=np.asarray(calib["params"], dtype=np.float64),
        width=int(calib["width"]),
        height=int(calib["height"]),
        valid_radius=calib["valid_radius"],
        max_solid_angle=float(calib["max_solid_angle"]),
    )


# --- hashing and textures ----------------------------------------------------------------


_HASH_MUL = tuple(np.uint32(m) for m in (0x85EBCA6B, 0xC2B2AE35, 0x27D4EB2F, 0x165667B1))


def _hash(*ints: np.ndarray) -> np.ndarray:
    """A deterministic hash of integer-valued arrays to float32 in [0, 1)."""
    h = np.uint32(0x9E3779B9)
    for k, a in enumerate(ints):
        h = h + np.asarray(a).astype(np.int32).view(np.uint32) * _HASH_MUL[k % 4]
    for mul in (np.uint32(0x2C1B3C6D), np.uint32(0x297A2D39)):
        h = (h ^ (h >> np.uint32(15))) * mul
    h = h ^ (h >> np.uint32(13))
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


def _frac(x):
    return x - np.floor(x)


def ground_color(scene: Scene, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Checkerboard paving on the walkway; asphalt with a zebra crossing on the roads."""
    opts = scene.options
    rgb = np.empty((len(x), 3), dtype=np.float32)
    on_road = np.zeros(x.shape, dtype=bool)
    for x0, x1 in scene.roads:
        on_road |= (x >= x0) & (x < x1)
    walk = np.flatnonzero(~on_road)
    xw, yw = x[walk], y[walk]
    inv_tile = np.float32(1.0 / opts.tile_m)
    i, j = np.floor(xw * inv_tile), np.floor(yw * inv_tile)
    light = ((i + j) % 2) == 0
    tone = np.where(light, np.float32(0.74), np.float32(0.42)) + 0.05 * (_hash(i, j, 7) - 0.5)
    tone += 0.05 * (_hash(np.floor(xw * 25), np.floor(yw * 25), 3) - 0.5)  # 4 cm grain
    rgb[walk] = tone[:, None] * np.array([1.0, 0.96, 0.88], dtype=np.float32)
    road = np.flatnonzero(on_road)
    if len(road):
        xr, yr = x[road], y[road]
        value = 0.2 + 0.06 * _hash(np.floor(xr * 20), np.floor(yr * 20), 11)  # asphalt
        half = opts.zebra_width_m / 2
        for x0, x1 in scene.roads:
            stripe = _frac(xr - x0 - 0.5) < 0.5  # 0.5 m stripes, 1 m apart
            zebra = stripe & (np.abs(yr) < half) & (xr > x0 + 0.5) & (xr < x1 - 0.5)
            value[zebra] = 0.92
        rgb[road] = value[:, None] * np.array([0.95, 0.95, 1.0], dtype=np.float32)
    return rgb


def facade_color(a, z, color, seed):
    """A building front: storeys of windows, a shop front at street level, panel variation."""
    bay, storey = np.float32(2.2), np.float32(3.2)
    ib, iz = np.floor(a / bay), np.floor(z / storey)
    ua, uz = a - ib * bay, z - iz * storey
    panel = 0.9 + 0.15 * _hash(np.floor(a * np.float32(1 / 0.55)), np.floor(z * 2.5), seed)
    rgb = color * panel[:, None]
    ground_floor = iz == 0
    upper = ~ground_floor
    win = upper & (ua > 0.45) & (ua < 1.75) & (uz > 0.9) & (uz < 2.5)
    shop = ground_floor & (ua > 0.15) & (ua < 2.05) & (uz > 0.35) & (uz < 2.7)
    frame = upper & ~win & (ua > 0.35) & (ua < 1.85) & (uz > 0.8) & (uz < 2.6)
    rgb[frame] = 0.9
    glass = np.flatnonzero(win | shop)
    tone = 0.12 + 0.25 * _hash(ib[glass], iz[glass], seed[glass] + 1)
    rgb[glass] = tone[:, None] * np.array([0.8, 0.9, 1.1], dtype=np.float32)
    rgb[shop & (np.abs(ua - 1.1) < 0.04)] = 0.15  # mullions
    return rgb


def face_color(q: np.ndarray, skin, hair) -> np.ndarray:
    """A face-like head texture; ``q`` are unit-sphere coordinates, +X = where the face looks."""
    az = np.arctan2(q[:, 1], q[:, 0])
    el = np.arcsin(np.clip(q[:, 2], -1, 1))
    rgb = skin.copy()
    is_hair = (el > 0.5) | ((np.abs(az) > 1.45) & (el > -0.35)) | (np.abs(az) > 2.0)
    for side in (-1.0, 1.0):
        dx, dy = (az - side * 0.42) / 0.16, (el - 0.12) / 0.08
        eye = dx * dx + dy * dy < 1.0
        pupil = ((az - side * 0.42) / 0.07) ** 2 + ((el - 0.12) / 0.07) ** 2 < 1.0
        brow = (np.abs(az - side * 0.42) < 0.2) & (np.abs(el - 0.3) < 0.035)
        rgb = np.where(eye[:, None], np.float32(0.95), rgb)
        rgb = np.where(pupil[:, None], np.float32(0.08), rgb)
        rgb = np.where(brow[:, None], hair, rgb)
    nose = (np.abs(az) < 0.09) & (el > -0.18) & (el < 0.08)
    mouth = (np.abs(az) < 0.3) & (np.abs(el + 0.36) < 0.05)
    rgb = np.where(nose[:, None], skin * 0.75, rgb)
    rgb = np.where(mouth[:, None], np.array([0.55, 0.12, 0.12], dtype=np.float32), rgb)
    return np.where(is_hair[:, None], hair, rgb)


# --- the per-frame primitive set ---------------------------------------------------------


@dataclass(frozen=True)
class Primitives:
    """Everything rays can hit at one instant, in world coordinates."""

    box_lo: np.ndarray  # (B, 3)
    box_hi: np.ndarray
    box_material: np.ndarray
    box_color: np.ndarray
    box_seed: np.ndarray
    cyl_xy: np.ndarray  # (C, 2)
    cyl_r: np.ndarray
    cyl_z0: np.ndarray
    cyl_z1: np.ndarray
    cyl_material: np.ndarray
    cyl_color: np.ndarray  # (C, 3) for people: shirt colour
    cyl_color2: np.ndarray  # (C, 3) for people: trousers colour
    cyl_seed: np.ndarray
    cyl_person: np.ndarray  # (C,) person index or -1
    ell_center: np.ndarray  # (E, 3)
    ell_radii: np.ndarray  # (E, 3)
    ell_yaw: np.ndarray  # (E,)
    ell_skin: np.ndarray
    ell_hair: np.ndarray
    ell_person: np.ndarray  # (E,)

    @property
    def counts(self) -> tuple[int, int, int]:
        return len(self.box_lo), len(self.cyl_xy), len(self.ell_center)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo (P, 3), hi (P, 3)) in id order: boxes, cylinders, ellipsoids."""
        r = self.cyl_r[:, None]
        c_lo = np.concatenate([self.cyl_xy - r, self.cyl_z0[:, None]], axis=1)
        c_hi = np.concatenate([self.cyl_xy + r, self.cyl_z1[:, None]], axis=1)
        e_r = self.ell_radii.max(axis=1, keepdims=True) if len(self.ell_radii) else np.zeros((0, 1))
        return (
            np.concatenate([self.box_lo, c_lo, self.ell_center - e_r]).reshape(-1, 3),
            np.concatenate([self.box_hi, c_hi, self.ell_center + e_r]).reshape(-1, 3),
        )


def view_cones(lo: np.ndarray, hi: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A cone from ``origin`` (axis (P, 3), half-angle (P,)) holding each box: the cone about
    the mean corner direction through the farthest corner direction holds the corners' convex
    hull while it is narrower than a half space; boxes around the origin get pi."""
    corners = (
        np.stack(
            [
                np.stack([a[:, 0], b[:, 1], c[:, 2]], 1)
                for a in (lo, hi)
                for b in (lo, hi)
                for c in (lo, hi)
            ],
            axis=1,
        )
        - origin
    )  # (P, 8, 3)
    dirs = corners / np.maximum(np.linalg.norm(corners, axis=2, keepdims=True), 1e-9)
    axis = dirs.sum(axis=1)
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-9)
    half = np.arccos(np.clip(np.einsum("pkc,pc->pk", dirs, axis).min(axis=1), -1, 1))
    inside = np.all((origin >= lo - 0.05) & (origin <= hi + 0.05), axis=1)
    half[inside | (half > np.radians(85))] = np.pi
    return axis, half


@dataclass(frozen=True)
class PeopleState:
    """People at one instant."""

    xy: np.ndarray  # (P, 2)
    heading: np.ndarray  # (P,)
    bob: np.ndarray  # (P,) vertical offset of the body top and head, m
    head_center: np.ndarray  # (P, 3) world


def people_state(people: tuple[Person, ...], t: float) -> PeopleState:
    n = len(people)
    xy, heading, bob, head = np.zeros((n, 2)), np.zeros(n), np.zeros(n), np.zeros((n, 3))
    for j, p in enumerate(people):
        pxy, ph, ps = p.state(np.array([t]))
        xy[j], heading[j] = pxy[0], ph[0]
        bob[j] = 0.02 * np.cos(2 * np.pi * 1.8 * t + p.person_id) * (ps[0] > 0)
        head[j] = (xy[j, 0], xy[j, 1], p.head_z + bob[j])
    return PeopleState(xy=xy, heading=heading, bob=bob, head_center=head)


def primitives_at(scene: Scene, state: PeopleState) -> Primitives:
    """Static scene plus the people (body cylinder, head ellipsoid) at ``state``."""
    b, c, people = scene.boxes, scene.cylinders, scene.people
    n = len(people)
    body_r = np.array([p.radius for p in people]).reshape(n)
    body_top = np.array([p.body_top for p in people]).reshape(n) + state.bob
    shirts = np.array([p.shirt for p in people]).reshape(n, 3)
    trousers = np.array([p.trousers for p in people]).reshape(n, 3)
    return Primitives(
        box_lo=b.lo,
        box_hi=b.hi,
        box_material=b.material,
        box_color=b.color,
        box_seed=b.seed,
        cyl_xy=np.concatenate([c.xy, state.xy]),
        cyl_r=np.concatenate([c.radius, body_r]),
        cyl_z0=np.concatenate([c.z0, np.zeros(n)]),
        cyl_z1=np.concatenate([c.z1, body_top]),
        cyl_material=np.concatenate([c.material, np.full(n, BODY)]),
        cyl_color=np.concatenate([c.color, shirts]),
        cyl_color2=np.concatenate([c.color, trousers]),
        cyl_seed=np.concatenate([c.seed, np.arange(n)]),
        cyl_person=np.concatenate([np.full(len(c.xy), -1), np.arange(n)]),
        ell_center=state.head_center.reshape(n, 3),
        ell_radii=np.tile(np.array(Person.HEAD_RADII), (n, 1)),
        ell_yaw=state.heading,
        ell_skin=np.array([p.skin for p in people]).reshape(n, 3),
        ell_hair=np.array([p.hair for p in people]).reshape(n, 3),
        ell_person=np.arange(n),
    )


# --- intersections (origin at the camera: parameters are camera-relative) ---------------
# Rays are given as separate float32 columns (dx, dy, dz): elementwise ops on contiguous
# columns are several times faster than reductions over a short axis.


def _hit_box(dx, dy, dz, ix, iy, iz, lo, hi):
    ax, bx = lo[0] * ix, hi[0] * ix
    ay, by = lo[1] * iy, hi[1] * iy
    az, bz = lo[2] * iz, hi[2] * iz
    tmin = np.maximum(np.maximum(np.minimum(ax, bx), np.minimum(ay, by)), np.minimum(az, bz))
    tmax = np.minimum(np.minimum(np.maximum(ax, bx), np.maximum(ay, by)), np.maximum(az, bz))
    return np.where((tmax >= tmin) & (tmin > 1e-4), tmin, np.inf)


def _hit_cylinder(dx, dy, dz, cxy, r, z0, z1):
    dc = dx * cxy[0] + dy * cxy[1]
    a = dx * dx + dy * dy
    disc = dc * dc - a * (cxy[0] * cxy[0] + cxy[1] * cxy[1] - r * r)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (dc - np.sqrt(disc)) / a
        z = t * dz
        side = (disc >= 0) & (t > 1e-4) & (z >= z0) & (z <= z1)
        t_cap = z1 / dz
        px, py = t_cap * dx - cxy[0], t_cap * dy - cxy[1]
        cap = (t_cap > 1e-4) & (px * px + py * py <= r * r)
    return np.minimum(np.where(side, t, np.inf), np.where(cap, t_cap, np.inf))


def _hit_ellipsoid(dx, dy, dz, center, radii, yaw):
    c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
    ux, uy, uz = (c * dx + s * dy) / radii[0], (-s * dx + c * dy) / radii[1], dz / radii[2]
    ol = np.array([-(c * center[0] + s * center[1]), s * center[0] - c * center[1], -center[2]])
    ol = (ol / radii).astype(np.float32)
    A = ux * ux + uy * uy + uz * uz
    B = ux * ol[0] + uy * ol[1] + uz * ol[2]
    C = np.float32(ol @ ol - 1.0)
    disc = B * B - A * C
    with np.errstate(invalid="ignore"):
        t = (-B - np.sqrt(disc)) / A
    return np.where((disc >= 0) & (t > 1e-4), t, np.inf)


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenated aranges [s, s + c) for each (s, c)."""
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.cumsum(counts) - counts
    return np.arange(total) + np.repeat(starts - offsets, counts)


def cast(prims: Primitives, origin: np.ndarray, d: np.ndarray, candidates=None):
    """Nearest hit along rays ``origin + t d`` (d (3, R) unit, world). Returns t (R,) and the
    primitive id (R,): boxes, then cylinders, then ellipsoids, ``GROUND_ID`` or ``SKY_ID``.

    ``candidates(k)`` may return the ray indices primitive k can hit (culling); default all.
    """
    n_box, n_cyl, _ = prims.counts
    dx, dy, dz = (np.ascontiguousarray(d[i], dtype=np.float32) for i in range(3))
    t_best = np.full(len(dx), np.inf, dtype=np.float32)
    pid = np.full(len(dx), SKY_ID, dtype=np.int64)
    down = dz < 0
    t_best[down] = np.float32(-origin[2]) / dz[down]
    pid[down] = GROUND_ID
    with np.errstate(divide="ignore"):
        ix, iy, iz = np.float32(1) / dx, np.float32(1) / dy, np.float32(1) / dz
    lo = (prims.box_lo - origin).astype(np.float32)
    hi = (prims.box_hi - origin).astype(np.float32)
    cxy = (prims.cyl_xy - origin[:2]).astype(np.float32)
    cz0 = (prims.cyl_z0 - origin[2]).astype(np.float32)
    cz1 = (prims.cyl_z1 - origin[2]).astype(np.float32)
    cr = prims.cyl_r.astype(np.float32)
    ec = prims.ell_center - origin
    er = prims.ell_radii.astype(np.float32)
    for k in range(sum(prims.counts)):
        idx = None if candidates is None else candidates(k)
        if idx is not None and len(idx) == 0:
            continue
        if idx is None:
            kx, ky, kz, tb = dx, dy, dz, t_best
        else:
            kx, ky, kz, tb = dx[idx], dy[idx], dz[idx], t_best[idx]
        if k < n_box:
            with np.errstate(invalid="ignore"):
                t = _hit_box(
                    kx,
                    ky,
                    kz,
                    *((ix, iy, iz) if idx is None else (ix[idx], iy[idx], iz[idx])),
                    lo[k],
                    hi[k],
                )
        elif k < n_box + n_cyl:
            c = k - n_box
            t = _hit_cylinder(kx, ky, kz, cxy[c], cr[c], cz0[c], cz1[c])
        else:
            e = k - n_box - n_cyl
            t = _hit_ellipsoid(kx, ky, kz, ec[e], er[e], prims.ell_yaw[e])
        closer = t < tb
        if closer.any():
            sel = np.flatnonzero(closer) if idx is None else idx[closer]
            t_best[sel] = t[closer]
            pid[sel] = k
    return t_best, pid


def cast_culled(prims: Primitives, origin: np.ndarray, d: np.ndarray):
    """``cast`` for any set of rays (3, R), each primitive tested only against the rays that
    point into its bounding cone."""
    axis, half = view_cones(*prims.bounds(), origin)
    inside = (axis.astype(np.float32) @ d) >= np.cos(half).astype(np.float32)[:, None]  # (P, R)
    return cast(prims, origin, d, lambda k: np.flatnonzero(inside[k]))


# --- shading --------------------------------------------------------------------------------

_SKY_LOW = np.array([0.85, 0.9, 0.97], np.float32)
_SKY_HIGH = np.array([0.35, 0.55, 0.9], np.float32)


def _lambert(cos_sun):
    return np.float32(0.55) + np.float32(0.45) * np.clip(cos_sun, 0, 1).astype(np.float32)


def shade(
    scene: Scene,
    prims: Primitives,
    origin: np.ndarray,
    d: np.ndarray,
    t: np.ndarray,
    pid: np.ndarray,
) -> np.ndarray:
    """Colour (R, 3) float32 in [0, 1] of each ray's hit (rays ``d`` (3, R)); Lambert +
    ambient, sky gradient."""
    n_box, n_cyl, _ = prims.counts
    out = np.empty((d.shape[1], 3), dtype=np.float32)
    sun = scene.sun_dir.astype(np.float32)
    o = origin.astype(np.float32)

    def hit_points(sel):
        ts = t[sel]
        return tuple(o[i] + ts * d[i][sel] for i in range(3))

    sky = np.flatnonzero(pid == SKY_ID)
    elev = np.clip(d[2][sky], 0, 1)[:, None]
    out[sky] = (1 - elev) * _SKY_LOW + elev * _SKY_HIGH

    g = np.flatnonzero(pid == GROUND_ID)
    if len(g):
        x, y, _ = hit_points(g)
        out[g] = ground_color(scene, x, y) * _lambert(sun[2])

    b = np.flatnonzero((pid >= 0) & (pid < n_box))
    if len(b):
        k = pid[b]
        x, y, z = hit_points(b)
        # The face hit: the axis where the point is farthest out of the box's centre,
        # relative to the box's half size.
        centre = ((prims.box_lo + prims.box_hi) / 2).astype(np.float32)
        inv_half = (2.0 / np.maximum(prims.box_hi - prims.box_lo, 1e-6)).astype(np.float32)
        qx = (x - centre[:, 0][k]) * inv_half[:, 0][k]
        qy = (y - centre[:, 1][k]) * inv_half[:, 1][k]
        qz = (z - centre[:, 2][k]) * inv_half[:, 2][k]
        ax, ay, az = np.abs(qx), np.abs(qy), np.abs(qz)
        axis = np.where(ax >= ay, np.where(ax >= az, 0, 2), np.where(ay >= az, 1, 2))
        q_axis = np.where(axis == 0, qx, np.where(axis == 1, qy, qz))
        cos_sun = np.where(q_axis < 0, -sun[axis], sun[axis])
        # Texture coordinate along the face: x on +-Y faces, y on +-X faces.
        a = np.where(axis == 1, x, y)
        mat = prims.box_material[k]
        color = prims.box_color.astype(np.float32)[k]
        seed = prims.box_seed[k]
        rgb = color * (0.92 + 0.12 * _hash(np.floor(a / 0.3), np.floor(z / 0.3), seed))[:, None]
        m = mat == FACADE
        if m.any():
            rgb[m] = facade_color(a[m], z[m], color[m], seed[m])
        m = mat == KERB
        if m.any():
            joint = _frac(a[m] / 1.0) < 0.04
            rgb[m] = np.where(joint[:, None], np.float32(0.45), color[m])
        m = mat == BENCH
        if m.any():
            slat = _frac(np.where(axis[m] == 2, y[m], z[m]) / 0.11) < 0.78
            rgb[m] = color[m] * np.where(slat, 1.0, 0.45).astype(np.float32)[:, None]
        m = mat == PLANTER
        if m.any():
            top = axis[m] == 2
            leaf = _hash(np.floor(x[m] / 0.06), np.floor(y[m] / 0.06), seed[m])
            plant = np.stack([0.12 + 0.2 * leaf, 0.3 + 0.35 * leaf, 0.08 + 0.1 * leaf], 1)
            band = _frac(z[m] / 0.25) < 0.5
            side = color[m] * np.where(band, 1.0, 0.8).astype(np.float32)[:, None]
            rgb[m] = np.where(top[:, None], plant, side)
        out[b] = rgb * _lambert(cos_sun)[:, None]

    c = np.flatnonzero((pid >= n_box) & (pid < n_box + n_cyl))
    if len(c):
        k = pid[c] - n_box
        x, y, z = hit_points(c)
        rx = x - prims.cyl_xy[k, 0].astype(np.float32)
        ry = y - prims.cyl_xy[k, 1].astype(np.float32)
        top = np.abs(z - prims.cyl_z1[k]) < 1e-3
        rn = np.maximum(np.sqrt(rx * rx + ry * ry), np.float32(1e-9))
        cos_sun = np.where(top, sun[2], (rx * sun[0] + ry * sun[1]) / rn)
        ang = np.arctan2(ry, rx)
        mat = prims.cyl_material[k]
        color = prims.cyl_color[k].astype(np.float32)
        band = _frac(z / 0.5) < 0.5
        sector = np.floor((ang + np.pi) / (np.pi / 4))
        vary = 0.9 + 0.2 * _hash(sector, np.floor(z / 0.5), prims.cyl_seed[k])
        rgb = color * (np.where(band, 1.0, 0.7) * vary).astype(np.float32)[:, None]
        m = mat == BODY
        if m.any():
            person = prims.cyl_person[k[m]]
            heights = np.array([pp.height for pp in scene.people])[person]
            legs = z[m] < 0.47 * heights
            stripe = _frac(z[m] / 0.12) < 0.35
            shirt = color[m] * np.where(stripe, 0.75, 1.0).astype(np.float32)[:, None]
            rgb[m] = np.where(legs[:, None], prims.cyl_color2[k[m]].astype(np.float32), shirt)
        out[c] = rgb * _lambert(cos_sun)[:, None]

    e = np.flatnonzero(pid >= n_box + n_cyl)
    if len(e):
        k = pid[e] - n_box - n_cyl
        p = np.stack(hit_points(e), 1).astype(np.float64)
        rel = p - prims.ell_center[k]
        yaw = prims.ell_yaw[k]
        cs, sn = np.cos(yaw), np.sin(yaw)
        local = np.stack(
            [cs * rel[:, 0] + sn * rel[:, 1], -sn * rel[:, 0] + cs * rel[:, 1], rel[:, 2]], 1
        )
        q = local / prims.ell_radii[k]
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        nl = local / prims.ell_radii[k] ** 2
        normal = np.stack(
            [cs * nl[:, 0] - sn * nl[:, 1], sn * nl[:, 0] + cs * nl[:, 1], nl[:, 2]], 1
        )
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        rgb = face_color(
            q, prims.ell_skin[k].astype(np.float32), prims.ell_hair[k].astype(np.float32)
        )
        out[e] = rgb.astype(np.float32) * _lambert(normal @ sun)[:, None]
    return out


# --- the fisheye renderer ------------------------------------------------------------------


@dataclass(frozen=True)
class SurfaceSamples:
    """Pixels picked for semidense points: where the camera sees static, textured surface."""

    origin: np.ndarray  # (3,) camera centre, world
    direction: np.ndarray  # (N, 3) unit rays, world
    depth: np.ndarray  # (N,) distance along the ray to the surface, m
    material: np.ndarray  # (N,) material id of the surface (-1: ground)


@dataclass(frozen=True)
class Rendered:
    image: np.ndarray  # (H, W, 3) uint8, sensor orientation
    person_pixels: np.ndarray  # (P,) pixels showing each person (body or head)
    head_pixels: np.ndarray  # (P,) pixels showing each person's head
    head_boxes: np.ndarray  # (P, 4) u0, v0, u1, v1 of the head's pixels (-1 where unseen)
    samples: SurfaceSamples | None = None


class FisheyeRenderer:
    """Renders a scene through a Fisheye624 camera; set up once, then per frame."""

    TILE = 16

    def __init__(self, camera: Fisheye624, antialias: int = 1):
        if antialias < 1:
            raise ValueError(f"antialias must be >= 1, got {antialias}")
        self.camera = camera
        self.antialias = antialias
        W, H = camera.width, camera.height
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        cu, cv = camera.params[1], camera.params[2]
        inside = np.ones((H, W), dtype=bool)
        if camera.valid_radius is not None:
            inside = (u - cu) ** 2 + (v - cv) ** 2 <= camera.valid_radius**2
        # Pixels sorted tile by tile so that a tile's rays are contiguous.
        ti = (v // self.TILE) * ((W + self.TILE - 1) // self.TILE) + (u // self.TILE)
        order = np.lexsort((np.arange(H * W), ti.ravel()))
        order = order[inside.ravel()[order]]
        self.pixel = order  # flat pixel index of each ray group
        # Semidense points are drawn from every other pixel in u and v (enough candidates).
        pu, pv = order % W, order // W
        self.sample_groups = np.flatnonzero((pu % 2 == 0) & (pv % 2 == 0))
        n_sub = antialias * antialias
        offs = (np.arange(antialias) + 0.5) / antialias - 0.5
        ou, ov = np.meshgrid(offs, offs)
        uv = np.stack([u.ravel()[order], v.ravel()[order]], 1)
        uv_sub = (uv[:, None, :] + np.stack([ou.ravel(), ov.ravel()], 1)[None]).reshape(-1, 2)
        rays = camera.unproject(uv_sub)
        angle = np.arctan2(np.linalg.norm(rays[:, :2], axis=1), rays[:, 2])
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        # Rays past the view cone see nothing (black), as the camera model rejects them.
        self.cone_ok = (angle <= camera.max_solid_angle).reshape(-1, n_sub).all(axis=1)
        self.rays_cam = np.ascontiguousarray(rays.T, dtype=np.float32)  # (3, R * n_sub)
        tile_of_ray = np.repeat(ti.ravel()[order], n_sub)
        rays = rays.astype(np.float32)
        tiles, starts, counts = np.unique(tile_of_ray, return_index=True, return_counts=True)
        self.tile_start, self.tile_count = starts, counts
        mean = np.add.reduceat(rays.astype(np.float64), starts, axis=0)
        mean /= np.linalg.norm(mean, axis=1, keepdims=True)
        cosang = np.sum(rays * np.repeat(mean, counts, axis=0), axis=1)
        spread = np.maximum.reduceat(np.arccos(np.clip(cosang, -1, 1)), starts)
        self.tile_dir_cam = mean
        self.tile_spread = spread + 1e-3

    def render(
        self,
        scene: Scene,
        world_T_camera: np.ndarray,
        t_s: float,
        n_samples: int = 0,
        rng: np.random.Generator | None = None,
        max_depth: float = 15.0,
    ) -> Rendered:
        """One frame at ``world_T_camera`` and walk time ``t_s``; with ``n_samples``, also
        pick that many pixels for semidense points (``rng`` draws them)."""
        state = people_state(scene.people, t_s)
        prims = primitives_at(scene, state)
        R, o = world_T_camera[:3, :3], world_T_camera[:3, 3]
        R32 = R.astype(np.float32)
        d = np.stack(
            [
                R32[i, 0] * self.rays_cam[0]
                + R32[i, 1] * self.rays_cam[1]
                + R32[i, 2] * self.rays_cam[2]
                for i in range(3)
            ]
        )  # (3, R)
        tile_dir = self.tile_dir_cam @ R.T
        axis, half = view_cones(*prims.bounds(), o)
        cos_to = axis @ tile_dir.T  # (P, T)
        limit = np.cos(np.minimum(half[:, None] + self.tile_spread[None, :], np.pi))
        touch = cos_to >= limit

        def candidates(k):
            sel = np.flatnonzero(touch[k])
            return _ranges(self.tile_start[sel], self.tile_count[sel])

        t, pid = cast(prims, o, d, candidates)
        rgb = shade(scene, prims, o, d, t, pid)
        n_sub = self.antialias**2
        if n_sub > 1:
            rgb = rgb.reshape(-1, n_sub, 3)
            rgb = sum(rgb[:, k] for k in range(1, n_sub)) + rgb[:, 0]
            rgb *= np.float32(1.0 / n_sub)
        rgb[~self.cone_ok] = 0.0
        W, H = self.camera.width, self.camera.height
        image = np.zeros((H * W, 3), dtype=np.uint8)
        image[self.pixel] = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
        # People in view: a pixel shows a person if its first sub-sample hits them.
        pid0 = pid.reshape(-1, n_sub)[:, 0]
        pid0 = np.where(self.cone_ok, pid0, SKY_ID)
        n_box, n_cyl, _ = prims.counts
        person = np.full(len(pid0), -1)
        is_cyl = (pid0 >= n_box) & (pid0 < n_box + n_cyl)
        person[is_cyl] = prims.cyl_person[pid0[is_cyl] - n_box]
        is_head = pid0 >= n_box + n_cyl
        person[is_head] = prims.ell_person[pid0[is_head] - n_box - n_cyl]
        n_people = len(scene.people)
        person_pixels = np.bincount(person[person >= 0], minlength=n_people)[:n_people]
        head_ids = np.where(is_head, person, -1)
        head_pixels = np.bincount(head_ids[head_ids >= 0], minlength=n_people)[:n_people]
        head_boxes = np.full((n_people, 4), -1, dtype=np.int64)
        if is_head.any():
            pix = self.pixel[is_head]
            hu, hv, hid = pix % W, pix // W, head_ids[is_head]
            for j in np.unique(hid):
                m = hid == j
                head_boxes[j] = (hu[m].min(), hv[m].min(), hu[m].max(), hv[m].max())
        samples = None
        if n_samples > 0:
            samples = self._surface_samples(prims, o, d, t, pid0, image, n_samples, rng, max_depth)
        return Rendered(image.reshape(H, W, 3), person_pixels, head_pixels, head_boxes, samples)

    def _surface_samples(self, prims, o, d, t, pid0, image, n, rng, max_depth) -> SurfaceSamples:
        """Semidense tracking keeps points where the image has contrast, and more of them
        near the camera (the fixture's implied distances, sqrt(dist_std / inv_dist_std),
        have a median of about 3 m): pixels are drawn with weight
        (0.02 + 6 * local contrast) / (1 + (depth / 4 m)^2), on static surfaces only."""
        W, H = self.camera.width, self.camera.height
        n_sub = self.antialias**2
        rgb = image.reshape(H, W, 3)
        lum = (rgb[..., 0].astype(np.float32) + rgb[..., 1] + rgb[..., 2]) * np.float32(1 / 765)
        grad = np.zeros_like(lum)
        grad[:, :-1] += np.abs(np.diff(lum, axis=1))
        grad[:-1, :] += np.abs(np.diff(lum, axis=0))
        groups = self.sample_groups
        contrast = grad.ravel()[self.pixel[groups]]
        depth = t[groups * n_sub]
        pid = pid0[groups]
        n_box, n_cyl, _ = prims.counts
        static = (pid == GROUND_ID) | ((pid >= 0) & (pid < n_box))
        cyl = (pid >= n_box) & (pid < n_box + n_cyl)
        static[cyl] = prims.cyl_person[pid[cyl] - n_box] < 0
        ok = static & self.cone_ok[groups] & (depth < max_depth)
        weight = np.where(ok, (0.02 + 6.0 * contrast) / (1.0 + (depth / 4.0) ** 2), 0.0)
        n = min(n, int(np.count_nonzero(weight)))
        # Weighted sampling without replacement: the n smallest exponential(1) / weight.
        with np.errstate(divide="ignore"):
            keys = rng.exponential(size=len(weight)) / weight
        chosen = np.sort(np.argpartition(keys, n)[:n]) if n < len(keys) else np.flatnonzero(ok)
        pick = groups[chosen]
        depth = depth[chosen]
        ray = pick * n_sub
        direction = np.stack([d[0][ray], d[1][ray], d[2][ray]], 1).astype(np.float64)
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        material = np.full(len(pick), -1, dtype=np.int64)
        box = pid0[pick] >= 0
        ids = pid0[pick][box]
        material[box] = np.where(
            ids < n_box,
            prims.box_material[np.minimum(ids, n_box - 1)],
            prims.cyl_material[np.clip(ids - n_box, 0, max(n_cyl - 1, 0))],
        )
        return SurfaceSamples(o.copy(), direction, depth.astype(np.float64), material)
