"""Compiled per-point and per-cell loops of the elevation fusion (:mod:`pipeline.elevation`).

Why compiled loops (numba) instead of numpy: one frame's fusion is some sixty
elementwise passes over its points (world transform, variances, the free-space
sweep, the per-cell sums of the reduction) and as many over its cells (the gated
Kalman update).  In numpy each pass is a full-size temporary: 300k points took
~18 ms, most of it memory traffic.  Each loop here does the work of many numpy
passes in one, without temporaries (300k points: see ``python -m pipeline bench
elevation``).  The algorithms are those documented in :mod:`pipeline.elevation`;
this module holds no other logic.

Every function is ``nogil`` (the app's worker thread does not block the GUI
thread) and cached on disk after its first compilation.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_KW = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")


@njit(inline="always")
def _floor(v):
    """``math.floor`` of a finite float, as an int64, by truncation corrected below zero.

    ``math.floor`` compiles to a library call per element that also blocks the loop's
    other optimisations: it doubled the cost of the per-point loops here.
    """
    q = np.int64(v)
    return q - np.int64(v < q)


@njit(**_KW)
def world_offsets(xyz, dvar, R, hs2, floor2, top, margin):
    """Camera points -> world offsets from the camera, with height and horizontal variances.

    Step 1 and 2 of :mod:`pipeline.elevation`.  Points with z <= 0, a non-finite or
    negative depth variance, a non-finite result or an absurd offset are dropped.

    Parameters
    ----------
    xyz : float32 (N, 3) camera frame; dvar : float32 (N,) depth variance, m^2;
    R : float32 (3, 3) rotation world <- camera; hs2 : horizontal_slope^2; floor2 : min_height_sigma^2;
    top : ``y / z`` of the rays of the image's top edge (NaN: unknown, no point is capped);
    margin : the height above a point the view must reach (``view_margin_m``), metres.

    Returns
    -------
    dx, dy, dz, hvar, var : float32 (M,)
        Offsets (metres), horizontal (along-ray) variance and height variance (m^2) of the M kept points.
    capped : uint8 (M,), or (0,) when ``top`` is NaN or ``margin`` 0
        1 where the view did not reach ``margin`` above the point (step 6 of :mod:`pipeline.elevation`):
        moving the point up by ``t`` changes ``y - top * z`` by ``t * (R[2,1] - top * R[2,2])``, so the
        top edge's plane lies ``(y - top * z) / (top * R[2,2] - R[2,1])`` above it (never, for a
        denominator <= 0: a camera looking up).
    """
    n = xyz.shape[0]
    dx = np.empty(n, np.float32)
    dy = np.empty(n, np.float32)
    dz = np.empty(n, np.float32)
    hvar = np.empty(n, np.float32)
    var = np.empty(n, np.float32)
    use_top = np.isfinite(top) and margin > 0
    capped = np.zeros(n if use_top else 0, np.uint8)
    hs2f = np.float32(hs2)
    fl = np.float32(floor2)
    one = np.float32(1.0)
    lim = np.float32(1e4)
    need = np.float64(margin) * max(np.float64(top) * np.float64(R[2, 2]) - np.float64(R[2, 1]), 0.0) \
        if use_top else 0.0
    topf = np.float64(top) if use_top else 0.0
    m = 0
    for i in range(n):
        cx = xyz[i, 0]
        cy = xyz[i, 1]
        cz = xyz[i, 2]
        v = dvar[i]
        if not (cz > 0) or not (v >= 0) or not (v < np.inf):
            continue
        x = R[0, 0] * cx + R[0, 1] * cy + R[0, 2] * cz
        y = R[1, 0] * cx + R[1, 1] * cy + R[1, 2] * cz
        z = R[2, 0] * cx + R[2, 1] * cy + R[2, 2] * cz
        if not (abs(x) + abs(y) < lim) or not np.isfinite(z):
            continue
        iz2 = one / (cz * cz)
        hv = v * (x * x + y * y) * iz2
        dx[m] = x
        dy[m] = y
        dz[m] = z
        hvar[m] = hv
        var[m] = v * z * z * iz2 + hs2f * hv + fl
        if use_top and np.float64(cy) - topf * np.float64(cz) < need:
            capped[m] = 1
        m += 1
    return dx[:m], dy[:m], dz[:m], hvar[:m], var[:m], capped[:m if use_top else 0]


@njit(**_KW)
def carve_keep(dx, dy, dz, var, res, hx, hy, reach, low_sigma, density_ratio, tol_m, min_points,
               stats_points, max_tan, max_range, az_step, occluded_reach):
    """Free-space sweep (step 3 of :mod:`pipeline.elevation`): True for the points to keep.

    Polar bins (azimuth in tan steps of ``az_step`` from the heading ``(hx, hy)``, range
    in ``res``); per bin the low rays ``min(mean + low_sigma * std, max)`` of the ray
    descents of an even subsample of at most ``stats_points`` points; a point is dropped
    when one of the ``reach`` bins beyond it, holding at least ``density_ratio`` times
    its own bin's points, has low rays passing below it by more than
    ``tol_m + 2 sigma_z``.  With ``occluded_reach`` > 0, a point is also dropped when one
    of that many bins *nearer* than it, holding at least ``1 / density_ratio`` times its
    own bin's points, has *high rays* (``max(mean - low_sigma * std, min)``) passing above
    the point's own ray by more than the same tolerance (at the nearest of those ranges):
    a surface in front of it would have hidden it.  Both tests are evaluated once per bin
    (the bin's reach low and high rays) and then per point by one comparison each.
    """
    n = dx.shape[0]
    f32 = np.float32
    eps = f32(1e-3)
    inv_az = f32(1.0 / az_step)
    inv_res = f32(1.0 / res)
    hxf = f32(hx)
    hyf = f32(hy)
    mt = f32(max_tan)
    mr = f32(max_range)
    fa = np.empty(n, np.int32)
    fr = np.empty(n, np.int32)
    ray = np.empty(n, np.float32)
    rho_a = np.empty(n, np.float32)
    a_lo = 0
    a_hi = 0
    r_hi = 0
    for i in range(n):
        x = dx[i]
        y = dy[i]
        rho = math.sqrt(x * x + y * y)
        along = x * hxf + y * hyf
        t = (y * hxf - x * hyf) / max(along, eps)
        rho_a[i] = rho
        if along > eps and abs(t) <= mt and rho <= mr:
            a = _floor(t * inv_az)
            r = _floor(rho * inv_res)
            fa[i] = a
            fr[i] = r
            ray[i] = -dz[i] / max(rho, eps)
            a_lo = min(a_lo, a)
            a_hi = max(a_hi, a)
            r_hi = max(r_hi, r)
        else:
            fr[i] = -1                      # not swept: kept
    nr = r_hi + 1 + reach                   # reach empty bins past the farthest: b + j stays in its row
    nb = (a_hi - a_lo + 1) * nr
    cnt = np.zeros(nb, np.float64)
    s1 = np.zeros(nb, np.float64)
    s2 = np.zeros(nb, np.float64)
    steep = np.full(nb, -np.inf, np.float32)
    shallow = np.full(nb, np.inf, np.float32)
    st = max(1, -(-n // stats_points))
    for i in range(0, n, st):
        if fr[i] < 0:
            continue
        b = (fa[i] - a_lo) * nr + fr[i]
        d = ray[i]
        s = steep[b]                        # selects, not branches: the order of rays in a bin is random
        steep[b] = d if d > s else s
        s = shallow[b]
        shallow[b] = d if d < s else s
        cnt[b] += 1.0
        s1[b] += d
        s2[b] += np.float64(d) * d
    # per bin (a bin's tests depend only on the bin): the low rays of the dense bins beyond it, the
    # high rays of those just nearer; computed for every bin a point can fall in, holding
    # subsample points or not
    lowest = -1e30
    reach_low = np.empty(nb, np.float32)
    reach_high = np.empty(nb, np.float32)
    near_range = np.empty(nb, np.float32)
    for row in range(a_hi - a_lo + 1):
        for r in range(r_hi + 1):
            b = row * nr + r
            need = density_ratio * cnt[b]
            best = lowest
            for j in range(1, reach + 1):
                c = cnt[b + j]
                if c >= min_points and c >= need:
                    mu = s1[b + j] / c
                    sd = math.sqrt(max(s2[b + j] / c - mu * mu, 0.0))
                    lo = min(mu + low_sigma * sd, np.float64(steep[b + j]))
                    if lo > best:
                        best = lo
            reach_low[b] = f32(best)
            # hidden: the highest of the high rays of the bins just nearer, denser than this one by the
            # inverse ratio (this bin is then a thin tail behind a surface, not the surface's own middle)
            need_h = cnt[b] / density_ratio if density_ratio > 0 else 0.0
            top = np.inf
            back = min(occluded_reach, r)
            for j in range(1, back + 1):
                c = cnt[b - j]
                if c >= min_points and c >= need_h:
                    mu = s1[b - j] / c
                    sd = math.sqrt(max(s2[b - j] / c - mu * mu, 0.0))
                    hi = max(mu - low_sigma * sd, np.float64(shallow[b - j]))
                    if hi < top:
                        top = hi
            reach_high[b] = f32(top)
            # the tolerance is compared at the nearest of those bins' ranges (the most lenient)
            near_range[b] = f32(max(r - back + 0.5, 0.5) * res)
    keep = np.ones(n, np.bool_)
    tol = f32(tol_m)
    two = f32(2.0)
    for i in range(n):
        if fr[i] < 0:
            continue
        b = (fa[i] - a_lo) * nr + fr[i]
        tol_i = tol + two * math.sqrt(var[i])
        keep[i] = not ((dz[i] > -rho_a[i] * reach_low[b] + tol_i)
                       | (near_range[b] * (ray[i] - reach_high[b]) > tol_i))
    return keep


@njit(**_KW)
def cell_keys(dx, dy, dz, hvar, var, capped, keep, tx, ty, tz, inv_res):
    """Kept points -> world heights and dense keys of their cells in the frame's bounding box.

    Returns ``(key int64 (M,), wz, hvar, var float32 (M,), capped uint8 (M,), i0, j0, h, w)``: the
    cell of point k is global (row i0 + key // w, column j0 + key % w); ``keep`` may be empty (keep
    all), and so may ``capped`` (then so is the returned one).
    """
    n = dx.shape[0]
    use_keep = keep.shape[0] == n
    use_cap = capped.shape[0] == n
    gi = np.empty(n, np.int64)
    gj = np.empty(n, np.int64)
    wz = np.empty(n, np.float32)
    hv = np.empty(n, np.float32)
    vv = np.empty(n, np.float32)
    cc = np.empty(n if use_cap else 0, np.uint8)
    # the camera position and the cell index in float64: world coordinates may be large (UTM-style
    # poses, 5e6 m), where float32 steps (0.5 m) exceed a cell; the offsets themselves are small
    txf, tyf, tzf = np.float64(tx), np.float64(ty), np.float64(tz)
    inv = np.float64(inv_res)
    m = 0
    i0 = j0 = 2 ** 62
    i1 = j1 = -2 ** 62
    for i in range(n):
        if use_keep and not keep[i]:
            continue
        a = _floor((np.float64(dy[i]) + tyf) * inv)
        b = _floor((np.float64(dx[i]) + txf) * inv)
        gi[m] = a
        gj[m] = b
        i0 = min(i0, a)
        i1 = max(i1, a)
        j0 = min(j0, b)
        j1 = max(j1, b)
        wz[m] = np.float32(np.float64(dz[i]) + tzf)
        hv[m] = hvar[i]
        vv[m] = var[i]
        if use_cap:
            cc[m] = capped[i]
        m += 1
    if m == 0:
        return np.empty(0, np.int64), wz[:0], hv[:0], vv[:0], cc[:0], 0, 0, 0, 0
    w = j1 - j0 + 1
    key = np.empty(m, np.int64)
    for k in range(m):
        key[k] = (gi[k] - i0) * w + (gj[k] - j0)
    return key, wz[:m], hv[:m], vv[:m], cc[:m if use_cap else 0], i0, j0, i1 - i0 + 1, w


@njit(**_KW)
def cell_sums(key, z, var, hvar, capped, n_bins):
    """Per-bin count and inverse-variance sums of the reduction (step 4 of :mod:`pipeline.elevation`).

    Returns ``cnt, sw, swz, swzz, shv, ncap`` float64 (n_bins,) (strided views of one array): point
    count, sum of 1/var, of z/var, of z^2/var, of ``hvar`` (all zeros if ``hvar`` is empty) and the
    count of ``capped`` points (zeros if ``capped`` is empty).
    """
    acc = np.zeros((n_bins, 6), np.float64)      # a bin's six sums side by side: one cache line per point
    use_h = hvar.shape[0] == key.shape[0]
    use_c = capped.shape[0] == key.shape[0]
    for i in range(key.shape[0]):
        k = key[i]
        w = 1.0 / np.float64(var[i])
        zz = np.float64(z[i])
        wz = w * zz
        acc[k, 0] += 1.0
        acc[k, 1] += w
        acc[k, 2] += wz
        acc[k, 3] += wz * zz
        if use_h:
            acc[k, 4] += hvar[i]
        if use_c:
            acc[k, 5] += capped[i]
    return acc[:, 0], acc[:, 1], acc[:, 2], acc[:, 3], acc[:, 4], acc[:, 5]


@njit(**_KW)
def neighbour_step(bins, z, h, w):
    """Largest ``|z - z_neighbour|`` over the 4-neighbours of each occupied bin of an (h, w) box
    (step 4, steep relief); 0 for a bin with no occupied neighbour.  ``bins`` int64 (M,) distinct,
    ``z`` float64 (M,).  Returns float64 (M,).
    """
    d = np.full(h * w, np.nan)
    for k in range(bins.shape[0]):
        d[bins[k]] = z[k]
    out = np.zeros(bins.shape[0])
    for k in range(bins.shape[0]):
        b = bins[k]
        r = b // w
        c = b - r * w
        zc = z[k]
        g = 0.0
        if r > 0 and d[b - w] == d[b - w]:
            g = max(g, abs(zc - d[b - w]))
        if r < h - 1 and d[b + w] == d[b + w]:
            g = max(g, abs(zc - d[b + w]))
        if c > 0 and d[b - 1] == d[b - 1]:
            g = max(g, abs(zc - d[b - 1]))
        if c < w - 1 and d[b + 1] == d[b + 1]:
            g = max(g, abs(zc - d[b + 1]))
        out[k] = g
    return out


@njit(**_KW)
def upper_cluster(key, z, var, slot, mu, n_mixed):
    """Sums of the upper cluster of each mixed bin (step 4): points above ``(mu + max) / 2``.

    ``slot[bin]`` is the mixed bin's index in ``[0, n_mixed)`` or -1; ``mu`` float64 (n_mixed,)
    its weighted mean.  Returns ``cu, swu, swzu`` float64 (n_mixed,).
    """
    zmax = np.full(n_mixed, -np.inf, np.float64)
    for i in range(key.shape[0]):
        s = slot[key[i]]
        if s >= 0 and z[i] > zmax[s]:
            zmax[s] = z[i]
    cu = np.zeros(n_mixed, np.float64)
    swu = np.zeros(n_mixed, np.float64)
    swzu = np.zeros(n_mixed, np.float64)
    for i in range(key.shape[0]):
        s = slot[key[i]]
        if s >= 0:
            zz = np.float64(z[i])
            if zz > 0.5 * (mu[s] + zmax[s]):
                w = 1.0 / np.float64(var[i])
                cu[s] += 1.0
                swu[s] += w
                swzu[s] += w * zz
    return cu, swu, swzu


@njit(**_KW)
def fuse_cells(pool, flat, z, R, cam_idx, cam_pos, cam_dir, odometer, motion_var_per_m,
               gate2, floor2, switch_frames, move2, cos_turn, new_view, seen_above):
    """Gated Kalman update of the cells a frame measured (step 5 of :mod:`pipeline.elevation`).

    ``pool`` float32 (12, S) channels (h, P, n_agree, n_indep, n_disagree, alt h, alt P, alt n,
    last independent camera, odometer at update, n_frames, stated P), updated in place at the distinct
    flat indices ``flat`` (the mapper fuses each frame once).  ``P`` weighs and gates the measurements;
    the *stated* variance (the map's ``variance`` layer) follows the same update but shrinks only with
    independent frames: one that does not count as independent (its camera neither moved nor turned
    enough since the last that counted) shares that frame's errors, so it can make the cell no surer
    than the better of the two measurements (``min(P-, R)``); the same pair fused ten times cut the
    stated sigma 3.1x with the error unchanged (QA).  The camera a later frame must have moved
    or turned from to count as independent is that of the last frame that counted for the cell
    (a new cell, an independent consistent measurement, a switch), not of a rejected one; nor does a
    rejected measurement take back the motion variance the estimate has aged by since its last update.
    ``new_view``: the frame is a new viewpoint of the drive (:class:`pipeline.elevation.Viewpoints`), not
    a repeat of an earlier one, without which it counts as independent for no cell.
    ``seen_above`` uint8 (C,) or empty (all 1): 0 where the camera's view did not reach
    ``view_margin_m`` above the cell's points (step 6): there the measurement is fused (a new
    cell is known from it) but counts as independent for no view (a switch to a competing
    hypothesis by such a frame too: the switched cell starts with ``n_indep`` 0), and it is consistent
    only when the estimate also lies within its own gate (it refines, it does not overwrite a wide prior).
    Returns (n_new, n_consistent, n_inconsistent, n_switched).
    """
    n_new = n_cons = n_incon = n_switch = 0
    use_seen = seen_above.shape[0] == flat.shape[0]
    cp = cam_pos[cam_idx]
    cd = cam_dir[cam_idx]
    for c in range(flat.shape[0]):
        f = flat[c]
        h = np.float64(pool[0, f])
        P = np.float64(pool[1, f])
        na = np.float64(pool[2, f])
        ni = np.float64(pool[3, f])
        nd = np.float64(pool[4, f])
        ah = np.float64(pool[5, f])
        aP = np.float64(pool[6, f])
        an = np.float64(pool[7, f])
        lc = np.float64(pool[8, f])
        odo = np.float64(pool[9, f])
        nf = np.float64(pool[10, f])
        Ps = np.float64(pool[11, f])
        zc = z[c]
        Rc = R[c]
        new = math.isnan(h)
        li = int(lc) if lc >= 0 else cam_idx
        q = cam_pos[li]
        moved = (q[0] - cp[0]) ** 2 + (q[1] - cp[1]) ** 2 + (q[2] - cp[2]) ** 2 >= move2
        e = cam_dir[li]
        turned = e[0] * cd[0] + e[1] * cd[1] + e[2] * cd[2] <= cos_turn
        above = (not use_seen) or seen_above[c] != 0
        # (a cell no frame has counted for yet, lc < 0, is counted by the first that saw above it)
        indep = above and (new or lc < 0 or (new_view and (moved or turned)))
        if new:
            h = zc
            P = Rc
            Ps = Rc
            na = 1.0
            ni = 1.0 if indep else 0.0
            nd = 0.0
            an = 0.0
            ah = np.nan
            aP = np.nan
            n_new += 1
        else:
            aging = motion_var_per_m * max(odometer - odo, 0.0)
            Pp = P + aging
            Psp = Ps + aging
            d = zc - h
            # consistent: Kalman update (a frame whose view did not reach above the cell confirms nothing, so it
            # may refine the estimate but not overwrite an uncertain one: the estimate must lie within its own gate)
            if d * d <= gate2 * (Pp + Rc + floor2) and (above or d * d <= gate2 * (Rc + floor2)):
                K = Pp / (Pp + Rc)
                h = h + K * d
                P = (1.0 - K) * Pp
                if indep:           # (the same arithmetic as P's: equal while every frame is independent)
                    Ps = (1.0 - Psp / (Psp + Rc)) * Psp
                else:
                    Ps = min(Psp, Rc)
                na += 1.0
                ni += 1.0 if indep else 0.0
                an = max(an - 1.0, 0.0)
                n_cons += 1
            else:                                              # inconsistent: competing hypothesis
                n_incon += 1
                indep = False                                  # a rejected frame does not count
                P = Pp              # the estimate keeps the motion variance it has aged by ("odometer at update")
                Ps = Psp
                da = zc - ah
                if an > 0 and da * da <= gate2 * (aP + Rc + floor2):
                    Ka = aP / (aP + Rc)
                    ah = ah + Ka * da
                    aP = (1.0 - Ka) * aP
                    an += 1.0
                else:
                    ah = zc
                    aP = Rc
                    an = 1.0
                nd += 1.0
                if (ah > h and an >= switch_frames) or an >= 2 * switch_frames:
                    h = ah
                    P = aP
                    Ps = max(aP, Rc)   # (the competitor's frames' independence is not kept: this one's)
                    na = an
                    ni = 1.0 if above else 0.0
                    nd = 0.0
                    an = 0.0
                    ah = np.nan
                    aP = np.nan
                    n_switch += 1
                    lc = -1.0                                  # the old hypothesis's camera counts no more:
                    indep = above                              # the switched cell's is this one, if it saw above
        if indep:
            lc = np.float64(cam_idx)
        pool[0, f] = h
        pool[1, f] = P
        pool[2, f] = na
        pool[3, f] = ni
        pool[4, f] = nd
        pool[5, f] = ah
        pool[6, f] = aP
        pool[7, f] = an
        pool[8, f] = lc
        pool[9, f] = odometer
        pool[10, f] = nf + 1.0
        pool[11, f] = Ps
    return n_new, n_cons, n_incon, n_switch
