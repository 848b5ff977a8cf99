"""Cell decomposition: partition, convexity (in the continuous sense), graph, known answers."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.benchmarks.planning import inflate, random_obstacles
from pipeline.decomposition import decompose, extract_runs, segment_pixels, segments_hit
from pipeline.grid import GridGeometry


def _geo(shape, res=0.05, origin=(0.0, 0.0)):
    return GridGeometry(origin, res, shape)


def _maps(n, size, seed):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        dens = (0.1, 0.2, 0.3)[k % 3]
        raw = random_obstacles((size, size), dens, rng, max_rect_px=size // 8, max_disc_px=size // 14)
        out.append(~inflate(raw, rng.uniform(0, 4)))
    return out


MAPS = _maps(9, 100, 1) + _maps(2, 200, 2)


# ---------------------------------------------------------------- rasteriser
def test_segment_pixels_is_a_supercover():
    """Every pixel a densely sampled segment visits is reported (and nothing far away)."""
    rng = np.random.default_rng(0)
    p0 = rng.uniform(0, 8, (300, 2))
    p1 = p0 + rng.normal(0, 3, (300, 2))
    p1[:20] = p0[:20] + rng.integers(-3, 4, (20, 2))          # axis- and corner-aligned cases
    p0[20:40] = np.round(p0[20:40])
    seg, i, j = segment_pixels(p0, p1)
    t = np.linspace(0, 1, 4001)
    for s in range(300):
        pts = p0[s] + t[:, None] * (p1[s] - p0[s])
        want = set(zip(np.floor(pts[:, 1]).astype(int).tolist(), np.floor(pts[:, 0]).astype(int).tolist()))
        got = set(zip(i[seg == s].tolist(), j[seg == s].tolist()))
        assert want <= got
        for gi, gj in got - want:  # extras only where the segment touches the pixel's edge
            d = np.hypot(np.clip(pts[:, 0], gj, gj + 1) - pts[:, 0], np.clip(pts[:, 1], gi, gi + 1) - pts[:, 1])
            assert d.min() < 1e-6


def test_segment_through_diagonal_gap_is_blocked():
    blocked = np.zeros((4, 4), dtype=bool)
    blocked[1, 1] = blocked[2, 2] = True        # touching corners at (2, 2)
    assert segments_hit([[1.5, 2.5]], [[2.5, 1.5]], blocked)[0]
    assert not segments_hit([[0.5, 0.5]], [[3.5, 0.5]], blocked)[0]
    assert segments_hit([[0.5, 0.5]], [[5.5, 0.5]], blocked)[0]   # leaves the grid


# ---------------------------------------------------------------- runs
def test_extract_runs_known_answer():
    free = np.array([[1, 1, 0, 1], [0, 0, 0, 0], [1, 1, 1, 1]], dtype=bool)
    r, a, b = extract_runs(free)
    assert r.tolist() == [0, 0, 2] and a.tolist() == [0, 3, 0] and b.tolist() == [1, 3, 3]


# ---------------------------------------------------------------- known answers
def test_empty_grid_is_one_rectangle():
    d = decompose(np.ones((30, 50), bool), _geo((30, 50), 0.1, (1.0, 2.0)))
    assert d.n_cells == 1 and d.n_edges == 0
    np.testing.assert_allclose(d.polygon(0), [[1, 2], [6, 2], [6, 5], [1, 5]])
    assert (d.labels == 0).all()


def test_square_obstacle_gives_four_cells():
    free = np.ones((40, 40), bool)
    free[10:20, 15:25] = False
    d = decompose(free, _geo(free.shape))
    assert d.n_cells == 4 and d.n_edges == 4
    below = d.labels[5, 5]
    above = d.labels[30, 5]
    left, right = d.labels[15, 5], d.labels[15, 30]
    assert {tuple(sorted(p)) for p in zip(d.edge_a.tolist(), d.edge_b.tolist())} == \
        {tuple(sorted(p)) for p in ((below, left), (below, right), (left, above), (right, above))}
    # the border between 'below' and 'left': y = 10 px, x in [0, 15) px
    e = [k for k in range(d.n_edges) if {d.edge_a[k], d.edge_b[k]} == {below, left}][0]
    np.testing.assert_allclose(d.edges[e].segment, [[0.0, 0.5], [0.75, 0.5]])
    np.testing.assert_allclose(d.edges[e].portal, d.edges[e].segment)   # rectangles: whole border
    assert set(d.neighbours(below)) == {left, right} and set(d.neighbours(above)) == {left, right}
    assert len(d.incident_edges(left)) == 2


def test_disc_sides_are_merged_into_trapezoids():
    """Steady slopes merge: a disc's flanks are cut into far fewer cells than rows."""
    n = 120
    yy, xx = np.mgrid[0:n, 0:n]
    free = (yy + 0.5 - 60) ** 2 + (xx + 0.5 - 60) ** 2 > 40 ** 2
    d = decompose(free, _geo(free.shape))
    assert d.n_cells < 40                   # 80 rows beside the disc on each side
    tall = (d.row1 - d.row0 + 1) >= 5
    assert (np.abs(d.left_s[tall]) + np.abs(d.right_s[tall]) > 0.1).any()  # sloped sides exist


