"""Exact pinhole stereo rendering of a height-field world by hierarchical ray marching.

Each camera of the rectified pair is rendered on its own: one ray per pixel
centre (OpenCV optical frame, ``(u - cx) / fx, (v - cy) / fy, 1``), marched
through the world's bilinear height field.  The march is the classic
"maximum mip-map" scheme for height fields (Tevs, Ihrke and Seidel, "Maximum
mipmaps for fast, accurate, and scalable dynamic height field rendering",
I3D 2008) cut down to two levels:

1. a coarse march over 0.16 m blocks of a conservative max-pooled height map
   skips every segment that is certainly above the surface;
2. candidate segments are sampled every grid cell (0.02 m) against the exact
   bilinear surface, and the first sign change is refined by bisection
   (12 halvings: sub-millimetre).

All loops are over march steps; every step is vectorised over the still
active rays.  The ray parameter is the camera-frame depth Z itself (rays
have unit z in the camera frame), so the returned depth is exact up to the
bisection tolerance and the true left disparity is ``fx * B / Z - doffs``.
The right camera sits ``baseline_m`` along the left camera's +x axis, with
principal point ``cx + doffs_px`` (so that ``Z = fx B / (d + doffs)`` holds
exactly, as in Middlebury's calibration files).

Beyond the world's edge the ground continues as the plane ``z = 0`` (the
relief fades to zero at the border); rays that leave upward show a smooth sky
gradient (NaN depth and disparity).

Appearance: Lambertian shading of the height-field normal under a fixed sun,
times an albedo made of six octaves of 3-D value noise of the world point
(x, y, z) (Perlin 1985), so vertical faces of boxes and walls are textured as
richly as the ground.  Octaves finer than the pixel footprint fade out (a
poor man's mip-mapping) so far ground does not alias differently in the two
images.  Sensor model: Gaussian read noise and a small left/right gain and
offset difference, then 8-bit quantisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from scipy import ndimage

from pipeline.types import CameraModel

#: block edge of the first max level, in fine cells
BLOCK = 8
#: block edge of the second max level, in first-level blocks
BLOCK2 = 4
#: bisection halvings of the one-cell bracket before the final secant step
N_BISECT = 6
#: nearest depth a ray starts at, metres
NEAR_M = 0.05
#: farthest depth of the ground plane beyond the world before it counts as sky, metres
FAR_M = 150.0
#: texture octave lattice spacings, metres
OCTAVES_M = (0.55, 0.23, 0.095, 0.04, 0.017, 0.007)
#: texture tile edge (pixels) and the wavelength of its noise band (tile pixels)
TILE = 512
TILE_WAVELENGTH_PX = 8.0
SUN_DIR = np.array([0.45, 0.35, 0.82]) / np.linalg.norm([0.45, 0.35, 0.82])
NOISE_SIGMA_DN = 1.2
RIGHT_GAIN = 1.03
RIGHT_OFFSET_DN = 2.0


@dataclass(frozen=True)
class StereoRender:
    """One rendered rectified pair.

    Attributes
    ----------
    left, right : ndarray uint8 (H, W)
        Grey images.
    disparity : ndarray float32 (H, W)
        True left disparity in pixels (``fx * B / depth - doffs``), NaN for sky.
    depth : ndarray float32 (H, W)
        True camera-frame Z of the left camera, metres, NaN for sky.
    """

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    depth: np.ndarray


class _Scene:
    """Per-world precomputation: padded height, coarse max map, gradients, texture."""

    def __init__(self, world):
        g = world.geometry
        self.r = g.resolution_m
        self.x0, self.y0 = g.origin_xy
        H = world.height.astype(np.float32)
        self.rows, self.cols = H.shape
        self.H = np.ascontiguousarray(H)
        self.Hf = self.H.ravel()
        self.zmax = float(H.max()) + 1e-3
        # conservative max: nodes influencing a block (dilate 1), block max, then the 3x3 block neighbourhood
        Hd = ndimage.maximum_filter(H, size=3, mode="nearest")
        pr = (-self.rows) % BLOCK
        pc = (-self.cols) % BLOCK
        Hd = np.pad(Hd, ((0, pr), (0, pc)), mode="edge")
        cr, cc = Hd.shape[0] // BLOCK, Hd.shape[1] // BLOCK
        M = Hd.reshape(cr, BLOCK, cc, BLOCK).max(axis=(1, 3))
        self.M = (ndimage.maximum_filter(M, size=3, mode="nearest") + 1e-4).astype(np.float32)
        self.crows, self.ccols = M.shape
        p2r, p2c = (-cr) % BLOCK2, (-cc) % BLOCK2
        M2 = np.pad(M, ((0, p2r), (0, p2c)), mode="edge")
        M2 = M2.reshape(M2.shape[0] // BLOCK2, BLOCK2, M2.shape[1] // BLOCK2, BLOCK2).max(axis=(1, 3))
        self.M2 = (ndimage.maximum_filter(M2, size=3, mode="nearest") + 1e-4).astype(np.float32)
        # the same blocks, max over the 5x5 neighbourhood: allows steps of two blocks
        self.M3 = (ndimage.maximum_filter(M2, size=5, mode="nearest") + 1e-4).astype(np.float32)
        # index of a level-1 block -> level-2 block is i1 // BLOCK2; pad level-2 maps to cover it
        self.M2 = np.pad(self.M2, ((0, 1), (0, 1)), mode="edge")
        self.M3 = np.pad(self.M3, ((0, 1), (0, 1)), mode="edge")
        gy, gx = np.gradient(H.astype(np.float64), self.r)
        self.gx = gx.astype(np.float32).ravel()
        self.gy = gy.astype(np.float32).ravel()
        self.obst = world.obstacle.astype(np.float32).ravel()
        self.tex = _texture(int(getattr(world, "texture_seed", 0)))

    # bilinear interpolation of cell-centred layers at world x, y (edge values continue)
    def _bilin_idx(self, x, y):
        u = np.clip((x - self.x0) / self.r - 0.5, 0.0, self.cols - 1.0)
        v = np.clip((y - self.y0) / self.r - 0.5, 0.0, self.rows - 1.0)
        j0 = np.minimum(u.astype(np.int32), self.cols - 2)
        i0 = np.minimum(v.astype(np.int32), self.rows - 2)
        fu = (u - j0).astype(np.float32)
        fv = (v - i0).astype(np.float32)
        k = i0 * self.cols + j0
        return k, fu, fv

    def _bilin(self, flat, k, fu, fv):
        c = self.cols
        top = flat[k] * (1 - fu) + flat[k + 1] * fu
        bot = flat[k + c] * (1 - fu) + flat[k + c + 1] * fu
        return top * (1 - fv) + bot * fv

    def height(self, x, y):
        k, fu, fv = self._bilin_idx(x, y)
        return self._bilin(self.Hf, k, fu, fv)


_SCENES: dict = {}


def _scene(world) -> _Scene:
    key = id(world)
    ent = _SCENES.get(key)
    if ent is not None and ent[0] is world and ent[1] is world.height:
        return ent[2]
    sc = _Scene(world)
    if len(_SCENES) > 8:
        _SCENES.clear()
    _SCENES[key] = (world, world.height, sc)
    return sc


@lru_cache(maxsize=8)
def _texture(seed: int):
    """A periodic band-limited noise tile and per-octave 2-D rotations, scales and offsets.

    The tile (``TILE`` x ``TILE`` float32, zero mean, unit std) is white noise
    band-passed around a wavelength of ``TILE_WAVELENGTH_PX`` in the Fourier
    domain, so it wraps seamlessly and has no lattice artefacts.
    """
    rng = np.random.default_rng([seed, 7])
    white = rng.standard_normal((TILE, TILE))
    fy = np.fft.fftfreq(TILE)[:, None]
    fx = np.fft.fftfreq(TILE)[None, :]
    fr = np.hypot(fx, fy) * TILE_WAVELENGTH_PX
    band = np.exp(-0.5 * (np.log(np.maximum(fr, 1e-6)) / 0.55) ** 2)
    tile = np.real(np.fft.ifft2(np.fft.fft2(white) * band))
    tile = ((tile - tile.mean()) / tile.std()).astype(np.float32)
    octs = []
    for sp in OCTAVES_M:
        ang = rng.uniform(0, 2 * np.pi)
        k = TILE_WAVELENGTH_PX / sp  # tile pixels per metre
        octs.append((np.float32(k * np.cos(ang)), np.float32(k * np.sin(ang)),
                     np.float32(rng.uniform(0, TILE)), np.float32(rng.uniform(0, TILE))))
    return tile, octs


def _tile_lookup(tile, mx, my):
    """Bilinear periodic lookup of the tile at float32 tile coordinates (N,); float32 (N,)."""
    n = mx.size
    pad = (-n) % 1024  # remap wants images narrower than 32767 px
    mx = np.pad(np.mod(mx, np.float32(TILE)), (0, pad)).reshape(-1, 1024)
    my = np.pad(np.mod(my, np.float32(TILE)), (0, pad)).reshape(-1, 1024)
    return cv2.remap(tile, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).ravel()[:n]


def _pixel_rays(camera: CameraModel, cx: float):
    """Camera-frame ray directions with unit z for every pixel centre, float64 (H*W, 3)."""
    u = (np.arange(camera.width, dtype=np.float64) - cx) / camera.fx
    v = (np.arange(camera.height, dtype=np.float64) - camera.cy) / camera.fy
    U, V = np.meshgrid(u, v)
    return np.stack([U.ravel(), V.ravel(), np.ones(U.size)], axis=1)


def cast_rays(world, origin, dirs) -> np.ndarray:
    """Ray parameter of the first hit of rays ``origin + t * dirs`` with the world surface.

    Parameters
    ----------
    world : World
    origin : array_like (3,)
        World point, metres.
    dirs : ndarray (N, 3)
        World directions (any length; ``t`` is in units of that length).

    Returns
    -------
    ndarray float64 (N,)
        ``t`` of the first intersection (beyond the world edge: a level plane
        at the height of the edge where the ray leaves the grid), NaN when the ray escapes (sky) or ``t > FAR_M`` (for unit-z
        camera rays, ``t`` is the depth).
    """
    sc = _scene(world)
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    n = len(d)
    f32 = np.float32
    ox, oy, oz = (f32(v) for v in o)
    dx, dy, dz = (np.ascontiguousarray(d[:, k], dtype=f32) for k in range(3))
    sxy = np.maximum(np.hypot(dx, dy), f32(1e-9))
    bs1 = BLOCK * sc.r
    d1 = f32(bs1) / sxy                          # parameter length of one level-1 block in xy
    inv = 1.0 / np.maximum(-dz, f32(1e-9))       # huge for rays that do not descend
    # ray start relative to the grid, in level-1 block units
    gx0, gy0 = f32((o[0] - sc.x0) / bs1), f32((o[1] - sc.y0) / bs1)
    gdx, gdy = dx / f32(bs1), dy / f32(bs1)
    nbr, nbc = f32(sc.rows / BLOCK), f32(sc.cols / BLOCK)   # the fine grid's extent in blocks
    M1f, M2f, M3f = sc.M.ravel(), sc.M2.ravel(), sc.M3.ravel()
    c1, c2 = sc.M.shape[1], sc.M2.shape[1]
    result = np.full(n, np.nan)

    t0 = np.full(n, NEAR_M, dtype=f32)
    inside0 = oz + t0 * dz <= sc.height(ox + t0 * dx, oy + t0 * dy)
    result[inside0] = NEAR_M
    keep = ~inside0
    # compacted state of the active rays
    idx = np.nonzero(keep)[0]
    t, dx, dy, dz, gdx, gdy, d1, inv = (a[keep] for a in (t0, dx, dy, dz, gdx, gdy, d1, inv))
    fr = (np.arange(0, BLOCK + 1, dtype=f32) / BLOCK)[None, :]
    while idx.size:
        z0 = oz + t * dz
        bi = gy0 + t * gdy
        bj = gx0 + t * gdx
        out = (bi < 0) | (bi >= nbr) | (bj < 0) | (bj >= nbc) | (t > FAR_M)
        i1 = np.clip(bi, 0, sc.crows - 1).astype(np.int32)
        j1 = np.clip(bj, 0, sc.ccols - 1).astype(np.int32)
        k2 = (i1 >> 2) * c2 + (j1 >> 2)
        d2 = BLOCK2 * d1
        # safe advance: stay inside a block neighbourhood and above its max (Tevs et al. 2008)
        step = np.maximum(np.minimum(d1, (z0 - M1f[i1 * c1 + j1]) * inv),
                          np.minimum(d2, (z0 - M2f[k2]) * inv))
        step = np.maximum(step, np.minimum(2 * d2, (z0 - M3f[k2]) * inv))
        done = out | ((dz >= 0) & (z0 > sc.zmax))      # left the world, or sky
        cand = ~done & (step < f32(0.5) * d1)
        step = np.where(cand, d1, step)
        ci_ = np.nonzero(cand)[0]
        if ci_.size:
            # fine samples every cell along the level-1 segment, first = t
            tt = t[ci_, None] + d1[ci_, None] * fr                  # (m, BLOCK + 1)
            cx, cy, cz = dx[ci_, None], dy[ci_, None], dz[ci_, None]
            f = oz + tt * cz - sc.height(ox + tt * cx, oy + tt * cy)
            below = f <= 0
            anyb = below.any(axis=1)
            if anyb.any():
                rows = np.nonzero(anyb)[0]
                kfirst = np.argmax(below[rows], axis=1)
                km = np.maximum(kfirst - 1, 0)
                t_hi, t_lo = tt[rows, kfirst], tt[rows, km]
                f_hi, f_lo = f[rows, kfirst], f[rows, km]
                hi = ci_[rows]
                rx, ry, rz = dx[hi], dy[hi], dz[hi]
                for _ in range(N_BISECT):
                    tm = f32(0.5) * (t_lo + t_hi)
                    fm = oz + tm * rz - sc.height(ox + tm * rx, oy + tm * ry)
                    b = fm <= 0
                    t_hi = np.where(b, tm, t_hi)
                    f_hi = np.where(b, fm, f_hi)
                    t_lo = np.where(b, t_lo, tm)
                    f_lo = np.where(b, f_lo, fm)
                # final secant step inside the tiny bracket
                den = (f_lo - f_hi).astype(np.float64)
                w = np.clip(np.where(den > 0, f_lo / np.where(den > 0, den, 1.0), 1.0), 0.0, 1.0)
                th = t_lo + (t_hi.astype(np.float64) - t_lo) * w
                result[idx[hi]] = np.where(kfirst == 0, t[hi], th)
                done[hi] = True
        # rays leaving the world: beyond the edge the ground continues as a level plane at the height of
        # the edge where the ray leaves (edge values continue, as in World.height_at); not at z = 0, which
        # put a wall or a cliff at the edge of any world whose border is not at z = 0 (a hillside, a
        # world at another altitude)
        oi = np.nonzero(out)[0]
        if oi.size:
            dzo = dz[oi].astype(np.float64)
            ze = sc.height(ox + t[oi] * dx[oi], oy + t[oi] * dy[oi]).astype(np.float64)
            tz = np.where(dzo < 0, (ze - o[2]) / np.minimum(dzo, -1e-12), np.inf)
            tz = np.maximum(tz, t[oi])
            result[idx[oi]] = np.where(tz <= FAR_M, tz, np.nan)
        keep = ~done
        t = (t + step)[keep]
        idx, dx, dy, dz, gdx, gdy, d1, inv = (a[keep] for a in (idx, dx, dy, dz, gdx, gdy, d1, inv))
    return result


def _shade(world, sc: _Scene, pts, raydir, depth, fx):
    """Intensity (0..255, float32 (N,)) of surface points ``pts`` (N, 3) seen along ``raydir`` (N, 3)."""
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    k, fu, fv = sc._bilin_idx(x, y)
    inside = ((x >= sc.x0) & (x < sc.x0 + sc.cols * sc.r) & (y >= sc.y0) & (y < sc.y0 + sc.rows * sc.r))
    gx = np.where(inside, sc._bilin(sc.gx, k, fu, fv), 0.0)
    gy = np.where(inside, sc._bilin(sc.gy, k, fu, fv), 0.0)
    nrm = np.stack([-gx, -gy, np.ones_like(gx)], axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    lam = np.clip(nrm[:, 0] * SUN_DIR[0] + nrm[:, 1] * SUN_DIR[1] + nrm[:, 2] * SUN_DIR[2], 0.0, None)
    shade = 0.38 + 0.62 * lam
    obj = np.where(inside, sc._bilin(sc.obst, k, fu, fv), 0.0)
    base = 0.66 - 0.14 * obj
    # footprint of one pixel on the surface (geometric mean of the two axes)
    rd = raydir / np.linalg.norm(raydir, axis=1, keepdims=True)
    cosi = np.clip(np.abs(np.sum(rd * nrm, axis=1)), 0.05, 1.0)
    fp = depth / fx / np.sqrt(cosi)
    tile, octs = sc.tex
    # triplanar mapping: project each point on the plane facing its normal's dominant axis
    an = np.abs(nrm)
    ax_z = (an[:, 2] >= an[:, 0]) & (an[:, 2] >= an[:, 1])
    ax_x = ~ax_z & (an[:, 0] >= an[:, 1])
    pu = np.where(ax_z | ~ax_x, x, y).astype(np.float32)
    pv = np.where(ax_z, y, z).astype(np.float32)
    # a different tile offset per projection plane so the three mappings are unrelated
    sel = np.where(ax_z, 0, np.where(ax_x, 1, 2)).astype(np.float32) * np.float32(0.37 * TILE)
    acc = np.zeros(len(pts), dtype=np.float32)
    wsum = np.zeros(len(pts), dtype=np.float32)
    for (kc, ks, ou, ov), sp in zip(octs, OCTAVES_M):
        w = np.clip(sp / fp - 1.0, 0.0, 1.0).astype(np.float32)
        if not np.any(w > 0):
            continue
        val = _tile_lookup(tile, kc * pu - ks * pv + ou + sel, ks * pu + kc * pv + ov)
        acc += w * val
        wsum += w * w
    tex = acc / np.sqrt(np.maximum(wsum, 0.25))  # ~unit std
    # a broad, low-frequency variation of the ground colour (patches of soil)
    albedo = base * np.clip(1.0 + 0.42 * tex, 0.12, 1.9)
    return (255.0 * np.clip(albedo * shade, 0.0, 1.0)).astype(np.float32)


def _render_camera(world, sc, camera: CameraModel, T_world_camera, cx):
    """(intensity float32 (H, W), depth float32 (H, W) NaN sky) of one camera."""
    T = np.asarray(T_world_camera, dtype=np.float64)
    rays_c = _pixel_rays(camera, cx)
    R = T[:3, :3]
    # rays_c @ R.T written out: a BLAS call here costs 5x more when the machine is loaded (thread spinning)
    dirs = rays_c[:, :1] * R[:, 0] + rays_c[:, 1:2] * R[:, 1] + R[:, 2]
    depth = cast_rays(world, T[:3, 3], dirs)
    img = np.empty(len(dirs), dtype=np.float32)
    ok = np.isfinite(depth)
    # sky: smooth gradient of the elevation angle
    dn = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    elev = np.arcsin(np.clip(dn[:, 2], -1, 1))
    img[~ok] = (178.0 + 55.0 * np.clip(elev[~ok] / 0.8, -0.2, 1.0)).astype(np.float32)
    if ok.any():
        pts = T[:3, 3] + depth[ok, None] * dirs[ok]
        img[ok] = _shade(world, sc, pts, dirs[ok], depth[ok], camera.fx)
    H, W = camera.height, camera.width
    return img.reshape(H, W), depth.reshape(H, W).astype(np.float32)


def render_stereo(world, camera: CameraModel, T_world_camera, *, rng=None, noise=True) -> StereoRender:
    """Render the rectified stereo pair seen by the left camera at ``T_world_camera``.

    Parameters
    ----------
    world : World
    camera : CameraModel
        Intrinsics shared by both cameras (the right one has principal point
        ``cx + doffs_px``), baseline along the left camera's +x axis.
    T_world_camera : array_like (4, 4)
        Pose of the LEFT camera (optical frame) in the world.
    rng : numpy.random.Generator, optional
        Source of the sensor noise (default: a fixed seed, so renders repeat).
    noise : bool
        Add read noise and the left/right gain difference.

    Returns
    -------
    StereoRender
    """
    sc = _scene(world)
    T = np.asarray(T_world_camera, dtype=np.float64)
    T_r = T.copy()
    T_r[:3, 3] = T[:3, 3] + T[:3, 0] * camera.baseline_m
    left, depth = _render_camera(world, sc, camera, T, camera.cx)
    right, _ = _render_camera(world, sc, camera, T_r, camera.cx + camera.doffs_px)
    if noise:
        rng = np.random.default_rng(0) if rng is None else rng
        left = left + rng.normal(0.0, NOISE_SIGMA_DN, left.shape).astype(np.float32)
        right = RIGHT_GAIN * right + RIGHT_OFFSET_DN + rng.normal(0.0, NOISE_SIGMA_DN, right.shape).astype(np.float32)
    left8 = np.clip(np.rint(left), 0, 255).astype(np.uint8)
    right8 = np.clip(np.rint(right), 0, 255).astype(np.uint8)
    disp = (camera.fx * camera.baseline_m / depth - camera.doffs_px).astype(np.float32)
    return StereoRender(left=left8, right=right8, disparity=disp, depth=depth)
