"""Ray / height-field intersection (picking a point on the terrain).

A ray ``origin + t * direction`` is marched across the elevation map in steps
of half a cell; the first sample below the surface brackets the hit, which is
refined by linear interpolation of the signed height difference (the classic
ray-marching scheme of height-field rendering, e.g. Musgrave's "Grid Tracing",
1988).  Unknown cells (NaN) are transparent.  When the ray misses the known
surface the hit falls back to the horizontal plane ``z = fallback_z``.
"""

from __future__ import annotations

import numpy as np


def ray_heightfield_intersection(emap, origin, direction, *, fallback_z: float | None = 0.0,
                                 max_distance_m: float = 200.0):
    """First intersection of a ray with the known elevation surface.

    Parameters
    ----------
    emap : ElevationMap
        Uses ``emap.geometry`` and ``emap.height`` (float32 (H, W), NaN unknown).
    origin, direction : array_like (3,)
        Ray in world metres; ``direction`` need not be unit length.
    fallback_z : float or None
        Height of the plane hit when the surface is missed; None for no fallback.
    max_distance_m : float
        Longest ray length searched.

    Returns
    -------
    (point, on_surface) : (ndarray (3,) float64, bool) or None
        The hit point and whether it lies on the map (False: on the fallback
        plane); None when neither is hit.
    """
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    n = np.linalg.norm(d)
    if not n > 0 or not np.all(np.isfinite(o)) or not np.all(np.isfinite(d)):
        return None
    d = d / n
    geo = emap.geometry
    h = np.asarray(emap.height)
    if h.size and np.isfinite(h).any():
        x0, x1, y0, y1 = geo.extent
        # clip the ray to the map's box (slab method) to bound the march
        lo, hi = 0.0, max_distance_m
        for axis, (a, b) in enumerate(((x0, x1), (y0, y1))):
            if abs(d[axis]) < 1e-12:
                if not a <= o[axis] <= b:
                    lo, hi = 1.0, 0.0
            else:
                t1, t2 = sorted(((a - o[axis]) / d[axis], (b - o[axis]) / d[axis]))
                lo, hi = max(lo, t1), min(hi, t2)
        if hi > lo:
            step = 0.5 * geo.resolution_m
            t = np.arange(lo, hi + step, step)
            p = o[None, :] + t[:, None] * d[None, :]
            i, j = geo.world_to_index(p[:, :2])
            inside = geo.contains(i, j)
            z = np.full(len(t), np.nan)
            z[inside] = h[i[inside], j[inside]]
            diff = p[:, 2] - z                     # > 0 above the surface
            below = np.isfinite(diff) & (diff <= 0)
            if below.any():
                k = int(np.argmax(below))
                if k > 0 and np.isfinite(diff[k - 1]) and diff[k - 1] > 0:
                    f = diff[k - 1] / (diff[k - 1] - diff[k])
                    tt = t[k - 1] + f * (t[k] - t[k - 1])
                else:
                    tt = t[k]
                return o + tt * d, True
    if fallback_z is None:
        return None
    p = ray_plane_z(o, d, fallback_z)
    return None if p is None else (p, False)


def ray_plane_z(origin, direction, z: float):
    """Where a ray meets the horizontal plane at height ``z`` (ndarray (3,)), or None (parallel, or behind)."""
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    if abs(d[2]) < 1e-12:
        return None
    tt = (float(z) - o[2]) / d[2]
    return None if tt < 0 else o + tt * d
