"""Grid geometry: the one place where world <-> index math lives.

Conventions (CONTRACTS.md, "Grids"): ``origin_xy`` is the world x, y of the
outer corner of cell [0, 0]; rows run along y and columns along x, so cell
[i, j] has its centre at ``x = origin_x + (j + 0.5) * size`` and
``y = origin_y + (i + 0.5) * size``.  Unknown is NaN in float layers and 0 in
class layers.  Like grid_map, many named layers share one geometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: units in the last place of a world coordinate's magnitude within which :meth:`GridGeometry.to_pixel`
#: puts a point on a pixel edge (a typed coordinate is within half a unit of what was meant; the
#: subtraction and division add a few more)
EDGE_ULPS = 4.0
#: pixels: the least distance from a pixel edge within which a point is on it (5e-11 m at 0.05 m cells;
#: :func:`pipeline.decomposition.segment_pixels` rounds pixel coordinates to this)
EDGE_SNAP_PX = 1e-9


@dataclass(frozen=True)
class GridGeometry:
    """Origin, cell size and shape of a 2-D world-aligned grid.

    Attributes
    ----------
    origin_xy : tuple of float
        World (x, y) in metres of the outer corner of cell [0, 0].
    resolution_m : float
        Cell edge length in metres.
    shape : tuple of int
        (rows, cols) = (cells along y, cells along x).
    """

    origin_xy: tuple[float, float]
    resolution_m: float
    shape: tuple[int, int]

    def __post_init__(self):
        object.__setattr__(self, "origin_xy", (float(self.origin_xy[0]), float(self.origin_xy[1])))
        object.__setattr__(self, "resolution_m", float(self.resolution_m))
        object.__setattr__(self, "shape", (int(self.shape[0]), int(self.shape[1])))
        if not self.resolution_m > 0:
            raise ValueError(f"resolution_m must be > 0, got {self.resolution_m}")
        if self.shape[0] < 0 or self.shape[1] < 0:
            raise ValueError(f"shape must be non-negative, got {self.shape}")

    # ------------------------------------------------------------------ size
    @property
    def rows(self) -> int:
        return self.shape[0]

    @property
    def cols(self) -> int:
        return self.shape[1]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the outer edges, metres."""
        x0, y0 = self.origin_xy
        r = self.resolution_m
        return (x0, x0 + self.cols * r, y0, y0 + self.rows * r)

    # ------------------------------------------------------------ conversions
    def world_to_index(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """Cell indices (i, j) containing world points.

        Parameters
        ----------
        xy : array_like, shape (..., 2)
            World x, y in metres.

        Returns
        -------
        i, j : ndarray of int64, shape (...)
            Row and column; may lie outside the grid (check with ``contains``).
        """
        p = np.floor(self.to_pixel(xy)).astype(np.int64)     # (a point on an edge: the cell above / right)
        return p[..., 1], p[..., 0]

    def to_pixel(self, xy) -> np.ndarray:
        """World metres (..., 2) -> continuous pixel coordinates (x = column, y = row) (..., 2), float64.

        A point within the round-off of its world coordinates of a pixel edge is put on the edge:
        :data:`EDGE_ULPS` units in the last place of ``|xy| + |origin|``, in pixels, and at least
        :data:`EDGE_SNAP_PX` (the planner's collision check snaps pixel coordinates so too).  The
        round-off is ~1e-13 px near the origin but 1.4e-7 px at a 4e6 m UTM northing (0.05 m cells),
        where a goal typed on an edge (``4000005.3``) came out 4e-9 px short of it and fell into the
        pixel on the other side (QA).  :meth:`world_to_index` floors this, so every part of the
        project puts a point on an edge in the same cell (the one above / right of it).
        """
        xy = np.asarray(xy, dtype=np.float64)
        o = np.asarray(self.origin_xy, dtype=np.float64)
        p = (xy - o) / self.resolution_m
        tol = np.maximum(EDGE_ULPS * np.finfo(np.float64).eps * (np.abs(xy) + np.abs(o)) / self.resolution_m,
                         EDGE_SNAP_PX)
        r = np.round(p)
        return np.where(np.abs(p - r) <= tol, r, p)

    def index_to_world(self, i, j) -> np.ndarray:
        """World (x, y) of cell centres; returns shape (..., 2) float64."""
        i = np.asarray(i, dtype=np.float64)
        j = np.asarray(j, dtype=np.float64)
        x = self.origin_xy[0] + (j + 0.5) * self.resolution_m
        y = self.origin_xy[1] + (i + 0.5) * self.resolution_m
        return np.stack(np.broadcast_arrays(x, y), axis=-1)

    def contains(self, i, j) -> np.ndarray:
        """True where (i, j) is inside the grid."""
        i = np.asarray(i)
        j = np.asarray(j)
        return (i >= 0) & (i < self.rows) & (j >= 0) & (j < self.cols)

    def contains_xy(self, xy) -> np.ndarray:
        """True where world points fall inside the grid."""
        return self.contains(*self.world_to_index(xy))

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """World x and y of every cell centre, each float64 of ``shape``."""
        x = self.origin_xy[0] + (np.arange(self.cols) + 0.5) * self.resolution_m
        y = self.origin_xy[1] + (np.arange(self.rows) + 0.5) * self.resolution_m
        return np.meshgrid(x, y)

    # -------------------------------------------------------------- derived
    def coarsen(self, factor: int) -> "GridGeometry":
        """The grid whose cells are ``factor`` x ``factor`` blocks of this one.

        Trailing rows/cols that do not fill a whole block are dropped.
        """
        factor = int(factor)
        if factor < 1:
            raise ValueError(f"factor must be >= 1, got {factor}")
        return GridGeometry(self.origin_xy, self.resolution_m * factor,
                            (self.rows // factor, self.cols // factor))

    def refine(self, factor: int) -> "GridGeometry":
        """The grid whose cells split each cell of this one into factor x factor."""
        factor = int(factor)
        if factor < 1:
            raise ValueError(f"factor must be >= 1, got {factor}")
        return GridGeometry(self.origin_xy, self.resolution_m / factor,
                            (self.rows * factor, self.cols * factor))

    def to_npz_fields(self, size_key: str = "resolution_m") -> dict:
        """The contract fields ``origin_xy`` and ``resolution_m``/``cell_size_m``."""
        return {"origin_xy": np.asarray(self.origin_xy, dtype=np.float64),
                size_key: np.float64(self.resolution_m)}

    @staticmethod
    def covering(xy_min, xy_max, resolution_m: float, anchor_xy=(0.0, 0.0)) -> "GridGeometry":
        """Smallest grid aligned to ``anchor_xy + k * resolution`` covering a box."""
        r = float(resolution_m)
        ax, ay = anchor_xy
        j0 = int(np.floor((xy_min[0] - ax) / r))
        i0 = int(np.floor((xy_min[1] - ay) / r))
        j1 = int(np.floor((xy_max[0] - ax) / r)) + 1
        i1 = int(np.floor((xy_max[1] - ay) / r)) + 1
        return GridGeometry((ax + j0 * r, ay + i0 * r), r, (max(i1 - i0, 0), max(j1 - j0, 0)))


def distance_to(sources: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance, in cells, from every cell centre to the nearest ``True`` cell's.

    Parameters
    ----------
    sources : ndarray of bool, shape (H, W)

    Returns
    -------
    ndarray of float32, shape (H, W)
        0 on the sources, inf everywhere when there is none.

    Notes
    -----
    OpenCV's ``distanceTransform(DIST_L2, DIST_MASK_PRECISE)`` (Felzenszwalb and Huttenlocher's
    exact algorithm): the values of ``scipy.ndimage.distance_transform_edt`` rounded to float32,
    in about a third of its time (800 x 800: 15 ms against 42 ms).  Compare with a radius through
    :func:`within` to get scipy's float64 answer exactly.
    """
    import cv2
    sources = np.asarray(sources, dtype=bool)
    if sources.size == 0 or not sources.any():
        return np.full(sources.shape, np.inf, np.float32)
    return cv2.distanceTransform((~sources).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def within(dist: np.ndarray, radius: float) -> np.ndarray:
    """``dist <= radius`` for distances from :func:`distance_to`, exactly as in float64.

    A distance between cell centres is the square root of an integer s, so it is within
    ``radius`` when s <= floor(radius**2); the float32 distances hold s to better than 0.5 below
    2000 cells, so the test is ``dist < sqrt(floor(radius**2) + 0.5)``.
    """
    if not radius >= 0:
        return np.zeros(np.shape(dist), bool)
    return dist < np.float32(np.sqrt(np.floor(float(radius) ** 2) + 0.5))
