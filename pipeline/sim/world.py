"""Seeded procedural worlds: rough ground with rocks, boxes, a ditch, walls and kerbs.

A world is a 2.5-D height field on a fine grid (0.02 m cells, 10 x 10 m): the
world z of the surface including every placed object, like the ground-truth
elevation layer of grid_map.  The ground is gentle relief (smooth noise of a
metre-scale correlation length, slopes of a few degrees) plus centimetre
roughness; objects are drawn on top with simple closed-form shapes (domes for
rocks, flat-topped prisms for boxes and walls, a trapezoidal trench for a
ditch, a step and two ramps for a kerb).  Scene generation follows the usual
procedural-content recipe (Perlin, "An image synthesizer", SIGGRAPH 1985 for
the noise; rejection sampling for object placement with clearances), seeded by
``numpy.random.default_rng(seed)`` so the same (scenario, seed) always gives
the same world, bit for bit.

Scenarios (:data:`SCENARIOS`): a seed changes the layout, never the kind of
scene.

``field``
    rocks and boxes 0.15-0.6 m tall scattered over rough ground, and a ditch.
``passage``
    a wall across the whole world with one gap (about 1.1 m) leading into a
    short corridor between two walls; a few rocks.
``hidden_goal``
    a wall 1 m tall straight ahead; the default goal lies just behind it, out
    of sight, so a planner must head for an auxiliary point first.
``kerb``
    a 0.12 m step across the world with a climbable ramp (7 deg) and an
    unclimbable one (30 deg); the default goal is on the upper level.

The start pose is ``(0, 0, 0)`` (looking along +x); a corridor ahead of the
start (where the demo recordings drive) is kept clear of every object with a
wide margin (robot radius 0.25 m; the camera does not see the first ~0.55 m).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy import ndimage

from pipeline.errors import InputError
from pipeline.grid import GridGeometry

SCENARIOS = ("field", "passage", "hidden_goal", "kerb")

#: world extent (metres) and fine resolution shared by every scenario
WORLD_ORIGIN_XY = (-1.0, -5.0)
WORLD_SIZE_M = (10.0, 10.0)  # along x, along y
RESOLUTION_M = 0.02
#: the demo trajectories stay inside x in [-0.2, CLEAR_X_M], |y| < 0.45
CLEAR_X_M = 2.4
#: kerb geometry (metres, degrees)
KERB_HEIGHT_M = 0.12
RAMP_GENTLE_DEG = 7.0
RAMP_STEEP_DEG = 30.0


@dataclass
class World:
    """A simulated world: height field, object mask, start and goal.

    Attributes
    ----------
    geometry : GridGeometry
        Fine grid (``RESOLUTION_M`` cells); row i runs along y, column j along x.
    height : ndarray float32 (H, W)
        World z (m) of the surface, placed objects included.
    obstacle : ndarray bool (H, W)
        Cells covered by placed objects (rocks, boxes, walls, the ditch).
    scenario : str
    seed : int
    start_pose : tuple (x, y, yaw)
        Metres, metres, radians.
    goal_xy : tuple (x, y)
        Default goal, metres.
    ground : ndarray float32 (H, W), optional
        The bare terrain (relief, roughness, kerb and ramps) without objects.
    objects : list of dict
        What was placed: ``kind`` ('rock', 'box', 'wall', 'ditch', 'kerb',
        'ramp'), ``center`` (x, y), ``size`` (along, across) m, ``yaw`` rad,
        ``height_m`` (above the ground under its centre; negative for the
        ditch), ``top_z`` (world z of its top) and for ramps ``slope_deg``.
    texture_seed : int
        Seed of the renderer's surface texture.
    """

    geometry: GridGeometry
    height: np.ndarray
    obstacle: np.ndarray
    scenario: str = "custom"
    seed: int = 0
    start_pose: tuple = (0.0, 0.0, 0.0)
    goal_xy: tuple = (5.0, 0.0)
    ground: np.ndarray | None = None
    objects: list = field(default_factory=list)
    texture_seed: int = 0

    def __post_init__(self):
        self.height = np.ascontiguousarray(self.height, dtype=np.float32)
        self.obstacle = np.asarray(self.obstacle, dtype=bool)
        if self.height.shape != self.geometry.shape or self.obstacle.shape != self.geometry.shape:
            raise ValueError(f"height {self.height.shape} and obstacle {self.obstacle.shape} must have the "
                             f"geometry's shape {self.geometry.shape}")
        if self.ground is None:
            self.ground = self.height.copy()

    # ------------------------------------------------------------- sampling
    def height_at(self, xy) -> np.ndarray:
        """Bilinear surface height at world points.

        Parameters
        ----------
        xy : array_like (N, 2) or (2,)
            World x, y in metres.  Outside the grid the edge values continue.

        Returns
        -------
        ndarray float64 (N,) (or a scalar array for one point)
        """
        return bilinear(self.height, self.geometry, xy)

    def ground_at(self, xy) -> np.ndarray:
        """Bilinear height of the bare ground (no objects) at world points, float64 (N,)."""
        return bilinear(self.ground, self.geometry, xy)

    def ground_truth(self) -> dict:
        """The ``ground_truth.npz`` fields of CONTRACTS.md.

        Returns
        -------
        dict
            ``height`` float32 (H, W), ``origin_xy`` float64 (2,),
            ``resolution_m`` float64, ``obstacle`` bool (H, W).
        """
        return {"height": self.height.astype(np.float32),
                "origin_xy": np.asarray(self.geometry.origin_xy, dtype=np.float64),
                "resolution_m": np.float64(self.geometry.resolution_m),
                "obstacle": self.obstacle.copy()}

    # -------------------------------------------------------- traversability
    def slope_deg(self, baseline_m: float = 0.16) -> np.ndarray:
        """Surface slope (degrees), float32 (H, W), from central differences ``baseline_m`` apart.

        The height is first smoothed (Gaussian, sigma one cell) so centimetre
        roughness does not read as steep slope.
        """
        r = self.geometry.resolution_m
        k = max(1, int(round(baseline_m / (2 * r))))
        h = ndimage.gaussian_filter(self.height.astype(np.float64), 1.0, mode="nearest")
        hp = np.pad(h, k, mode="edge")
        gx = (hp[k:-k, 2 * k:] - hp[k:-k, :-2 * k]) / (2 * k * r)
        gy = (hp[2 * k:, k:-k] - hp[:-2 * k, k:-k]) / (2 * k * r)
        return np.degrees(np.arctan(np.hypot(gx, gy))).astype(np.float32)

    def step_m(self, span_m: float = 0.04) -> np.ndarray:
        """Largest height difference (m) within a square ``2*span_m`` wide around each cell, float32 (H, W)."""
        n = 2 * max(1, int(round(span_m / self.geometry.resolution_m))) + 1
        hmax = ndimage.maximum_filter(self.height, size=n, mode="nearest")
        hmin = ndimage.minimum_filter(self.height, size=n, mode="nearest")
        return (hmax - hmin).astype(np.float32)

    def traversable_mask(self, max_slope_deg: float = 20.0, max_step_m: float = 0.08,
                         h_max_m: float | None = None) -> np.ndarray:
        """Cells a rover may have under its footprint, bool (H, W).

        A cell is untraversable when it is a placed object taller than
        ``h_max_m`` above the bare ground (every object cell when ``h_max_m``
        is None), when its slope (:meth:`slope_deg`) exceeds ``max_slope_deg``,
        or when the height changes by more than ``max_step_m`` within 0.04 m
        of it (:meth:`step_m`: a kerb, a box edge, a ditch wall).
        """
        if h_max_m is None:
            obst = self.obstacle
        else:
            obst = self.obstacle & (np.abs(self.height - self.ground) > h_max_m)
        bad = obst | (self.slope_deg() > max_slope_deg) | (self.step_m() > max_step_m)
        return ~bad

    def clearance_m(self, max_slope_deg: float = 20.0, max_step_m: float = 0.08,
                    h_max_m: float | None = None) -> np.ndarray:
        """Distance (m) from each cell centre to the nearest untraversable cell, float32 (H, W)."""
        free = self.traversable_mask(max_slope_deg, max_step_m, h_max_m)
        return (ndimage.distance_transform_edt(free) * self.geometry.resolution_m).astype(np.float32)

    @cached_property
    def _default_clearance(self) -> np.ndarray:
        return self.clearance_m()

    def footprint_collides(self, xy, radius_m: float = 0.25) -> np.ndarray:
        """True where a disc of ``radius_m`` centred at world ``xy`` (N, 2) overlaps an untraversable cell.

        Uses the default thresholds (20 deg, 0.08 m, any object); points
        outside the world collide.  Returns bool (N,).
        """
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        i, j = self.geometry.world_to_index(xy)
        inside = self.geometry.contains(i, j)
        c = np.zeros(len(xy))
        c[inside] = self._default_clearance[i[inside], j[inside]]
        # clearance is centre-to-centre; half a cell of slack for the cell extent
        return ~inside | (c < radius_m + 0.5 * self.geometry.resolution_m)


def bilinear(grid: np.ndarray, geometry: GridGeometry, xy) -> np.ndarray:
    """Bilinear interpolation of a cell-centred grid at world points (edge values continue outside).

    Parameters
    ----------
    grid : ndarray (H, W)
    geometry : GridGeometry
    xy : array_like (..., 2)

    Returns
    -------
    ndarray float64 (...)
    """
    xy = np.asarray(xy, dtype=np.float64)
    r = geometry.resolution_m
    u = (xy[..., 0] - geometry.origin_xy[0]) / r - 0.5
    v = (xy[..., 1] - geometry.origin_xy[1]) / r - 0.5
    H, W = grid.shape
    u = np.clip(u, 0.0, W - 1.0)
    v = np.clip(v, 0.0, H - 1.0)
    j0 = np.minimum(np.floor(u).astype(np.int64), W - 2)
    i0 = np.minimum(np.floor(v).astype(np.int64), H - 2)
    fu = u - j0
    fv = v - i0
    g = grid
    top = g[i0, j0] * (1 - fu) + g[i0, j0 + 1] * fu
    bot = g[i0 + 1, j0] * (1 - fu) + g[i0 + 1, j0 + 1] * fu
    return top * (1 - fv) + bot * fv


# =================================================================== generation
def check_scenario(scenario: str) -> str:
    """``scenario`` if it is one of :data:`SCENARIOS`, else an :class:`InputError` listing them."""
    if scenario not in SCENARIOS:
        raise InputError("scenario", scenario, f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")
    return scenario


def make_world(scenario: str, seed: int = 0) -> World:
    """Generate a scenario's world, deterministically from ``seed``.

    Parameters
    ----------
    scenario : str
        One of :data:`SCENARIOS`.
    seed : int

    Raises
    ------
    InputError
        For an unknown scenario (the message lists the known ones).
    """
    check_scenario(scenario)
    seed = int(seed)
    rng = np.random.default_rng([seed, SCENARIOS.index(scenario), 20261213])
    b = _Builder(rng)
    goal = {"field": _field, "passage": _passage, "hidden_goal": _hidden_goal, "kerb": _kerb}[scenario](b, rng)
    return World(geometry=b.geom, height=b.height, obstacle=b.obstacle, scenario=scenario, seed=seed,
                 start_pose=(0.0, 0.0, 0.0), goal_xy=(float(goal[0]), float(goal[1])),
                 ground=b.ground, objects=b.objects, texture_seed=int(rng.integers(0, 2**31 - 1)))


class _Builder:
    """Mutable scratch state while a world is generated (loops over objects only)."""

    def __init__(self, rng, origin_xy=WORLD_ORIGIN_XY, size_m=WORLD_SIZE_M):
        r = RESOLUTION_M
        shape = (int(round(size_m[1] / r)), int(round(size_m[0] / r)))
        self.geom = GridGeometry(origin_xy, r, shape)
        self.X, self.Y = self.geom.cell_centers()
        self.relief, self.rough = _rough_ground(rng, self.geom, self.X, self.Y)
        self.ground = self.relief + self.rough
        self.height = self.ground.copy()
        self.obstacle = np.zeros(shape, dtype=bool)
        self.objects: list[dict] = []
        self.discs: list[tuple[float, float, float]] = []  # (x, y, radius) of placed objects
        self.keep_out: list[tuple[float, float, float]] = [(0.0, 0.0, 1.0)]  # start pose
        # demo corridor: robot path x in [-0.2, CLEAR_X_M], |y| <= 0.45, robot radius 0.25, margin 0.45
        self.corridor = (-1.0, CLEAR_X_M + 0.7, 1.15)

    # -- placement helpers
    def window(self, cx, cy, rad):
        """Index slices of the grid covering a disc, and the X, Y of that window."""
        i0, j0 = self.geom.world_to_index(np.array([cx - rad, cy - rad]))
        i1, j1 = self.geom.world_to_index(np.array([cx + rad, cy + rad]))
        H, W = self.geom.shape
        si = slice(max(int(i0), 0), min(int(i1) + 2, H))
        sj = slice(max(int(j0), 0), min(int(j1) + 2, W))
        return si, sj, self.X[si, sj], self.Y[si, sj]

    def is_free(self, x, y, rad, gap=0.75):
        x0, x1, hw = self.corridor
        dx = max(x0 - x, 0.0, x - x1)
        dy = max(abs(y) - hw, 0.0)
        if np.hypot(dx, dy) < rad or (x0 <= x <= x1 and abs(y) < hw + rad):
            return False
        for (kx, ky, kr) in self.keep_out:
            if np.hypot(x - kx, y - ky) < rad + kr:
                return False
        for (ox, oy, orad) in self.discs:
            if np.hypot(x - ox, y - oy) < rad + orad + gap:
                return False
        xmin, xmax, ymin, ymax = self.geom.extent
        return xmin + rad + 0.3 < x < xmax - rad - 0.3 and ymin + rad + 0.3 < y < ymax - rad - 0.3

    def ground_z(self, x, y):
        return float(bilinear(self.ground, self.geom, np.array([x, y])))

    def add_prism(self, kind, cx, cy, length, width, yaw, h):
        """A flat-topped rectangular prism (box or wall) ``h`` above the ground at its centre."""
        rad = 0.5 * np.hypot(length, width)
        si, sj, X, Y = self.window(cx, cy, rad)
        c, s = np.cos(yaw), np.sin(yaw)
        a = (X - cx) * c + (Y - cy) * s
        b = -(X - cx) * s + (Y - cy) * c
        inside = (np.abs(a) <= length / 2) & (np.abs(b) <= width / 2)
        top = self.ground_z(cx, cy) + h
        self.height[si, sj] = np.where(inside, np.maximum(self.height[si, sj], top), self.height[si, sj])
        self.obstacle[si, sj] |= inside
        self.objects.append({"kind": kind, "center": (float(cx), float(cy)), "size": (float(length), float(width)),
                             "yaw": float(yaw), "height_m": float(h), "top_z": float(top)})
        self.discs.append((cx, cy, rad))

    def add_rock(self, rng, cx, cy, h):
        """A lumpy dome ``h`` above the ground at its centre; footprint radii about 0.8-1.5 h (>= 0.18 m)."""
        ra = max(0.18, h * rng.uniform(0.9, 1.5))
        rb = max(0.16, ra * rng.uniform(0.65, 1.0))
        yaw = rng.uniform(0, np.pi)
        rad = max(ra, rb)
        si, sj, X, Y = self.window(cx, cy, rad)
        c, s = np.cos(yaw), np.sin(yaw)
        a = ((X - cx) * c + (Y - cy) * s) / ra
        b = (-(X - cx) * s + (Y - cy) * c) / rb
        rho2 = a * a + b * b
        lump = 1.0 + 0.12 * np.sin(3 * np.arctan2(b, a) + rng.uniform(0, 6.3)) * np.sqrt(np.minimum(rho2, 1))
        prof = np.clip(1.0 - rho2 * lump, 0.0, None) ** 0.55
        base = self.ground_z(cx, cy)
        z = base + h * prof
        inside = (prof > 0) & (z > self.ground[si, sj] + 0.005)
        self.height[si, sj] = np.where(inside, np.maximum(self.height[si, sj], z), self.height[si, sj])
        self.obstacle[si, sj] |= inside
        self.objects.append({"kind": "rock", "center": (float(cx), float(cy)), "size": (float(2 * ra), float(2 * rb)),
                             "yaw": float(yaw), "height_m": float(h), "top_z": float(base + h)})
        self.discs.append((cx, cy, rad))

    def add_ditch(self, cx, cy, length, width, depth, yaw):
        """A trench with steep (about 70 deg) sides, ``depth`` below the ground."""
        rad = 0.5 * np.hypot(length, width)
        si, sj, X, Y = self.window(cx, cy, rad)
        c, s = np.cos(yaw), np.sin(yaw)
        a = np.abs((X - cx) * c + (Y - cy) * s)
        b = np.abs(-(X - cx) * s + (Y - cy) * c)
        run = depth / np.tan(np.radians(70.0))
        frac = np.clip(np.minimum(length / 2 - a, width / 2 - b) / run, 0.0, 1.0)
        dz = depth * frac
        inside = dz > 0.005
        self.height[si, sj] -= dz
        self.ground[si, sj] -= dz
        self.obstacle[si, sj] |= inside
        self.objects.append({"kind": "ditch", "center": (float(cx), float(cy)), "size": (float(length), float(width)),
                             "yaw": float(yaw), "height_m": -float(depth),
                             "top_z": float(self.ground_z(cx, cy))})
        self.discs.append((cx, cy, rad))

    def scatter(self, rng, n_rocks, n_boxes, region, gap=0.75, tries=400):
        """Rocks and boxes (0.15-0.6 m tall) at free places of ``region`` (x0, x1, y0, y1)."""
        x0, x1, y0, y1 = region
        kinds = ["rock"] * n_rocks + ["box"] * n_boxes
        rng.shuffle(kinds)
        for kind in kinds:
            h = float(rng.uniform(0.15, 0.6))
            for _ in range(tries):
                x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
                if kind == "rock":
                    rad = max(0.18, h * 1.5)
                    if self.is_free(x, y, rad, gap):
                        self.add_rock(rng, x, y, h)
                        break
                else:
                    L, Wd = rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.7)
                    if self.is_free(x, y, 0.5 * np.hypot(L, Wd), gap):
                        self.add_prism("box", x, y, L, Wd, rng.uniform(0, np.pi / 2), h)
                        break


def _smooth_noise(rng, geom, X, Y, cell_m):
    """Unit-std smooth random field with correlation length ~``cell_m`` (cubic interpolation of a lattice)."""
    xmin, xmax, ymin, ymax = geom.extent
    nx = int(np.ceil((xmax - xmin) / cell_m)) + 4
    ny = int(np.ceil((ymax - ymin) / cell_m)) + 4
    lat = rng.standard_normal((ny, nx))
    u = (X - xmin) / cell_m + 1.5
    v = (Y - ymin) / cell_m + 1.5
    f = ndimage.map_coordinates(lat, [v.ravel(), u.ravel()], order=3, mode="nearest").reshape(X.shape)
    return f / max(float(f.std()), 1e-9)


def _rough_ground(rng, geom, X, Y):
    """Gentle relief (std ~4 cm, slopes <= ~5 deg, fading to 0 at the border) and ~5 mm roughness.

    Returns (relief, roughness), float64 (H, W) each.
    """
    relief = 0.7 * _smooth_noise(rng, geom, X, Y, 2.0) + 0.3 * _smooth_noise(rng, geom, X, Y, 0.9)
    relief *= 0.04
    gy, gx = np.gradient(relief, geom.resolution_m)
    smax = float(np.max(np.hypot(gx, gy)))
    lim = np.tan(np.radians(5.0))
    if smax > lim:
        relief *= lim / smax
    xmin, xmax, ymin, ymax = geom.extent
    d = np.minimum.reduce([X - xmin, xmax - X, Y - ymin, ymax - Y])
    taper = np.clip((d - 0.1) / 0.8, 0.0, 1.0)
    taper = taper * taper * (3 - 2 * taper)
    relief = relief * taper
    rough = ndimage.gaussian_filter(rng.standard_normal(X.shape), 1.5, mode="wrap")
    rough *= 0.005 / max(float(rough.std()), 1e-9)
    # the start area is at z = 0 on average (the recordings put the body at ground height)
    z0 = float(bilinear(relief + rough, geom, np.array([0.0, 0.0])))
    return relief - z0, rough


# ------------------------------------------------------------------ scenarios
def _field(b: _Builder, rng):
    goal = (rng.uniform(7.2, 8.0), rng.uniform(-1.5, 1.5))
    b.keep_out.append((goal[0], goal[1], 0.6))
    # ditch: 2-3 m long, across the way, leaving room to pass at one end
    L = rng.uniform(2.0, 3.0)
    side = rng.choice([-1.0, 1.0])
    cx, cy = rng.uniform(4.3, 5.6), side * rng.uniform(0.6, 1.6)
    b.add_ditch(cx, cy, L, rng.uniform(0.45, 0.6), rng.uniform(0.2, 0.3), np.pi / 2 + rng.uniform(-0.3, 0.3))
    b.scatter(rng, n_rocks=int(rng.integers(9, 13)), n_boxes=int(rng.integers(4, 7)), region=(0.8, 8.6, -4.5, 4.5))
    return goal


def _passage(b: _Builder, rng):
    xw = rng.uniform(3.6, 4.4)
    gap_w = rng.uniform(1.0, 1.2)
    yg = rng.uniform(-1.5, 1.5)
    th, h = 0.2, 0.8
    ymin, ymax = b.geom.extent[2], b.geom.extent[3]
    # cross wall in two pieces, leaving the gap
    lo, hi = yg - gap_w / 2, yg + gap_w / 2
    b.add_prism("wall", xw, 0.5 * (ymin + 0.2 + lo), th, lo - (ymin + 0.2), 0.0, h)
    b.add_prism("wall", xw, 0.5 * (hi + ymax - 0.2), th, ymax - 0.2 - hi, 0.0, h)
    # a short corridor beyond the gap (passage between two walls)
    cl = rng.uniform(1.0, 1.4)
    for y in (lo - th / 2, hi + th / 2):
        b.add_prism("wall", xw + cl / 2, y, cl + th, th, 0.0, h)
    b.discs[-4:] = []  # walls are kept clear by the band below, not as discs
    b.keep_out.append((xw - 1.0, yg, 0.9))
    b.keep_out.append((xw + cl + 0.8, yg, 0.9))
    # keep rocks off the walls
    b.wall_band = (xw - 0.6, xw + cl + 0.6)
    goal = (xw + cl + rng.uniform(1.8, 2.6), float(np.clip(yg + rng.uniform(-1.0, 1.0), -2.5, 2.5)))
    b.keep_out.append((goal[0], goal[1], 0.6))
    _scatter_avoiding_band(b, rng, n_rocks=int(rng.integers(4, 7)), n_boxes=int(rng.integers(2, 4)),
                           band=b.wall_band)
    return goal


def _scatter_avoiding_band(b, rng, n_rocks, n_boxes, band):
    regions = [(0.8, band[0], -4.5, 4.5), (band[1], 8.6, -4.5, 4.5)]
    for k in range(n_rocks + n_boxes):
        reg = regions[k % 2]
        if reg[1] - reg[0] < 0.8:
            continue
        is_rock = k < n_rocks
        b.scatter(rng, 1 if is_rock else 0, 0 if is_rock else 1, reg)


def _hidden_goal(b: _Builder, rng):
    xh = rng.uniform(3.8, 4.6)
    yc = rng.uniform(-0.4, 0.4)
    wl = rng.uniform(2.2, 2.8)
    th, h = 0.3, 1.0
    b.add_prism("wall", xh, yc, th, wl, 0.0, h)
    goal = (xh + rng.uniform(0.8, 1.1), yc + rng.uniform(-0.3, 0.3))
    b.keep_out.append((goal[0], goal[1], 0.5))
    # keep both ways around the wall open
    b.keep_out.append((xh, yc + wl / 2 + 0.8, 0.6))
    b.keep_out.append((xh, yc - wl / 2 - 0.8, 0.6))
    b.scatter(rng, n_rocks=int(rng.integers(5, 8)), n_boxes=int(rng.integers(2, 4)), region=(0.8, 8.6, -4.5, 4.5))
    return goal


def _kerb(b: _Builder, rng):
    xk = rng.uniform(3.4, 4.2)
    X, Y = b.X, b.Y
    # level relief near the kerb so the ramps have exactly their nominal slopes (plus roughness)
    fade = np.clip((np.abs(X - xk) - 1.3) / 1.0, 0.0, 1.0)
    lvl = float(bilinear(b.relief, b.geom, np.array([xk, 0.0])))
    g = lvl + (b.relief - lvl) * fade + b.rough
    dz = np.where(X >= xk, KERB_HEIGHT_M, 0.0)
    # two ramps of width ~1 m in front of the kerb, on opposite sides
    side = rng.choice([-1.0, 1.0])
    ramps = []
    for slope, yc in ((RAMP_GENTLE_DEG, side * rng.uniform(0.9, 2.2)),
                      (RAMP_STEEP_DEG, -side * rng.uniform(0.9, 2.2))):
        run = KERB_HEIGHT_M / np.tan(np.radians(slope))
        wr = rng.uniform(0.9, 1.1)
        rise = np.clip((X - (xk - run)) / run, 0.0, 1.0) * KERB_HEIGHT_M
        on = (np.abs(Y - yc) <= wr / 2) & (X < xk) & (X >= xk - run)
        dz = np.where(on, np.maximum(dz, rise), dz)
        ramps.append((slope, yc, run, wr))
    b.ground = g + dz
    b.height = b.ground.copy()
    b.objects.append({"kind": "kerb", "center": (float(xk), 0.0), "size": (0.0, float(WORLD_SIZE_M[1])),
                      "yaw": 0.0, "height_m": KERB_HEIGHT_M, "top_z": float(b.ground_z(xk + 0.3, 0.0))})
    for slope, yc, run, wr in ramps:
        b.objects.append({"kind": "ramp", "center": (float(xk - run / 2), float(yc)), "size": (float(run), float(wr)),
                          "yaw": 0.0, "height_m": KERB_HEIGHT_M, "top_z": float(b.ground_z(xk + 0.05, yc)),
                          "slope_deg": float(slope)})
        b.keep_out.append((xk - run / 2, yc, 0.5 * np.hypot(run, wr) + 0.5))
    b.keep_out.append((xk, 0.0, 0.4))
    goal = (xk + rng.uniform(1.3, 1.8), rng.uniform(-0.5, 0.5))
    b.keep_out.append((goal[0], goal[1], 0.6))
    b.kerb_x = xk
    # rocks/boxes away from the kerb line
    b.scatter(rng, n_rocks=int(rng.integers(4, 7)), n_boxes=int(rng.integers(1, 3)), region=(0.8, xk - 1.2, -4.5, 4.5))
    b.scatter(rng, n_rocks=int(rng.integers(2, 4)), n_boxes=int(rng.integers(1, 3)), region=(xk + 0.8, 8.6, -4.5, 4.5))
    return goal
