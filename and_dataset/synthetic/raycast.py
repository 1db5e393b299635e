"""Closed-form ray casting against the ground plane, boxes, vertical cylinders and
ellipsoids, vectorised over rays (camera-relative parameters)."""

from __future__ import annotations

import numpy as np

from and_dataset.synthetic.primitives import GROUND_ID, SKY_ID, Primitives, view_cones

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


def index_ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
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