# ---------------------------------------------------------------- properties
@pytest.mark.parametrize("k", range(len(MAPS)))
def test_partition_convexity_and_graph(k):
    free = MAPS[k]
    H, W = free.shape
    d = decompose(free, _geo(free.shape))
    lab = d.labels
    # disjoint (one label per pixel) and covering exactly the free pixels
    assert ((lab >= 0) == free).all()
    assert lab.max() == d.n_cells - 1 and np.unique(lab[lab >= 0]).size == d.n_cells
    assert np.bincount(lab[lab >= 0], minlength=d.n_cells).tolist() == d.n_pixels.tolist()
    # few, big cells
    assert d.n_cells < 0.05 * free.sum()
    rng = np.random.default_rng(k)
    for c in range(d.n_cells):
        r0, r1 = int(d.row0[c]), int(d.row1[c])
        rows = np.nonzero((lab == c).any(axis=1))[0]
        assert rows.min() == r0 and rows.max() == r1 and rows.size == r1 - r0 + 1
        poly = d.polygon_px(c)
        # the trapezoid is convex (counter-clockwise, non-degenerate) ...
        e = np.roll(poly, -1, axis=0) - poly
        cr = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        assert (cr >= -1e-9).all() and cr.max() > 0
        # ... spans every row of the cell with the minimum width ...
        L, R = d.sides_at(c, np.arange(r0, r1 + 2, dtype=float))
        assert (R - L >= 0.5 - 1e-9).all() or r0 == r1
        # ... and every straight segment between two of its points stays in the cell's pixels
        u = rng.uniform(1e-7, 1 - 1e-7, (40, 4))
        ys = r0 + u[:, :2] * (r1 + 1 - r0)
        l, r = d.sides_at(c, ys)
        xs = l + u[:, 2:] * (r - l)
        seg, i, j = segment_pixels(np.stack([xs[:, 0], ys[:, 0]], 1), np.stack([xs[:, 1], ys[:, 1]], 1))
        ok = (i >= 0) & (i < H) & (j >= 0) & (j < W)
        assert ok.all() and (lab[i, j] == c).all()
        # corners too (the trapezoid is closed): segments between its vertices shrunk by 1e-7 px
        cen = poly.mean(axis=0)
        v = cen + (poly - cen) * (1 - 1e-7)
        seg, i, j = segment_pixels(np.repeat(v, 4, 0), np.tile(v, (4, 1)))
        assert (lab[i, j] == c).all()
    # trapezoids miss only thin slivers of the free area
    area = sum(0.5 * ((d.sides_at(c, d.row0[c])[1] - d.sides_at(c, d.row0[c])[0]) +
                      (d.sides_at(c, d.row1[c] + 1)[1] - d.sides_at(c, d.row1[c] + 1)[0])) *
               (d.row1[c] - d.row0[c] + 1) for c in range(d.n_cells))
    assert area > 0.85 * free.sum()
    # edges are exactly the pairs of cells touching across a row boundary
    a, b = lab[:-1], lab[1:]
    m = (a >= 0) & (b >= 0) & (a != b)
    want = set(zip(a[m].tolist(), b[m].tolist()))
    got = list(zip(d.edge_a.tolist(), d.edge_b.tolist()))
    assert len(got) == len(set(got)) == len(want) and set(got) == want
    # side-by-side cells never touch (different runs of one row are separated by obstacles)
    h = (lab[:, :-1] >= 0) & (lab[:, 1:] >= 0) & (lab[:, :-1] != lab[:, 1:])
    assert not h.any()
    # each border: the overlap of the two runs on the line between their rows; the portal
    # is inside it and inside both trapezoids
    for e in range(d.n_edges):
        y = int(d.edge_y[e])
        ca, cb = int(d.edge_a[e]), int(d.edge_b[e])
        assert d.row1[ca] == y - 1 and d.row0[cb] == y
        cols = np.nonzero((lab[y - 1] == ca) & (lab[y] == cb))[0]
        assert d.edge_x0[e] == cols.min() and d.edge_x1[e] == cols.max() + 1 and cols.size == np.ptp(cols) + 1
        assert d.edge_x0[e] - 1e-9 <= d.portal_x0[e] and d.portal_x1[e] <= d.edge_x1[e] + 1e-9
        assert d.portal_x1[e] - d.portal_x0[e] >= 0.5 - 1e-9
        for c in (ca, cb):
            lo, hi = d.sides_at(c, y)
            assert lo - 1e-9 <= d.portal_x0[e] and d.portal_x1[e] <= hi + 1e-9


def test_world_coordinates_follow_the_grid_origin():
    free = np.ones((10, 10), bool)
    free[:, 5] = False
    d = decompose(free, _geo(free.shape, 0.2, (-1.0, 3.0)))
    polys = d.polygons()
    assert polys.shape == (2, 4, 2)
    xs = sorted(p[:, 0].min() for p in polys)
    np.testing.assert_allclose(xs, [-1.0, 0.2])
    assert d.cell_at([[-0.9, 3.1], [0.05, 3.1], [5.0, 5.0]]).tolist()[1:] == [-1, -1]


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError):
        decompose(np.ones((3, 4), bool), _geo((4, 3)))
