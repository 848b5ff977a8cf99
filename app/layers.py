"""Turn pipeline values into drawable payloads (pure numpy; no viser here).

Nothing here decides anything about the terrain: it only converts what the
pipeline produced (grids, planes, polygons, paths) into images, vertex arrays
and line segments, and it is tested without a browser.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from app import colors


# ------------------------------------------------------------------ grids
def upscale_factor(shape, target_px: int = 1024, max_factor: int = 8) -> int:
    """Integer up-sampling so a grid's image is about ``target_px`` on its long side."""
    long = max(int(shape[0]), int(shape[1]), 1)
    return int(max(1, min(max_factor, target_px // long)))


def upscale(img: np.ndarray, f: int) -> np.ndarray:
    """Nearest-neighbour up-sampling by ``f`` (crisp cell edges under texture filtering)."""
    if f <= 1:
        return img
    return np.repeat(np.repeat(img, f, axis=0), f, axis=1)


def class_image(cls: np.ndarray, alpha: int = 255) -> np.ndarray:
    """RGBA uint8 (h, w, 4) of a class grid (unknown transparent), unscaled."""
    return colors.class_lut_rgba(alpha)[np.asarray(cls, dtype=np.uint8)]


def occupancy_image(occupied: np.ndarray, raw: np.ndarray, show_inflated: bool = True,
                    show_raw: bool = True, unknown: np.ndarray | None = None) -> np.ndarray:
    """RGBA uint8 (H, W, 4): raw occupied dark, inflation margin purple, unknown faint,
    free transparent."""
    occupied = np.asarray(occupied, bool)
    raw = np.asarray(raw, bool)
    img = np.zeros(occupied.shape + (4,), np.uint8)
    if show_inflated:
        img[occupied & ~raw] = colors.OCC_INFLATED_RGBA
    if show_raw:
        img[raw] = colors.OCC_RAW_RGBA
    if unknown is not None:
        img[np.asarray(unknown, bool) & raw] = colors.OCC_UNKNOWN_RGBA
    return img


def image_placement(geometry, z: float, origin=(0.0, 0.0)) -> dict:
    """Position (relative to the display ``origin``) and size that put an image's pixel [i, j]
    over grid cell [i, j].

    viser draws an image on the local xy plane with row 0 at local -y, which
    matches the grid convention (row 0 at the smallest y) with no rotation.
    """
    x0, x1, y0, y1 = geometry.extent
    return {"position": (0.5 * (x0 + x1) - origin[0], 0.5 * (y0 + y1) - origin[1], float(z)),
            "render_width": float(x1 - x0), "render_height": float(y1 - y0)}


# ------------------------------------------------------------ elevation
def height_range(height: np.ndarray, step: float = 0.25) -> tuple[float, float]:
    """Colour range of a height layer, rounded out to ``step`` so it rarely changes."""
    h = np.asarray(height)
    fin = h[np.isfinite(h)]
    if fin.size == 0:
        return (0.0, step)
    lo, hi = np.percentile(fin, [1, 99])
    lo = np.floor(lo / step) * step
    hi = np.ceil(hi / step) * step
    if hi <= lo:
        hi = lo + step
    return float(lo), float(hi)


def tile_keys(geometry, tile_cells: int) -> list[tuple[int, int, slice, slice]]:
    """World-anchored tiles covering a grid: (ti, tj, row slice, col slice).

    Tile (ti, tj) covers world cells ``[ti*T, (ti+1)*T]`` (one cell of overlap
    so neighbouring tile meshes meet), independent of the map's current
    origin, so a growing map keeps the keys of the tiles it already had.
    """
    T = int(tile_cells)
    r = geometry.resolution_m
    gi0 = int(round(geometry.origin_xy[1] / r))
    gj0 = int(round(geometry.origin_xy[0] / r))
    H, W = geometry.shape
    out = []
    if H == 0 or W == 0:
        return out
    for ti in range(gi0 // T, (gi0 + H - 1) // T + 1):
        for tj in range(gj0 // T, (gj0 + W - 1) // T + 1):
            i0 = max(ti * T - gi0, 0)
            i1 = min((ti + 1) * T - gi0 + 1, H)
            j0 = max(tj * T - gj0, 0)
            j1 = min((tj + 1) * T - gj0 + 1, W)
            if i1 > i0 and j1 > j0:
                out.append((ti, tj, slice(i0, i1), slice(j0, j1)))
    return out


def sub_map(emap, rows: slice, cols: slice, stride: int = 1):
    """The part of an ElevationMap (every 2-D layer) inside ``rows`` x ``cols``.

    ``stride`` > 1 keeps every stride-th cell (a coarser display mesh): the cells
    kept are those whose *global* index (the map origin in cells plus the local
    index) is a multiple of ``stride``, so neighbouring tiles still share their
    border vertices; the coarse geometry puts each kept cell's centre where it was.
    """
    from pipeline.grid import GridGeometry
    g = emap.geometry
    r = g.resolution_m
    s = max(int(stride), 1)
    if s > 1:
        gi0 = int(round(g.origin_xy[1] / r))
        gj0 = int(round(g.origin_xy[0] / r))
        rows = slice(rows.start + (-(gi0 + rows.start)) % s, rows.stop, s)
        cols = slice(cols.start + (-(gj0 + cols.start)) % s, cols.stop, s)
    n_i = len(range(rows.start, rows.stop, s))
    n_j = len(range(cols.start, cols.stop, s))
    off = 0.5 * r - 0.5 * s * r          # centre of kept cell k stays at the fine cell's centre
    geo = GridGeometry((g.origin_xy[0] + cols.start * r + off, g.origin_xy[1] + rows.start * r + off), s * r,
                       (n_i, n_j))
    changes = {"geometry": geo}
    for f in dataclasses.fields(emap):
        v = getattr(emap, f.name)
        if isinstance(v, np.ndarray) and v.ndim >= 2 and v.shape[:2] == g.shape:
            changes[f.name] = v[rows, cols]
    return dataclasses.replace(emap, **changes)


def tile_change(old: np.ndarray | None, new: np.ndarray, tol_m: float) -> float:
    """How much a tile changed since it was sent: 0 = not worth resending.

    Counts cells that became known or unknown, plus one when any height moved by
    more than ``tol_m`` metres; a tile never sent (``old`` None) scores its known cells.
    """
    kn = np.isfinite(new)
    if old is None or old.shape != new.shape:
        return float(kn.sum()) + 1.0
    ko = np.isfinite(old)
    flips = float(np.count_nonzero(kn != ko))
    both = kn & ko
    moved = bool(both.any() and np.max(np.abs(new[both] - old[both])) > tol_m)
    return flips + (1.0 if moved else 0.0)


def sample_grid(geometry, layer: np.ndarray, xy: np.ndarray, fill=np.nan) -> np.ndarray:
    """Nearest-cell lookup of a grid layer at world points (N, 2); ``fill`` outside."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    i, j = geometry.world_to_index(xy)
    ok = geometry.contains(i, j)
    out = np.full(len(xy), fill, dtype=np.float64)
    out[ok] = layer[i[ok], j[ok]]
    return out


def fill_z(emap) -> float:
    """Height given to unknown cells by :func:`drape`: the median known height (0 when none)."""
    fin = emap.height[np.isfinite(emap.height)]
    return float(np.median(fin)) if fin.size else 0.0


def drape(emap, xy: np.ndarray, lift: float = 0.03, default_z: float | None = None) -> np.ndarray:
    """World points (N, 3) on the known surface (+ ``lift``); unknown cells take ``default_z``
    (the median known height when None)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if emap is None:
        z = np.zeros(len(xy))
    else:
        z = sample_grid(emap.geometry, emap.height, xy)
        if default_z is None:
            default_z = fill_z(emap)
        # fill unknowns with the nearest known sample along the sequence, else the default
        z = np.where(np.isfinite(z), z, default_z)
    return np.column_stack([xy, z + lift])


def vertex_colors_by_height(vertices: np.ndarray, zmin: float, zmax: float) -> np.ndarray:
    """RGBA uint8 (N, 4) of mesh vertices coloured by their z."""
    rgb = colors.height_colors(vertices[:, 2], zmin, zmax)
    return np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)])


#: light direction for the baked shading of unlit meshes (from the upper left, as in relief maps)
LIGHT_DIR = np.array([-0.45, 0.35, 0.82]) / np.linalg.norm([-0.45, 0.35, 0.82])


def hillshade(rgba: np.ndarray, normals: np.ndarray, ambient: float = 0.55, linear: bool = True) -> np.ndarray:
    """Colours (N, 4) uint8 darkened by Lambert shading of unit ``normals`` (N, 3): relief stays
    visible on a mesh drawn without lights.  ``linear``: return linear-light values (glTF vertex
    colours are linear; the browser converts them back to sRGB), so unlit colours match the legend."""
    lam = np.clip(np.asarray(normals, np.float64) @ LIGHT_DIR, 0.0, 1.0)
    f = ambient + (1.0 - ambient) * lam
    c = np.asarray(rgba, np.float64)[:, :3] / 255.0
    if linear:
        c = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    out = np.asarray(rgba).copy()
    out[:, :3] = np.clip(np.round(c * f[:, None] * 255.0), 0, 255).astype(np.uint8)
    return out


def vertex_colors_by_class(vertices: np.ndarray, cb) -> np.ndarray:
    """RGBA uint8 (N, 4) of mesh vertices coloured by the chessboard class under them."""
    c = sample_grid(cb.geometry, cb.cls, vertices[:, :2], fill=0).astype(np.uint8)
    lut = colors.class_lut_rgba(255)
    out = lut[c].copy()
    out[c == 0] = (150, 150, 150, 255)
    return out


# ------------------------------------------------------------ chessboard
def chessboard_class_meshes(cb, lift: float = 0.02, inset: float = 0.06, origin=(0.0, 0.0)) -> dict:
    """One flat-coloured mesh per known class: ``{class: (vertices float32 (4N, 3), faces int32 (2N, 3))}``.

    Four plain meshes draw at once in the browser (no GLB to parse), each in its
    class colour (:data:`app.colors.CLASS_COLORS`); classes without cells map to
    empty arrays.  Vertices are relative to the display ``origin`` (world x, y), subtracted
    before the float32 cast.
    """
    cls = np.asarray(cb.cls)
    out = {}
    for c in (1, 2, 3, 4):
        ii, jj = np.nonzero(cls == c)
        out[c] = _cell_quads(cb, ii, jj, lift, inset, origin)
    return out


def _cell_quads(cb, ii, jj, lift, inset, origin=(0.0, 0.0)):
    n = len(ii)
    if n == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
    g = cb.geometry
    s = g.resolution_m
    d = inset * s
    x0 = g.origin_xy[0] + jj * s + d
    y0 = g.origin_xy[1] + ii * s + d
    e = s - 2 * d
    cx = np.stack([x0, x0 + e, x0 + e, x0], axis=1)           # (n, 4) corners counter-clockwise
    cy = np.stack([y0, y0, y0 + e, y0 + e], axis=1)
    plane = np.asarray(cb.plane, dtype=np.float64)[ii, jj]    # (n, 3): z = a x + b y + c
    cz = plane[:, 0:1] * cx + plane[:, 1:2] * cy + plane[:, 2:3]
    bad = ~np.isfinite(cz)
    if bad.any():
        cz[bad] = np.nanmean(cz) if np.isfinite(cz).any() else 0.0
    verts = np.stack([cx - origin[0], cy - origin[1], cz + lift], axis=2).reshape(-1, 3).astype(np.float32)
    base = (np.arange(n) * 4)[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=0).astype(np.int32)
    return verts, faces


# ------------------------------------------------------------ decomposition
def _get(obj, *names, default=None):
    for n in names:
        if isinstance(obj, dict) and n in obj:
            return obj[n]
        if hasattr(obj, n):
            return getattr(obj, n)
    return default


def cell_polygons(decomp) -> list[np.ndarray]:
    """Each convex cell's polygon, float (K, 2) world x, y."""
    if hasattr(decomp, "polygons") and callable(decomp.polygons):
        return list(np.asarray(decomp.polygons(), dtype=np.float64).reshape(-1, 4, 2))
    out = []
    for c in _get(decomp, "cells", default=[]) or []:
        poly = _get(c, "polygon", "vertices", "corners", default=c)
        poly = np.asarray(poly, dtype=np.float64)
        if poly.ndim == 2 and poly.shape[1] >= 2 and len(poly) >= 3:
            out.append(poly[:, :2])
    return out


def polygon_segments(polys: list[np.ndarray], step: float | None = 0.1) -> np.ndarray:
    """Closed outlines as 2-D segments (N, 2, 2), edges split every ``step`` metres."""
    if polys and all(len(p) == 4 for p in polys):        # vectorised path (trapezoids)
        P = np.asarray(polys, dtype=np.float64)
        a = P.reshape(-1, 2)
        b = np.roll(P, -1, axis=1).reshape(-1, 2)
        L = np.linalg.norm(b - a, axis=1)
        keep = L > 1e-9                                   # degenerate edges (triangles) draw nothing
        a, b, L = a[keep], b[keep], L[keep]
        if not step:
            return np.stack([a, b], axis=1)
        k = np.clip(np.ceil(L / step), 1, 16).astype(int)  # pieces per edge, by its own length
        idx = np.repeat(np.arange(len(a)), k)
        off = np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k)
        d = (b - a)[idx]
        p0 = a[idx] + (off / k[idx])[:, None] * d
        p1 = a[idx] + ((off + 1) / k[idx])[:, None] * d
        return np.stack([p0, p1], axis=1)
    segs = []
    for p in polys:
        a = p
        b = np.roll(p, -1, axis=0)
        if step:
            L = np.linalg.norm(b - a, axis=1)
            k = np.maximum(np.ceil(L / step).astype(int), 1)
            for e in range(len(a)):                       # loop over polygon edges (few)
                t = np.linspace(0, 1, k[e] + 1)
                pts = a[e] + t[:, None] * (b[e] - a[e])
                segs.append(np.stack([pts[:-1], pts[1:]], axis=1))
        else:
            segs.append(np.stack([a, b], axis=1))
    return np.concatenate(segs, axis=0) if segs else np.zeros((0, 2, 2))


def graph_segments(decomp) -> np.ndarray:
    """Connectivity graph: centroid -> border midpoint -> centroid, (N, 2, 2)."""
    if hasattr(decomp, "centroids") and hasattr(decomp, "edge_segments"):
        if decomp.n_edges == 0:
            return np.zeros((0, 2, 2))
        c = decomp.centroids()
        mid = decomp.edge_segments().mean(axis=1)
        a = c[np.asarray(decomp.edge_a)]
        b = c[np.asarray(decomp.edge_b)]
        return np.concatenate([np.stack([a, mid], 1), np.stack([mid, b], 1)], axis=0)
    polys = _get(decomp, "cells", default=[]) or []
    cent = {}
    for idx, c in enumerate(polys):
        cid = _get(c, "id", "index", default=idx)
        poly = np.asarray(_get(c, "polygon", "vertices", default=np.zeros((0, 2))), dtype=np.float64)
        if len(poly):
            cent[cid] = _get(c, "centroid", default=None)
            if cent[cid] is None:
                cent[cid] = poly[:, :2].mean(axis=0)
            cent[cid] = np.asarray(cent[cid], dtype=np.float64)[:2]
    segs = []
    for e in _get(decomp, "edges", default=[]) or []:
        a = _get(e, "a", "i", "u", "src", default=None)
        b = _get(e, "b", "j", "v", "dst", default=None)
        border = _get(e, "border", "segment", "shared", default=None)
        if a is None and isinstance(e, (tuple, list)) and len(e) >= 2:
            a, b = e[0], e[1]
            border = e[2] if len(e) > 2 else None
        if a not in cent or b not in cent:
            continue
        if border is not None:
            mid = np.asarray(border, dtype=np.float64).reshape(-1, 2).mean(axis=0)
            segs.append([cent[a], mid])
            segs.append([mid, cent[b]])
        else:
            segs.append([cent[a], cent[b]])
    return np.asarray(segs, dtype=np.float64).reshape(-1, 2, 2)


def lift_segments(emap, segs2d: np.ndarray, lift: float = 0.04, default_z: float | None = None,
                  origin=(0.0, 0.0)) -> np.ndarray:
    """2-D segments (N, 2, 2) draped onto the surface, (N, 2, 3) float32 relative to the display
    ``origin`` (world x, y); unknown cells take ``default_z`` (:func:`fill_z` when None)."""
    if len(segs2d) == 0:
        return np.zeros((0, 2, 3), np.float32)
    pts = drape(emap, segs2d.reshape(-1, 2), lift, default_z)
    pts[:, 0] -= origin[0]
    pts[:, 1] -= origin[1]
    return pts.reshape(-1, 2, 3).astype(np.float32)


# ------------------------------------------------------------ poses
def wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3)."""
    import viser.transforms as vtf  # only the math of transforms; no server
    return vtf.SO3.from_matrix(np.asarray(R, dtype=np.float64)[:3, :3]).wxyz


def yaw_wxyz(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
