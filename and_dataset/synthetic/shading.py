"""Colours of the rays' hits: procedural textures (paving, facades), a person's photo on the
people's heads and shoulders (``face_texture``), Lambert shading under the scene's sun,
and the sky gradient."""

from __future__ import annotations

import numpy as np

from and_dataset.synthetic.face_texture import head_color, head_frame, shading_factor, torso_color
from and_dataset.synthetic.primitives import GROUND_ID, SKY_ID, Primitives
from and_dataset.synthetic.scene import BENCH, BODY, FACADE, KERB, PLANTER, Scene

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
    """Checkerboard paving on the walkway; asphalt with a zebra crossing on the roads (the
    junctions layout: grey setts)."""
    opts = scene.options
    if opts.layout == "junctions":
        return setts_color(x, y)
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


def setts_color(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Blue-grey setts 0.3 x 0.15 m in running bond, dark joints (the junctions layout)."""
    row = np.floor(y / np.float32(0.15))
    u = x / np.float32(0.3) + 0.5 * (row % 2)
    col = np.floor(u)
    joint = (_frac(u) < 0.07) | (_frac(y / np.float32(0.15)) < 0.12)
    tone = 0.5 + 0.16 * (_hash(col, row, 5) - 0.5) + 0.04 * (_hash(x * 40, y * 40, 9) - 0.5)
    tone = np.where(joint, np.float32(0.3), tone).astype(np.float32)
    return tone[:, None] * np.array([0.92, 0.95, 1.0], dtype=np.float32)


def terrace_color(a, z, color, seed):
    """A narrow town-house front (the junctions layout): 1.6 m bays of tall windows with
    sills, a string course at every 3 m storey, a dark plinth and doors at street level."""
    bay, storey = np.float32(1.6), np.float32(3.0)
    ib, iz = np.floor(a / bay), np.floor(z / storey)
    ua, uz = a - ib * bay, z - iz * storey
    course = 0.88 + 0.12 * _hash(np.floor(a * np.float32(1 / 0.24)), np.floor(z * 12.5), seed)
    rgb = color * course[:, None]
    win = (iz > 0) & (ua > 0.4) & (ua < 1.2) & (uz > 0.7) & (uz < 2.5)
    sill = (iz > 0) & (ua > 0.3) & (ua < 1.3) & (uz > 0.55) & (uz <= 0.7)
    door = (iz == 0) & (_hash(ib, seed, 21) < 0.3) & (ua > 0.35) & (ua < 1.25) & (z < 2.3)
    shop = (iz == 0) & ~door & (ua > 0.25) & (ua < 1.35) & (z > 0.8) & (z < 2.4)
    rgb[(uz < 0.18) & (iz > 0)] *= np.float32(0.7)
    rgb[sill] = 0.85
    rgb[z < 0.5] = color[z < 0.5] * np.float32(0.45)
    glass = np.flatnonzero(win | shop)
    tone = 0.1 + 0.22 * _hash(ib[glass], iz[glass], seed[glass] + 3)
    rgb[glass] = tone[:, None] * np.array([0.85, 0.9, 1.05], dtype=np.float32)
    rgb[door] = color[door] * np.float32(0.3) + np.float32(0.05)
    return rgb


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
    pixel_rad: float | None = None,
) -> np.ndarray:
    """Colour (R, 3) float32 in [0, 1] of each ray's hit (rays ``d`` (3, R)); Lambert +
    ambient, sky gradient. ``pixel_rad``, the angle a ray stands for, filters the face
    photo for the distance (None: the full-size photo)."""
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
            style = terrace_color if scene.options.layout == "junctions" else facade_color
            rgb[m] = style(a[m], z[m], color[m], seed[m])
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
            # The photo's neck, collar and shoulders on the front (face_texture).
            heading = prims.ell_yaw[person]
            cs, sn = np.cos(heading).astype(np.float32), np.sin(heading).astype(np.float32)
            bx, by = rx[m], ry[m]
            rgb[m], photo_w = torso_color(
                rgb[m],
                -sn * bx + cs * by,
                (cs * bx + sn * by) / prims.cyl_r[k[m]].astype(np.float32),
                z[m] - prims.ell_center[person, 2].astype(np.float32),
                prims.ell_skin[person].astype(np.float32),
                color[m],
                person,
                None if pixel_rad is None else t[c][m] * np.float32(pixel_rad),
            )
        lam = _lambert(cos_sun)
        if m.any():
            lam[m] = shading_factor(lam[m], photo_w)
        out[c] = rgb * lam[:, None]

    e = np.flatnonzero(pid >= n_box + n_cyl)
    if len(e):
        k = pid[e] - n_box - n_cyl
        p = np.stack(hit_points(e), 1).astype(np.float64)
        local, q, normal = head_frame(prims, k, p)
        footprint = None if pixel_rad is None else t[e] * np.float32(pixel_rad)
        rgb, photo_w = head_color(
            local,
            q,
            prims.ell_skin[k].astype(np.float32),
            prims.ell_hair[k].astype(np.float32),
            prims.ell_person[k],
            footprint,
        )
        lam = shading_factor(_lambert(normal @ sun), photo_w)
        out[e] = rgb.astype(np.float32) * lam[:, None]
    return out
