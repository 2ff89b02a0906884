"""The Voronoi diagram of balls against independent oracles."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from ballsets import groove_set, satellite_set
from oracle import brute_vertices, hidden_mask

from vdswarp import voronoi
from vdswarp.io import read_balls


def random_set(rng, n, regime):
    if regime == "overlapping":
        side = (n / 0.125) ** (1 / 3)
        return rng.uniform(0, side, (n, 3)), rng.uniform(0.5, 1.5, n)
    if regime == "ratio20":
        side = (n / 0.05) ** (1 / 3)
        return rng.uniform(0, side, (n, 3)), rng.uniform(0.1, 2.0, n)
    # non-overlapping: rejection sampling
    side = (n / 0.05) ** (1 / 3)
    c, r = [], []
    while len(c) < n:
        p = rng.uniform(0, side, 3)
        s = rng.uniform(0.3, 1.2)
        if all(np.linalg.norm(p - q) >= s + t for q, t in zip(c, r)):
            c.append(p)
            r.append(s)
    return np.array(c), np.array(r)


def assert_same_vertices(d, c, r):
    q, p, t = brute_vertices(c, r)
    assert d.vertex_balls.shape == q.shape, (len(d.vertex_radii), len(t))
    np.testing.assert_array_equal(d.vertex_balls, q)
    np.testing.assert_allclose(d.vertex_radii, t, atol=1e-7, rtol=1e-7)
    np.testing.assert_allclose(d.vertex_centers, p, atol=1e-7 * (1 + np.abs(p).max(initial=0.0)))
    np.testing.assert_array_equal(d.hidden, hidden_mask(c, r))


def assert_same_diagram(d1, d2):
    """Two diagrams of the same balls are identical (topology exactly, geometry to round-off)."""
    for name in ("hidden_by", "vertex_balls", "vertex_degree", "vertex_gen_indices", "edge_balls",
                 "edge_vertices", "edge_dirs", "closed_edges", "faces"):
        np.testing.assert_array_equal(getattr(d1, name), getattr(d2, name), err_msg=name)
    np.testing.assert_allclose(d1.vertex_centers, d2.vertex_centers, atol=1e-9)
    np.testing.assert_allclose(d1.vertex_radii, d2.vertex_radii, atol=1e-9)


REGIMES = ["overlapping", "nonoverlapping", "ratio20"]


@pytest.mark.parametrize("regime", REGIMES)
def test_random_sets_match_brute_force(regime):
    rng = np.random.default_rng({"overlapping": 1, "nonoverlapping": 2, "ratio20": 3}[regime])
    for k in range(84):
        n = 40 if k % 21 == 0 else int(rng.integers(5, 25))
        c, r = random_set(rng, n, regime)
        d = voronoi.build(c, r)
        assert_same_vertices(d, c, r)


def test_equal_radii_give_delaunay_tetrahedra():
    rng = np.random.default_rng(7)
    for _ in range(10):
        n = 25
        c = rng.uniform(0, 6, (n, 3))
        r = np.full(n, 0.4)
        d = voronoi.build(c, r)
        # independent: circumcentres of the quadruples, empty circumsphere over all centres
        import itertools

        tets = []
        for quad in itertools.combinations(range(n), 4):
            P = c[list(quad)]
            A = 2 * (P[1:] - P[0])
            bb = (P[1:] ** 2).sum(1) - (P[0] ** 2).sum()
            if abs(np.linalg.det(A)) < 1e-12:
                continue
            x = np.linalg.solve(A, bb)
            R = np.linalg.norm(x - P[0])
            if (np.linalg.norm(c - x, axis=1) >= R - 1e-9).all():
                tets.append(quad)
        assert sorted(tets) == sorted(map(tuple, d.vertex_balls))
        # vertex centre = circumcentre, radius = circumradius - r
        P = c[d.vertex_balls]
        R = np.linalg.norm(P - d.vertex_centers[:, None], axis=2)
        np.testing.assert_allclose(R - 0.4, np.repeat(d.vertex_radii[:, None], 4, 1), atol=1e-9)


def test_voronota_reference_gfp(shared):
    c, r = read_balls(shared / "data/balls/voronota_1ema_gfp.xyzr")
    ref = np.loadtxt(shared / "data/balls/voronota_1ema_gfp_reference_vertices.txt")
    d = voronoi.build(c, r)
    q = ref[:, :4].astype(np.int64)
    assert d.vertex_balls.shape == q.shape
    np.testing.assert_array_equal(d.vertex_balls, q)
    np.testing.assert_allclose(d.vertex_centers, ref[:, 4:7], atol=1e-6)
    np.testing.assert_allclose(d.vertex_radii, ref[:, 7], atol=1e-6)


def lattice(k, kind):
    g = np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    if kind == "fcc":
        g = np.concatenate([g, g + [0.5, 0.5, 0], g + [0.5, 0, 0.5], g + [0, 0.5, 0.5]])
    return g


def test_cubic_lattice_degenerate_vertices():
    k = 4
    c = lattice(k, "cubic")
    d = voronoi.build(c, np.full(len(c), 0.3))
    # one vertex per cube centre, reported once with its 8 generators
    expect = np.stack(np.meshgrid(*[np.arange(k - 1) + 0.5] * 3, indexing="ij"), -1).reshape(-1, 3)
    assert len(d.vertex_radii) == len(expect)
    got = d.vertex_centers[np.lexsort(np.round(d.vertex_centers, 6).T[::-1])]
    np.testing.assert_allclose(got, expect[np.lexsort(expect.T[::-1])], atol=1e-9)
    assert (d.vertex_degree == 8).all()
    np.testing.assert_allclose(d.vertex_radii, np.sqrt(3) / 2 - 0.3, atol=1e-9)
    for v in range(len(d.vertex_radii)):
        gens = d.vertex_generators(v)
        dist = np.linalg.norm(c[gens] - d.vertex_centers[v], axis=1)
        np.testing.assert_allclose(dist, np.sqrt(3) / 2, atol=1e-9)
    # never loses a neighbour: every axis neighbour (shared square face) is a neighbour
    for i in range(len(c)):
        nb = set(d.neighbors(i))
        for j in range(len(c)):
            if abs(np.linalg.norm(c[i] - c[j]) - 1.0) < 1e-9:
                assert j in nb


def test_fcc_lattice_holes():
    c = lattice(3, "fcc")
    d = voronoi.build(c, np.full(len(c), 0.2))
    inner = np.all((d.vertex_centers > 0.6) & (d.vertex_centers < 1.9), axis=1)
    deg = d.vertex_degree[inner]
    # interior: octahedral holes (6 balls, radius 1/2 - r) and tetrahedral holes (4, sqrt(3)/4 - r)
    assert set(np.unique(deg)) == {4, 6}
    np.testing.assert_allclose(d.vertex_radii[inner][deg == 6], 0.5 - 0.2, atol=1e-9)
    np.testing.assert_allclose(d.vertex_radii[inner][deg == 4], np.sqrt(3) / 4 - 0.2, atol=1e-9)
    # every interior ball has its 12 nearest neighbours
    for i in range(len(c)):
        if np.all((c[i] > 0.9) & (c[i] < 1.6)):
            near = np.nonzero(np.abs(np.linalg.norm(c - c[i], axis=1) - np.sqrt(0.5)) < 1e-9)[0]
            assert len(near) == 12
            assert set(near) <= set(d.neighbors(i))



def two_radius_lattice(seed):
    """A 5^3 cubic lattice (spacing 1) with radii 0.3 or 0.45 at random."""
    c = lattice(5, "cubic")
    return c, np.random.default_rng(seed).choice([0.3, 0.45], len(c))


@pytest.mark.parametrize("seed", [0, 1])
def test_two_radius_cubic_lattice(seed):
    # a seed slide in a lattice plane met a third ball whose two tangent spheres are mirrored in
    # that plane (same radius); the mirror image behind the slide, not empty, was taken as the
    # seed and tracing ran away (700k bogus vertices)
    c, r = two_radius_lattice(seed)
    d = voronoi.build(c, r)
    assert len(d.vertex_radii) < 3 * len(c)
    assert _empty_and_tangent(d, c, r, all_generators=True)
    for i in range(len(c)):
        axis = np.nonzero(np.abs(np.linalg.norm(c - c[i], axis=1) - 1.0) < 1e-9)[0]
        assert set(axis) <= set(d.neighbors(i))


def test_two_radius_lattice_crop_against_the_oracle():
    # 12 balls of the seed-0 lattice that ran away; the oracle cannot solve coplanar quadruples:
    # every one of its spheres must be ours, every extra one independently tangent and empty
    c, r = two_radius_lattice(0)
    sub = np.array([70, 71, 75, 98, 100, 102, 113, 114, 115, 116, 117, 118])
    cs, rs = c[sub], r[sub]
    ds = voronoi.build(cs, rs)
    assert _empty_and_tangent(ds, cs, rs, all_generators=True)
    q, P, T = brute_vertices(cs, rs)
    ours = {tuple(np.round(np.r_[p, t], 7)) for p, t in zip(ds.vertex_centers, ds.vertex_radii)}
    assert {tuple(np.round(np.r_[p, t], 7)) for p, t in zip(P, T)} <= ours


@pytest.mark.parametrize("seed", [1, 5])
def test_update_on_partly_exact_lattice_equals_build(seed):
    # half of a two-radius lattice exact (degenerate vertices), half moved: update must still
    # equal build (it re-builds around degenerate vertices, whose edges depend on the work order)
    c, r = two_radius_lattice(seed)
    rng = np.random.default_rng(seed)
    d0 = voronoi.build(c, r)
    for amp in (0.0, 1e-3, 0.05):
        c2 = c + amp * rng.normal(size=c.shape)
        c2[: len(c) // 2] = c[: len(c) // 2]
        assert_same_diagram(d0.update(c2), voronoi.build(c2, r))


def test_coplanar_centres():
    rng = np.random.default_rng(3)
    c = np.column_stack([rng.uniform(0, 5, (20, 2)), np.zeros(20)])
    r = rng.uniform(0.3, 0.8, 20)
    d = voronoi.build(c, r)
    assert len(d.vertex_radii) > 0
    # each vertex is an empty tangent sphere; they come in mirror pairs about z = 0
    f = np.linalg.norm(c[None] - d.vertex_centers[:, None], axis=2) - r[None] - d.vertex_radii[:, None]
    assert f.min() > -1e-9
    np.testing.assert_allclose(np.take_along_axis(f, d.vertex_balls, 1), 0, atol=1e-9)
    key = lambda p, t: tuple(np.round(np.r_[p[:2], abs(p[2]), t], 7))  # noqa: E731
    ups = sorted(key(p, t) for p, t in zip(d.vertex_centers, d.vertex_radii) if p[2] > 1e-9)
    downs = sorted(key(p, t) for p, t in zip(d.vertex_centers, d.vertex_radii) if p[2] < -1e-9)
    assert ups == downs


def _planar_vertices(c, r, z0):
    """Oracle for centres on the plane z = z0: every quadruple's in-plane centre and radius from
    the 3x3 linear system, the height from the remaining quadratic (two mirrored vertices), kept
    when no other ball enters. Sorted (quadruple, rounded sphere) tuples."""
    import itertools

    out = []
    n = len(r)
    for q in itertools.combinations(range(n), 4):
        x, y, rr = c[list(q), 0], c[list(q), 1], r[list(q)]
        M = np.column_stack([2 * (x[1:] - x[0]), 2 * (y[1:] - y[0]), 2 * (rr[1:] - rr[0])])
        if abs(np.linalg.det(M)) < 1e-9:
            continue
        rhs = (x[1:] ** 2 + y[1:] ** 2 - rr[1:] ** 2) - (x[0] ** 2 + y[0] ** 2 - rr[0] ** 2)
        X, Y, T = np.linalg.solve(M, rhs)
        h2 = (rr[0] + T) ** 2 - (X - x[0]) ** 2 - (Y - y[0]) ** 2
        if T < -rr.min() or h2 <= 1e-12:
            continue
        for h in (np.sqrt(h2), -np.sqrt(h2)):
            P = np.array([X, Y, z0 + h])
            g = np.linalg.norm(c - P, axis=1) - r - T
            g[list(q)] = np.inf
            if g.min() > 1e-9:
                out.append(q + tuple(np.round(np.r_[P, T], 6)))
    return sorted(out)


@pytest.mark.parametrize("z0", [0.0, 1.0, -2.3, 0.37])
def test_coplanar_centres_off_the_origin_match_planar_oracle(z0):
    # the two vertices of a coplanar quadruple have one radius; their canonical root order came
    # from round-off (and differed between the quadruple's four systems), so away from z = 0 a
    # mirror pair could get one key and be merged (lost vertices, vertices ending 8 half-edges)
    rng = np.random.default_rng(11)
    n = 24
    c = np.column_stack([rng.uniform(0, 9, (n, 2)), np.full(n, z0)])
    r = rng.uniform(0.3, 1.0, n)
    d = voronoi.build(c, r)
    got = sorted(tuple(q) + tuple(np.round(np.r_[p, t], 6))
                 for q, p, t in zip(d.vertex_balls.tolist(), d.vertex_centers, d.vertex_radii))
    assert got == _planar_vertices(c, r, z0)
    ev = d.edge_vertices
    assert (np.bincount(ev[ev >= 0], minlength=len(d.vertex_radii)) == 4).all()
    # update (even without motion) orders the equal-radius twins as build does
    assert_same_diagram(d.update(c.copy()), d)


@pytest.mark.parametrize("scale", [1e-9, 1e6, 1e12])
def test_diagram_does_not_depend_on_units(scale):
    # a tangent-root test once compared the quadratic's coefficients, which have different
    # dimensions: from a scale of ~1e5 on, roots were lost and non-empty vertices reported
    rng = np.random.default_rng(0)
    c, r = rng.uniform(0, 6, (17, 3)), rng.uniform(0.3, 1.0, 17)
    d1 = voronoi.build(c, r)
    ds = voronoi.build(c * scale, r * scale)
    for name in ("vertex_balls", "edge_balls", "edge_vertices", "closed_edges", "faces", "hidden_by"):
        np.testing.assert_array_equal(getattr(ds, name), getattr(d1, name), err_msg=name)
    np.testing.assert_allclose(ds.vertex_radii / scale, d1.vertex_radii, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("scale, offset", [(1.0, 3e9), (1.0, 1e10), (1e-22, 0.0), (1e54, 0.0), (1e160, 0.0),
                                           (1e-6, 1e3)])
def test_far_offsets_and_extreme_scales_work_in_a_local_frame(scale, offset):
    """Balls 3e9..1e10 from the origin (unit balls kept ~6 digits: 8-71 entered vertices) and
    scales of 1e-22 (no vertex), 1e54 or 1e160 (squares overflow) give the diagram of the set
    near the origin at unit scale; update and insert equal build there too."""
    rng = np.random.default_rng(0)
    c, r = rng.uniform(0, 4, (10, 3)), rng.uniform(0.5, 1.0, 10)
    d1 = voronoi.build(c, r)
    cs, rs = c * scale + offset, r * scale
    ds = voronoi.build(cs, rs)
    for name in ("vertex_balls", "edge_balls", "edge_vertices", "closed_edges", "faces", "hidden_by"):
        np.testing.assert_array_equal(getattr(ds, name), getattr(d1, name), err_msg=name)
    # (the centres themselves are rounded to the offset's float spacing: 2e-6 at 1e10)
    np.testing.assert_allclose(ds.vertex_radii / scale, d1.vertex_radii, rtol=1e-6,
                               atol=1e3 * np.spacing(max(offset, 1.0)) / scale)
    assert ds.centers is not None and np.array_equal(ds.centers, cs)
    moved = cs + rng.normal(scale=0.01, size=cs.shape) * rs[:, None]
    np.testing.assert_array_equal(ds.update(moved).vertex_balls, voronoi.build(moved, rs).vertex_balls)
    extra = cs[:2] + 0.3 * rs[:2, None]
    np.testing.assert_array_equal(ds.insert(extra, rs[:2]).vertex_balls,
                                  voronoi.build(np.vstack([cs, extra]), np.r_[rs, rs[:2]]).vertex_balls)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_huge_ball_under_tiny_ones(seed):
    # a floor ball of radius 1000 under balls of radius 0.005-0.02: the start of a trace, solved in
    # another system, lay 1e-6..1e-4 off its own root for the left-out ball, which a 1e-7 window
    # let through as the arc's end (edges from a vertex back to itself, update != build)
    rng = np.random.default_rng(seed)
    n = 30
    c, r = rng.uniform(0, 8, (n, 3)), rng.uniform(0.005, 0.02, n)
    c[0], r[0] = [4.0, 4.0, -1001.0], 1000.0
    d = voronoi.build(c, r)
    assert _four_edge_ends(d)
    f = np.linalg.norm(c[None] - d.vertex_centers[:, None], axis=2) - r[None] - d.vertex_radii[:, None]
    np.put_along_axis(f, d.vertex_balls, np.inf, axis=1)
    assert f.min() > 0.0  # every vertex sphere empty (no other ball within round-off of it)
    c2 = c + rng.normal(size=c.shape) * 0.002
    # same topology; the geometry agrees to the precision this size ratio leaves (vertices whose
    # four systems all lose digits keep their traced coordinates), ~1e-7 of the big radius
    u, b = d.update(c2), voronoi.build(c2, r)
    for name in ("hidden_by", "vertex_balls", "edge_balls", "edge_vertices", "closed_edges", "faces"):
        np.testing.assert_array_equal(getattr(u, name), getattr(b, name), err_msg=name)
    np.testing.assert_allclose(u.vertex_centers, b.vertex_centers, atol=1e-7 * 1000)


def test_one_ball_far_away():
    rng = np.random.default_rng(3)
    c, r = rng.uniform(0, 10, (300, 3)), rng.uniform(0.5, 1.5, 300)
    c[0] += 1000.0
    assert _four_edge_ends(voronoi.build(c, r))


def _stray_set(rng, n, k):
    """n random overlapping balls and k stray ones 1e2..1e6 away (along one axis or not)."""
    c, r = random_set(rng, n, "overlapping")
    u = rng.normal(size=(k, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    far = u * 10.0 ** rng.uniform(2, 6, (k, 1))
    if rng.uniform() < 0.5:
        far[:, 1:] = rng.uniform(0, 5, (k, 2))
    return np.vstack([c, c.mean(axis=0) + far]), np.append(r, rng.uniform(0.5, 1.5, k))


def test_stray_balls_far_away_match_brute_force():
    """The grid spans the dense part and puts stray balls in its boundary cells (a 3,000-ball
    build with one more ball 1e6 away took 7.1 s instead of 0.7: every ball shared a few cells)."""
    rng = np.random.default_rng(17)
    for _ in range(12):
        c, r = _stray_set(rng, int(rng.integers(16, 34)), int(rng.integers(1, 3)))
        lo, hi = voronoi._dense_box(c, c.min(axis=0), c.max(axis=0))
        assert (hi - lo < np.ptp(c, axis=0)).any()  # the grid leaves the stray balls out
        assert_same_vertices(voronoi.build(c, r), c, r)


def test_grid_of_the_dense_part_gives_the_diagram_of_the_whole_box(monkeypatch):
    rng = np.random.default_rng(23)
    for n in (300, 1200):
        c, r = _stray_set(rng, n, 3)
        lo, hi = voronoi._dense_box(c, c.min(axis=0), c.max(axis=0))
        assert (hi - lo).max() < 1e2 < np.ptp(c, axis=0).max()  # the stray balls are left out
        trimmed = voronoi.build(c, r)
        with monkeypatch.context() as m:
            m.setattr(voronoi, "_dense_box", lambda x, lo, hi: (lo, hi))
            whole = voronoi.build(c, r)
        assert_same_diagram(trimmed, whole)


def test_axis_bounds_give_one_cell_per_gap():
    """Cells h wide over the occupied stretches of an axis, one empty cell over each gap, every
    coordinate in its cell by the kernels' rule (the last cell whose lower bound is <= x)."""
    rng = np.random.default_rng(31)
    xs = np.concatenate([rng.uniform(0, 10, 50), rng.uniform(100, 105, 30), rng.uniform(1000, 1003, 20)])
    xs = np.sort(xs)
    xs -= xs[0]
    h = 1.0
    s, e = voronoi._axis_stretches(xs, float(xs[-1]), h)
    assert len(s) == 3
    b = voronoi._axis_bounds(s, e, h)
    assert (np.diff(b) > 0).all() and b[0] == 0.0
    i = np.searchsorted(b[:-1], xs, side="right") - 1
    assert ((b[i] <= xs) & (xs < b[i + 1])).all()
    width = np.diff(b)
    used = np.bincount(i, minlength=len(width)) > 0
    np.testing.assert_allclose(width[used], h)
    assert (width > 4 * h).sum() == 2 and not used[width > 4 * h].any()
    assert len(width) < 30  # 1003 / h uniform cells otherwise


def test_clusters_far_apart_match_brute_force(monkeypatch):
    """Two small clusters 400..2000 apart, on a grid with a cell per gap (a gap there is any
    stretch of more than one cell with no centre, so small sets get them too): the diagram is
    that of the brute-force oracle."""
    monkeypatch.setattr(voronoi, "_GAP_CELLS", 1.0)
    monkeypatch.setattr(voronoi, "_FORCE_BOUNDS", True)
    rng = np.random.default_rng(37)
    for k in range(10):
        a, ra = random_set(rng, int(rng.integers(8, 20)), "overlapping")
        b, rb = random_set(rng, int(rng.integers(8, 20)), "nonoverlapping" if k % 2 else "overlapping")
        u = rng.normal(size=3)
        c = np.vstack([a, b + 10.0 ** rng.uniform(2.6, 3.3) * u / np.linalg.norm(u)])
        r = np.append(ra, rb)
        g = voronoi._make_grid(c, r, "cpu")
        bounds = g.struct.bounds.numpy()
        nx, ny = g.struct.nx, g.struct.ny
        axes = (bounds[:nx + 1], bounds[nx + 1:nx + ny + 2], bounds[nx + ny + 2:])
        assert g.struct.uniform == 0 and any(not np.allclose(np.diff(x), g.h) for x in axes)  # a gap cell
        assert_same_vertices(voronoi.build(c, r), c, r)


def test_clusters_far_apart_get_cells_as_fine_as_one_cluster(monkeypatch):
    """Two clusters 1e3 and 1e5 apart: a uniform grid over both held hundreds of balls a cell
    (two clusters of 5,000 balls 1e4 apart took 11 s against 1 s for one of 10,000); with a cell
    per gap a cell holds a few, and the diagram is the one the uniform grid gives."""
    rng = np.random.default_rng(41)
    for offset in (1e3, 1e5):
        a, ra = random_set(rng, 500, "overlapping")
        b, rb = random_set(rng, 400, "overlapping")
        c = np.vstack([a, b + offset * np.array([1.0, 0.3, -0.2])])
        r = np.append(ra, rb)
        g = voronoi._make_grid(c, r, "cpu")
        assert g.struct.uniform == 0 and np.diff(g.struct.cell_start.numpy()).max() <= 40
        fine = voronoi.build(c, r)
        with monkeypatch.context() as m:
            m.setattr(voronoi, "_gap_grid", lambda *args: None)
            assert np.diff(voronoi._make_grid(c, r, "cpu").struct.cell_start.numpy()).max() > 100
            coarse = voronoi.build(c, r)
        assert_same_diagram(fine, coarse)
        moved = c + rng.normal(scale=0.01, size=c.shape)
        assert_same_diagram(fine.update(moved), coarse.update(moved))


def test_cell_bounds_path_gives_the_same_diagram(monkeypatch, shared):
    """The kernels' non-uniform path (cell bounds, a binary search per coordinate) on sets without
    gaps, forced: the same diagrams as the uniform path (floor(x / h))."""
    rng = np.random.default_rng(43)
    g = np.stack(np.meshgrid(*[np.arange(5)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    sets = [random_set(rng, 600, "overlapping"), random_set(rng, 300, "ratio20"),
            (2.0 * g, np.full(len(g), 0.7)),
            read_balls(shared / "data" / "balls" / "voronota_1ema_gfp.xyzr")]
    for c, r in sets:
        uniform = voronoi.build(c, r)
        with monkeypatch.context() as m:
            m.setattr(voronoi, "_FORCE_BOUNDS", True)
            assert voronoi._make_grid(c, r, "cpu").struct.uniform == 0
            bounds = voronoi.build(c, r)
        assert_same_diagram(uniform, bounds)


@pytest.mark.parametrize("n_a, n_b, seed, offset", [(30, 20, 0, 1e4), (20, 14, 1, 1e4), (20, 14, 1, 3e4),
                                                   (20, 14, 3, 3e4)])
def test_two_far_clusters(n_a, n_b, seed, offset):
    """Two dense clumps of overlapping balls 1e4..3e4 x their size apart (each set failed before:
    the spheres spanning the clumps, 1e4-1e5 across, were solved from the corner of a thin
    triangle of centres and 5 digits were lost; traces then missed balls, and up to 4,000 vertex
    spheres were not empty, inside a clump too). Brute force: every vertex empty and tangent;
    each clump's own small vertices are those of the clump built alone."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, (n_a / 1.1) ** (1 / 3), (n_a, 3))
    b = rng.uniform(0, (n_b / 1.1) ** (1 / 3), (n_b, 3))
    r = rng.uniform(0.5, 1.5, n_a + n_b)
    u = rng.normal(size=3)
    c = np.concatenate([a, b + offset * u / np.linalg.norm(u)])
    d = voronoi.build(c, r)
    assert _empty_and_tangent(d, c, r)
    assert _four_edge_ends(d)
    for part in (np.arange(n_a), np.arange(n_a, n_a + n_b)):
        alone = voronoi.build(c[part], r[part])
        small = alone.vertex_radii < 100.0
        want = {tuple(q) for q in part[alone.vertex_balls[small]]}
        mine = np.isin(d.vertex_balls, part).all(axis=1) & (d.vertex_radii < 100.0)
        assert {tuple(q) for q in d.vertex_balls[mine]} == want


def test_double_roots_at_a_vertex_decide_by_the_sign_ahead():
    """A ball tangent at the start of a traced arc with a zero rate there (a double root) enters
    or not by its second-order term. Five coplanar balls whose in-plane sphere touches four of
    them, the same with the fifth ball off the plane, and three collinear centres with a small
    ball between two equal ones on an overlapping lattice each got vertices that a ball entered
    by 0.3-0.9 (the rate's sign alone decided). Brute force: every vertex empty and tangent; no
    vertex of the oracle missing."""
    c = np.array([[0, 0, 3], [0, 1, 1], [0, 1, 3], [0, 2, 3], [0, 3, 0]], float)
    r = np.array([1.0, 1.0, 0.5, 1.0, 1.0])
    d = voronoi.build(c, r)
    assert _empty_and_tangent(d, c, r)
    c2 = c.copy()
    c2[4, 0] = 0.5
    d2 = voronoi.build(c2, r)
    assert _empty_and_tangent(d2, c2, r)
    # (the oracle cannot solve the four coplanar centres' double root: it may only lack that one)
    assert {tuple(q) for q in brute_vertices(c2, r)[0]} <= {tuple(q) for q in d2.vertex_balls}
    rng = np.random.default_rng(0)
    g = np.unique(rng.integers(0, 9, (400, 3)).astype(float), axis=0)
    rr = rng.choice([0.5, 1.0], len(g))
    d3 = voronoi.build(g, rr)
    assert _empty_and_tangent(d3, g, rr)


def test_seed_slides_keep_their_own_root_on_nearly_coplanar_balls():
    """Five balls of a two-radius lattice jittered by 1e-6 (nearly coplanar): a seed's slide over a
    face took a near-singular cut's meaningless root (a radius off its balls) and the seed then
    re-solved the cut and picked a root by its slide coordinate (both lay at one); traces from
    those seeds reported a vertex that a ball entered by half its radius. Oracle: one vertex."""
    g = np.array([[0.0, 0.0, 2.0], [0.0, 1.0, 2.0], [1.0, 2.0, 2.0], [2.0, 2.0, 1.0], [2.0, 2.0, 2.0]])
    jit = 1e-6 * np.array([[-0.12853466, 1.36646347, -0.66519467], [0.22019512, -1.00961818, -0.20917557],
                           [-0.25857255, 1.58347288, 1.32036099], [1.68910745, -0.28738771, 1.57440828],
                           [-0.43278585, -0.73548329, 0.24978537]])
    c, r = g + jit, np.array([1.0, 0.5, 1.0, 1.0, 1.0])
    d = voronoi.build(c, r)
    q, _, t = brute_vertices(c, r)
    assert {tuple(x) for x in d.vertex_balls} == {tuple(x) for x in q}
    np.testing.assert_allclose(np.sort(d.vertex_radii), np.sort(t), rtol=1e-9)
    assert _empty_and_tangent(d, c, r)


@pytest.mark.parametrize("seed", [0, 1, 2, 17, 18, 29, 55])
def test_two_radius_lattice_jittered_by_1e6_has_empty_vertices(seed):
    """A full 3 x 3 x 3 lattice of balls of radii 0.5 and 1.0 moved by 1e-6: near-singular cuts gave
    roots tangent to two of the four balls only (1e-4 off the others) and seeds that balls
    entered; ~3,200 of ~3,250 vertex spheres were entered (seed 0). Seeds 17-55: a missed root
    still let traces run through spheres a ball enters (133 of 222, 30 of 107, 6 of 87, 21 of 97
    vertices); such a build now restarts keeping empty spheres only. Brute force: all empty and
    tangent."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(3.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    r = rng.choice([0.5, 1.0], len(g))
    c = g + 1e-6 * rng.normal(size=g.shape)
    d = voronoi.build(c, r)
    assert _empty_and_tangent(d, c, r)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lattice_of_equal_balls_jittered_by_1e4_has_no_self_loops(seed):
    """A 6 x 6 x 6 lattice of equal balls moved by 1e-4: four nearly collinear balls along the
    lattice's outer rows have a vertex sphere of ~1e5, known to ~2e-3 only. A trace from it took
    the start's own root again as the arc's end (with equal radii the other root is the same point
    at t < 0, and the nearest-root choice picked that one): 7-14 edges from a vertex back to
    itself, 5-12 vertices not ending four edges, and edge rows that changed with the input order.
    Equal radii: every vertex ends exactly four edges, all spheres empty (brute force), and a
    permuted input gives the same edges."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(6)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    c, r = 2.0 * g + rng.normal(scale=1e-4, size=g.shape), np.full(len(g), 0.7)
    d = voronoi.build(c, r)
    assert (d.vertex_degree == 4).all() and _four_edge_ends(d)
    assert not ((d.edge_vertices[:, 0] == d.edge_vertices[:, 1]) & (d.edge_vertices[:, 0] >= 0)).any()
    assert _empty_and_tangent(d, c, r)
    perm = rng.permutation(len(r))
    dp = voronoi.build(c[perm], r[perm])
    vp = np.sort(perm[dp.vertex_balls], axis=1)
    np.testing.assert_array_equal(vp[_lex(vp)], d.vertex_balls[_lex(d.vertex_balls)])
    ep = np.sort(perm[dp.edge_balls], axis=1)
    np.testing.assert_array_equal(ep[_lex(ep)], d.edge_balls[_lex(d.edge_balls)])


def test_update_of_a_jittered_lattice_never_traces_from_a_kept_vertex_a_ball_entered():
    """The 6 x 6 x 6 lattice of equal balls (seed 5), moved by 1e-5: an old vertex of four nearly
    collinear balls (a sphere of ~7e4 known to ~2e-3) was kept with a fifth ball on it to 1e-10,
    and the traces from it ran through spheres that ball enters (six new vertices, one entered by
    2.0). The new vertices of an update are checked; such an update is a build."""
    rng = np.random.default_rng(5)
    g = np.stack(np.meshgrid(*[np.arange(6)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    c, r = 2.0 * g + rng.normal(scale=1e-4, size=g.shape), np.full(len(g), 0.7)
    d = voronoi.build(c, r)
    c2 = c + rng.normal(size=c.shape) * 1e-5
    du, db = d.update(c2), voronoi.build(c2, r)
    for k in ("vertex_balls", "edge_balls", "edge_vertices", "closed_edges", "faces"):
        np.testing.assert_array_equal(getattr(du, k), getattr(db, k))
    assert _empty_and_tangent(du, c2, r)


@pytest.mark.parametrize("jitter", [0.0, 1e-7, 1e-5])
def test_collinear_triple_of_different_radii_joins_its_two_vertices(jitter):
    """Balls 1, 2, 3 on one line (radii 1.0, 0.5, 0.5): their trisector is a circle about the line
    (t = 2.25 when exact), a thin ellipse when moved by 1e-7..1e-5, and ball 0 enters one arc of
    it. The kernels found no curve (exact) or lost the cuts (thin): the edge (1, 2, 3) came out
    as two unbounded edges. The quadruple's two vertices (brute force) must be joined by it."""
    rng = np.random.default_rng(3)
    c0 = np.array([[3, 2, 3.0], [3, 3, 0.0], [3, 3, 1.0], [3, 3, 3.0]])
    c = c0 + rng.normal(scale=jitter, size=(4, 3))
    r = np.array([0.5, 1.0, 0.5, 0.5])
    d = voronoi.build(c, r)
    # oracle (the brute-force one skips such near-singular systems): exact for the collinear set
    # -- balls 1, 2, 3 fix z and t (two linear equations), ball 0 cuts the circle x, y around
    # (3, 3) -- then Newton on the four tangency equations of the moved set
    M = np.array([[-2.0 * (1 - 0), -2.0 * (0.5 - 1.0)], [-2.0 * (3 - 0), -2.0 * (0.5 - 1.0)]])
    z, t = np.linalg.solve(M, [0.25 - 1.0 - 1.0, 0.25 - 1.0 - 9.0])
    rho2 = (1.0 + t) ** 2 - z * z  # circle radius^2 about the axis at height z
    # ball 0 at (3, 2, 3): (x-3)^2 + (y-2)^2 + (z-3)^2 = (0.5 + t)^2 with (x-3)^2 + (y-3)^2 = rho2
    y = 3.0 + (rho2 + 1.0 + (z - 3.0) ** 2 - (0.5 + t) ** 2) / -2.0
    want = []
    for sx in (-1.0, 1.0):
        x = np.array([3.0 + sx * np.sqrt(rho2 - (y - 3.0) ** 2), y, z, t])
        for _ in range(20):
            g = np.linalg.norm(x[:3] - c, axis=1)
            J = np.column_stack([(x[:3] - c) / g[:, None], -np.ones(4)])
            x = x - np.linalg.solve(J, g - r - x[3])
        want.append(x[3])
    assert len(d.vertex_radii) == 2
    np.testing.assert_allclose(np.sort(d.vertex_radii), np.sort(want), rtol=1e-9)
    rows = [k for k in range(len(d.edge_balls)) if d.edge_balls[k].tolist() == [1, 2, 3]]
    assert len(rows) == 1 and sorted(d.edge_vertices[rows[0]].tolist()) == [0, 1]
    assert _four_edge_ends(d)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_two_radius_lattice_jittered_by_1e5_is_consistent(seed):
    """A 4 x 4 x 4 cubic lattice of radii 0.5 / 1.0 moved by 1e-5: its rows are nearly collinear
    triples of different radii, whose edges were unbounded or missing (up to 20 vertices not
    ending four edges), and builds of a permuted input (7-64 edge rows) and updates differed.
    Now: every vertex ends four edges, all spheres empty (brute force), a permuted input gives the
    same rows, and an update after a 1e-6 motion equals the build."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    c = 1.5 * g + rng.normal(scale=1e-5, size=g.shape)
    r = rng.choice([0.5, 1.0], len(g))
    d = voronoi.build(c, r)
    assert _four_edge_ends(d) and _empty_and_tangent(d, c, r)
    perm = rng.permutation(len(r))
    dp = voronoi.build(c[perm], r[perm])
    ep = np.sort(perm[dp.edge_balls], axis=1)
    np.testing.assert_array_equal(ep[_lex(ep)], d.edge_balls[_lex(d.edge_balls)])
    c2 = c + 1e-6 * rng.normal(size=c.shape)
    du, db = d.update(c2), voronoi.build(c2, r)
    for k in ("vertex_balls", "edge_balls", "edge_vertices", "faces"):
        np.testing.assert_array_equal(getattr(du, k), getattr(db, k))


def test_update_never_reports_one_sphere_twice():
    """Eight equal balls of an hcp lattice (jitter 1e-5), moved by ~1e-6: balls 4-7 are nearly
    collinear and their one sphere (t ~ 9.9e4, near the far radius) is known to ~1e-6 only;
    update kept it and traced a second copy 1.2e-6 away (two vertices of one quadruple, which
    equal radii cannot have). Such an update is a build."""
    c = np.array([
        [2.5000140584052137, 4.330138140004027, 6.531960800067021],
        [1.9999941049828442, 1.7320319624731744, 6.531986884210706],
        [8.000001957476751, 4.6188176066320725, 7.348459760702902],
        [2.4688325776927998e-05, -1.5810312845006956e-05, 8.164955511437544],
        [0.49999669218920684, 0.866027949243619, 8.164968448191239],
        [0.9999975311339541, 1.7320502655210746, 8.164961147293571],
        [1.5000043129047549, 2.5980814307166407, 8.164962566659247],
        [1.9999899456638253, 3.464104551220766, 8.164971555543186],
    ])
    step = np.array([
        [-1.7536639695947542e-08, -4.580556991484741e-07, 6.663748024493543e-07],
        [9.753139695867219e-08, -1.7085859682630655e-07, -6.097115745617998e-07],
        [5.620076013457265e-07, 8.715597328290414e-07, -1.0369712111213403e-07],
        [1.4142356229679247e-09, 1.0086213346759836e-06, 6.526210576396352e-07],
        [1.057891095113117e-06, -7.311504121032542e-07, -1.259315490997892e-06],
        [-5.500629119969958e-07, -5.360574666379847e-07, -2.2082842221493593e-06],
        [8.92009048847342e-08, 1.7722110827733673e-06, -1.6277783920770617e-06],
        [-6.574985000895595e-11, 1.519948077621791e-06, 3.776231523033857e-07],
    ])
    r = np.full(8, 0.4)
    d = voronoi.build(c, r)
    du, db = d.update(c + step), voronoi.build(c + step, r)
    assert len(np.unique(du.vertex_balls, axis=0)) == len(du.vertex_balls)
    for k in ("vertex_balls", "edge_balls", "edge_vertices", "closed_edges", "faces"):
        np.testing.assert_array_equal(getattr(du, k), getattr(db, k))


def test_update_keeps_no_old_vertex_a_ball_enters_near_the_far_radius():
    """Eight equal balls of an hcp lattice (jitter 1e-5) moved by ~1e-6: an old vertex of t = 1.27e5
    (the far radius 1.31e5) that ball 4 now enters by 1.25e-7 (checked in 60 digits) was kept, its
    tolerance 1e-12 x (r_max + |t|) = 1.27e-7 being just above; build drops it. Kept vertices are
    now checked to 1e-13 (the same work on random 10k and 3dlb)."""
    c = np.array([
        [8.000008384091872, 4.6188036430212, 0.8164918194273018],
        [0.4999792392529861, 0.8660349639325764, 4.898972026599642],
        [2.4999861087070236, 4.3301399351802035, 4.898988589085],
        [1.0467136898632311e-05, 1.012474766135102e-05, 6.531975880187354],
        [0.4999930325853507, 0.866038416842262, 6.531948963317598],
        [1.0000063472382021, 1.7320630386564158, 6.5319679811133975],
        [1.9999899456638253, 3.464104551220766, 8.164971555543186],
        [5.999999403380611, 4.618809338166, 8.981469733558823],
    ])
    step = np.array([
        [8.033770662052575e-07, -3.854276657833111e-07, -1.418485645499068e-06],
        [6.812907887843167e-08, -8.926295602673662e-07, 1.340065569621629e-07],
        [-1.0000781980323836e-06, 6.42590379129615e-07, -9.164501717506823e-07],
        [-5.365658243786057e-07, -5.323828086880564e-07, 3.253604230479823e-07],
        [-3.1302120045983983e-07, 5.609086056734824e-07, -9.326045482538348e-07],
        [2.9236616838623775e-07, 2.837777479669512e-07, -2.699457004595729e-07],
        [-6.574985000895595e-11, 1.519948077621791e-06, 3.776231523033857e-07],
        [1.4748565009270465e-06, -4.87823820449762e-07, -3.619072099780851e-07],
    ])
    r = np.full(8, 0.4)
    d = voronoi.build(c, r)
    du, db = d.update(c + step), voronoi.build(c + step, r)
    for k in ("vertex_balls", "edge_balls", "edge_vertices", "closed_edges", "faces"):
        np.testing.assert_array_equal(getattr(du, k), getattr(db, k))


def _lex(rows):
    return np.lexsort(rows.T[::-1])


def test_duplicate_and_hidden_balls():
    rng = np.random.default_rng(5)
    c, r = random_set(rng, 20, "overlapping")
    base = voronoi.build(c, r)
    # a duplicate of ball 3 and a ball inside ball 7
    c2 = np.concatenate([c, c[3:4], c[7:8] + 0.1 * r[7]])
    r2 = np.concatenate([r, r[3:4], [0.5 * r[7]]])
    d = voronoi.build(c2, r2)
    assert d.hidden_by[20] == 3 and d.hidden_by[21] == 7
    np.testing.assert_array_equal(d.vertex_balls, base.vertex_balls)
    assert len(d.neighbors(20)) == 0 and len(d.neighbors(21)) == 0
    np.testing.assert_array_equal(d.faces, base.faces)


@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_trivial_diagrams(n):
    c = np.array([[0, 0, 0], [3, 0, 0], [0, 3, 0]], float)[:n]
    r = np.array([1.0, 0.5, 0.7])[:n]
    d = voronoi.build(c, r)
    assert len(d.vertex_radii) == 0
    assert len(d.faces) == {0: 0, 1: 0, 2: 1, 3: 3}[n]
    if n == 3:
        assert len(d.edge_balls) + len(d.closed_edges) == 1
        np.testing.assert_array_equal(d.edge_vertices, [[-1, -1]])


def test_vertexless_cells_have_neighbours():
    rng = np.random.default_rng(11)
    found = 0
    for _ in range(30):
        c, r = random_set(rng, 30, "ratio20")
        d = voronoi.build(c, r)
        for i in d.vertexless_balls:
            found += 1
            assert len(d.neighbors(i)) >= 1
            q, _, _ = brute_vertices(c, r)
            assert not (q == i).any()
    assert found > 0


def test_neighbors_csr_is_symmetric_and_contains_vertex_pairs():
    rng = np.random.default_rng(9)
    c, r = random_set(rng, 300, "overlapping")
    d = voronoi.build(c, r)
    F = {tuple(f) for f in d.faces}
    for q in d.vertex_balls:
        for a in range(4):
            for b in range(a + 1, 4):
                assert (q[a], q[b]) in F
    for i in range(d.num_balls):
        for j in d.neighbors(i):
            assert i in d.neighbors(j)


def test_insert_equals_build():
    rng = np.random.default_rng(4)
    c, r = random_set(rng, 400, "overlapping")
    d0 = voronoi.build(c[:-7], r[:-7])
    d1 = d0.insert(c[-7:], r[-7:])
    d2 = voronoi.build(c, r)
    np.testing.assert_array_equal(d1.vertex_balls, d2.vertex_balls)
    np.testing.assert_allclose(d1.vertex_centers, d2.vertex_centers, atol=1e-9)
    np.testing.assert_array_equal(d1.faces, d2.faces)
    np.testing.assert_array_equal(d1.edge_balls, d2.edge_balls)


def test_update_equals_build():
    rng = np.random.default_rng(6)
    c, r = random_set(rng, 400, "overlapping")
    d0 = voronoi.build(c, r)
    step = rng.normal(size=c.shape)
    step *= (0.05 * r / np.linalg.norm(step, axis=1))[:, None]
    d1 = d0.update(c + step)
    d2 = voronoi.build(c + step, r)
    assert_same_diagram(d1, d2)
    # the old vertices are re-used (re-solved, not re-found from seeds) and the expected ends bound
    # the traces: far fewer tangent solves than a build (once, every moved vertex was rejected and
    # update silently rebuilt from seeds)
    assert d1.stats["solves"] < 0.7 * d2.stats["solves"], (d1.stats, d2.stats)



@pytest.mark.parametrize("seed", [0, 1, 3])
def test_update_after_translation_equals_build(seed):
    # balls falling together (a granular scene) move by more than the gap between the two tangent
    # spheres of some quadruples: both old vertices re-solved to the same root and the other one
    # was lost (3 of 6 such sets, and 1 vertex per step in the 10k cylinder scene)
    rng = np.random.default_rng(seed)
    c, r = random_set(rng, 400, "overlapping")
    d0 = voronoi.build(c, r)
    shift = rng.normal(size=3)
    c2 = c + 1.5 * shift / np.linalg.norm(shift) + 0.01 * rng.normal(size=c.shape)
    assert_same_diagram(d0.update(c2), voronoi.build(c2, r))


def test_update_in_grid_order_equals_build(monkeypatch):
    # large sets are updated in grid order (a permutation of the balls), then mapped back
    monkeypatch.setattr(voronoi, "_UPDATE_PERM_MIN", 0)
    rng = np.random.default_rng(11)
    c, r = random_set(rng, 3000, "overlapping")
    assert not (voronoi._spatial_order(c) == np.arange(len(c))).all()  # the permuted path runs
    d0 = voronoi.build(c, r)
    step = rng.normal(size=c.shape)
    c2 = c + (0.05 * r / np.linalg.norm(step, axis=1))[:, None] * step
    assert_same_diagram(d0.update(c2), voronoi.build(c2, r))


def test_build_in_grid_order_equals_caller_order(monkeypatch):
    # large sets are built in grid order (a permutation of the balls), then mapped back
    # (edges and their directions in one order both ways: a random set, and a bed of balls on a
    # plane, whose vertex-less infinite edges were listed last and with the permutation's sign)
    rng = np.random.default_rng(12)
    c, r = random_set(rng, 3000, "overlapping")
    c[2500], r[2500] = c[7], r[7]  # identical balls: the later one (caller's order) is hidden
    c[2600], r[2600] = c[9], 0.1 * r[9]  # inside ball 9 (and maybe others): the lowest index hides it
    rb = rng.uniform(0.5, 1.0, 3000)
    bed = (np.column_stack([rng.uniform(0, 60, (3000, 2)), rb]), rb)
    for k, (c, r) in enumerate(((c, r), bed)):
        monkeypatch.setattr(voronoi, "_BUILD_PERM_MIN", 10**9)
        d0 = voronoi.build(c, r)
        if k == 0:
            assert d0.hidden_by[2500] == 7 and d0.hidden_by[7] == -1
            inside = np.nonzero(np.linalg.norm(c - c[2600], axis=1) + r[2600] <= r)[0]
            assert d0.hidden_by[2600] == min(set(inside) - {2600})
        monkeypatch.setattr(voronoi, "_BUILD_PERM_MIN", 0)
        assert not (voronoi._spatial_order(c) == np.arange(len(c))).all()  # the permuted path runs
        assert_same_diagram(voronoi.build(c, r), d0)


def test_update_keeps_vertexless_closed_edges():
    # a closed edge whose three balls all have vertices elsewhere is found only by a seed: update
    # seeded only balls left without a vertex and lost it (also with no motion at all)
    c, r = read_balls(Path(__file__).parent / "data" / "near_line_52.xyzr")
    d0 = voronoi.build(c, r)
    assert len(d0.closed_edges) == 3
    rng = np.random.default_rng(2)
    for amp in (0.0, 0.01):
        c2 = c + amp * np.median(r) * rng.normal(size=c.shape)
        assert_same_diagram(d0.update(c2), voronoi.build(c2, r))


def test_edge_points_at_radius_are_empty_tangent_spheres():
    rng = np.random.default_rng(8)
    c, r = random_set(rng, 150, "overlapping")
    d = voronoi.build(c, r)
    triples = np.concatenate([d.edge_balls, d.closed_edges])
    for rad in (0.2, 0.8, 2.0):
        e, p = d.edge_points_at_radius(rad)
        assert len(e) > 0
        f = np.linalg.norm(c[None] - p[:, None], axis=2) - r[None] - rad
        np.testing.assert_allclose(np.take_along_axis(f, triples[e], 1), 0, atol=1e-9)
        f[:, d.hidden] = np.inf
        np.put_along_axis(f, triples[e], np.inf, 1)
        assert f.min() > -1e-9


def test_edge_bezier_lies_on_trisector():
    rng = np.random.default_rng(10)
    c, r = random_set(rng, 100, "overlapping")
    d = voronoi.build(c, r)
    eid, P0, P1, P2, w = d.edge_bezier(pieces=3)
    triples = np.concatenate([d.edge_balls, d.closed_edges])[eid]
    for s in (0.0, 0.3, 0.5, 0.9):
        num = (1 - s) ** 2 * P0 + (2 * s * (1 - s) * w)[:, None] * P1 + s**2 * P2
        X = num / ((1 - s) ** 2 + 2 * s * (1 - s) * w + s**2)[:, None]
        dist = np.linalg.norm(c[triples] - X[:, None], axis=2) - r[triples]
        assert np.abs(dist.max(1) - dist.min(1)).max() < 1e-6


def test_balls_resting_on_a_plane():
    # a settled layer: every ball touches z = 0; the spheres under the layer are huge (far rule)
    rng = np.random.default_rng(12)
    for _ in range(5):
        n = 30
        r = rng.uniform(0.002, 0.004, n)
        c = np.column_stack([rng.uniform(0, 0.04, (n, 2)), r])
        d = voronoi.build(c, r)
        assert_same_vertices(d, c, r)


def test_bed_on_a_plane_update_equals_build():
    # a granular bed: a layer resting exactly on z = 0 (the tails under it and the walk at infinity
    # are nearly degenerate) under loose balls that fall by about a radius per step
    rng = np.random.default_rng(5)
    n0, n1 = 150, 100
    r = rng.uniform(0.002, 0.004, n0 + n1)
    c = np.column_stack([rng.uniform(0, 0.1, (n0 + n1, 2)), r])
    c[n0:, 2] += rng.uniform(0.01, 0.05, n1)
    d = voronoi.build(c, r)
    for _ in range(2):
        c = c.copy()
        c[n0:, 2] -= 0.003 + rng.uniform(0, 0.0002, n1)
        c[:n0, :2] += rng.normal(scale=1e-5, size=(n0, 2))
        d2 = d.update(c)
        assert_same_diagram(d2, voronoi.build(c, r))
        d = d2


def test_separate_balls_exactly_tangent_to_one_plane():
    # every ball touches z = 0 exactly (centre height = radius) and no two balls touch: the plane
    # is a sphere of infinite radius tangent to all of them (the ninth session's "80 such balls
    # never finish" was its generator looping, not the build)
    rng = np.random.default_rng(4)
    c, r = np.zeros((0, 3)), np.zeros(0)
    while len(r) < 40:
        s = rng.uniform(0.5, 1.0)
        p = np.r_[rng.uniform(0, 14, 2), s]
        if np.all(np.linalg.norm(c - p, axis=1) >= s + r):
            c, r = np.vstack([c, p]), np.r_[r, s]
    assert_same_vertices(voronoi.build(c, r), c, r)
    # a 32 x 32 bed of such balls (jittered square grid, gaps >= 0): every vertex empty and
    # tangent by brute force, and a small motion gives the same diagram by update and by build
    k = 32
    g = np.stack(np.meshgrid(np.arange(k), np.arange(k)), -1).reshape(-1, 2) * 2.2
    r = rng.uniform(0.5, 1.0, k * k)
    c = np.column_stack([g + rng.uniform(-0.1, 0.1, g.shape), r])
    d = voronoi.build(c, r)
    assert len(d.vertex_radii) > 2 * k * k and _empty_and_tangent(d, c, r)
    c2 = c + np.column_stack([rng.normal(scale=1e-3, size=(k * k, 2)), np.zeros(k * k)])
    assert_same_diagram(d.update(c2), voronoi.build(c2, r))


def test_mixed_radii_one_to_fifteen():
    # big and small balls, as a packing of different radii produces
    rng = np.random.default_rng(13)
    for _ in range(5):
        c, r = [], []
        while len(c) < 35:
            p = rng.uniform(0, 60, 3)
            s = rng.uniform(2, 30) if len(c) < 6 else rng.uniform(2, 6)
            if all(np.linalg.norm(p - q) >= s + t for q, t in zip(c, r)):
                c.append(p)
                r.append(s)
        c, r = np.array(c), np.array(r)
        d = voronoi.build(c, r)
        assert_same_vertices(d, c, r)


def _empty_and_tangent(d, c, r, all_generators=False):
    """Brute force, independent of the tracing: every vertex sphere is tangent to its generators
    and no other ball enters it (``all_generators``: nor touches it -- a degenerate vertex lists
    every tangent ball). Hidden balls are ignored."""
    sc = 1.0 + np.abs(d.vertex_radii) + r.max()
    dist = np.linalg.norm(c[None, :, :] - d.vertex_centers[:, None, :], axis=2) - r[None, :] - d.vertex_radii[:, None]
    dist[:, hidden_mask(c, r)] = np.inf
    gen = np.zeros_like(dist, dtype=bool)
    for v in range(len(d.vertex_radii)):
        gen[v, d.vertex_generators(v)] = True
    tang = np.where(gen, np.abs(dist), 0.0).max(axis=1)
    other = np.where(gen, np.inf, dist).min(axis=1)
    floor = 1e-7 * sc if all_generators else -1e-7 * sc
    return bool((tang <= 1e-6 * sc).all() and (other > floor).all())


def _four_edge_ends(d):
    """Every non-degenerate vertex ends exactly four edges (one per triple of its quadruple), and
    no edge joins a non-degenerate vertex to itself."""
    ev = d.edge_vertices
    ends = np.bincount(ev[ev >= 0], minlength=len(d.vertex_radii))
    loop = (ev[:, 0] == ev[:, 1]) & (ev[:, 0] >= 0)
    return bool((ends[d.vertex_degree == 4] == 4).all() and (d.vertex_degree[ev[loop, 0]] > 4).all())


def test_tangent_packing_on_the_floor_of_a_cube():
    # a packing state of a 20 cube (rmin 0.5; the inscribed r = 10 ball, balls touching each
    # other to 2e-10 and resting on the walls): a far crossing whose edge a floor ball covers at
    # once (their common tangent sphere lies beyond the far radius) was traced inwards to a
    # non-empty vertex, which seeded a run-away of non-empty vertices (the build never ended)
    import signal

    c, r = read_balls(Path(__file__).parent / "data" / "packing_cube20_rmin05_443.xyzr")
    old = signal.signal(signal.SIGALRM, lambda *a: (_ for _ in ()).throw(TimeoutError("build ran away")))
    signal.alarm(120)
    try:
        d = voronoi.build(c, r)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert len(d.vertex_radii) < 6 * len(r)
    assert _empty_and_tangent(d, c, r)
    assert _four_edge_ends(d)


def test_tangent_packing_with_a_ball_on_the_base_plane():
    # a real packing state (many exactly tangent balls, radii 1.3-45, a big ball on z = 0) once
    # made tracing run away: a round-off root of a degenerate vertex's sixth tangent ball was taken
    # as lying behind the start, and a near-parabolic ellipse trisector was followed through
    # t ~ 1e13 (beyond the far radius, where the grid search is meaningless)
    c, r = read_balls(Path(__file__).parent / "data" / "packing_cyl90_tangent.xyzr")
    d = voronoi.build(c, r)
    assert len(d.vertex_radii) < 6 * len(r)
    assert _empty_and_tangent(d, c, r)
    # a root just below the far radius on an open arc was once skipped (edge sent to infinity)
    assert _four_edge_ends(d)
    di = voronoi.build(c[:722], r[:722]).insert(c[722:], r[722:])
    assert np.array_equal(di.vertex_balls, d.vertex_balls)
    assert np.array_equal(di.faces, d.faces)


def test_nearly_coplanar_fourth_centres():
    # a crop of a random set where a fourth centre lies almost in the plane of three: mu of the
    # tangent sphere was once so inaccurate that the root was rejected, non-empty "vertices" were
    # traced past it and 100 of 1,281 vertices were wrong
    c, r = read_balls(Path(__file__).parent / "data" / "near_coplanar_249.xyzr")
    d = voronoi.build(c, r)
    assert _empty_and_tangent(d, c, r)
    assert _four_edge_ends(d)
    assert len(d.vertex_radii) == 1281


def test_thin_slabs_match_brute_force():
    # nearly coplanar centres: huge empty spheres above and below the slab, some of them joined to
    # the rest only through infinity (found by the walk at infinity), and ill-conditioned tangent
    # systems. The oracle's own linear solves lose some of these vertices: every vertex it lacks
    # must then be independently tangent and empty; every vertex it has must be ours.
    rng = np.random.default_rng(11)
    for _ in range(60):
        n = int(rng.integers(6, 30))
        side = (n / 0.125) ** 0.5
        thick = float(10 ** rng.uniform(-3, -0.3))
        c = np.column_stack([rng.uniform(0, side, (n, 2)), rng.uniform(0, thick, n)])
        r = rng.uniform(0.5, 1.5, n)
        d = voronoi.build(c, r)
        q, p, t = brute_vertices(c, r)
        ours = {}
        for i, k in enumerate(map(tuple, d.vertex_balls)):
            ours.setdefault(k, []).append(i)
        theirs = {}
        for i, k in enumerate(map(tuple, q)):
            theirs.setdefault(k, []).append(i)
        for k, rows in theirs.items():
            assert len(ours.get(k, [])) >= len(rows), (k, t[rows])
        for k, rows in ours.items():
            for i in rows:
                g = np.linalg.norm(c - d.vertex_centers[i], axis=1) - r - d.vertex_radii[i]
                assert np.abs(g[list(k)]).max() < 1e-9 * (1 + abs(d.vertex_radii[i]))
                assert np.delete(g, list(k)).min() > -1e-9 * (1 + abs(d.vertex_radii[i]))
        assert _four_edge_ends(d)


def test_threads_give_the_same_diagram(monkeypatch):
    # the tracing launches split over threads (forced here with a small split size)
    monkeypatch.setattr(voronoi, "_SPLIT_MIN", 64)
    rng = np.random.default_rng(5)
    c, r = random_set(rng, 1500, "overlapping")
    d1 = voronoi.build(c, r, threads=1)
    d3 = voronoi.build(c, r, threads=3)
    assert d3.threads == 3
    names = ("vertex_balls", "vertex_centers", "vertex_radii", "edge_balls", "edge_vertices",
             "neighbor_indices")
    for a in names:
        assert np.array_equal(getattr(d1, a), getattr(d3, a)), a
    u = d3.update(c + rng.normal(scale=0.01, size=c.shape))
    assert np.array_equal(u.faces, voronoi.build(u.centers, r, threads=1).faces)
    with pytest.raises(ValueError, match="threads"):
        voronoi.build(c, r, threads=0)


def test_closed_edges_match_sampling_oracle():
    # dense overlapping sets have whole trisector ellipses that meet no fourth ball: closed,
    # vertex-less edges, found only by seeds; compared with an oracle that samples every ellipse
    from oracle import closed_edges_by_sampling

    rng = np.random.default_rng(4)
    total = 0
    for _ in range(40):
        n = int(rng.integers(5, 25))
        side = 0.4 * (n / 0.125) ** (1 / 3)
        c, r = rng.uniform(0, side, (n, 3)), rng.uniform(0.5, 1.5, n)
        d = voronoi.build(c, r)
        want = closed_edges_by_sampling(c, r)
        assert sorted(map(tuple, d.closed_edges.tolist())) == want
        total += len(want)
    assert total >= 10  # the sets do have closed edges


def test_closed_edges_in_a_groove_match_sampling_oracle():
    # one seed per ball finds one closed edge of each: a small ball with two loops lost one in
    # ~1% of these sets before the loop pass (_loop_pass); seed 7 of the generator held 4 such
    from oracle import closed_edges_by_sampling

    rng = np.random.default_rng(7)
    total = 0
    for _ in range(60):
        c, r = groove_set(rng)
        d = voronoi.build(c, r)
        want = closed_edges_by_sampling(c, r)
        assert sorted(map(tuple, d.closed_edges.tolist())) == want
        # each closed edge's three pairs are faces
        faces = set(map(tuple, d.faces.tolist()))
        assert all({(a, b), (a, e), (b, e)} <= faces for a, b, e in want)
        total += len(want)
    assert total >= 100
    # three balls alone: the whole ellipse is the edge (the oracle once skipped sets with no
    # fourth ball)
    c, r = np.array([[-0.9, 0, 0], [0.9, 0, 0], [0.0, 0.45, 0.0]]), np.array([1.0, 1.0, 0.1])
    assert closed_edges_by_sampling(c, r) == [(0, 1, 2)]
    assert voronoi.build(c, r).closed_edges.tolist() == [[0, 1, 2]]


def _groove_with_caps(rng):
    """Two large overlapping balls, one small ball in their groove with tiny balls on its cap
    towards ball 0, and balls on the far side of ball 1: the loop (0, 1, 2) can stay vertex-less
    while all three balls have vertices (only a seed finds it, not the loop pass)."""
    k = np.array([rng.normal(0, 0.02), 0.5 + rng.normal(0, 0.05), rng.normal(0, 0.05)])
    rk = rng.uniform(0.12, 0.2)
    m = int(rng.integers(2, 5))
    x = -np.abs(rng.uniform(0.5, 0.95, m))
    dirs = np.column_stack([x, rng.normal(0, 0.4, m), rng.normal(0, 0.4, m)])
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    tiny = k + dirs * rk * rng.uniform(0.95, 1.15, (m, 1))
    rt = rng.uniform(0.005, 0.03, m)
    q = int(rng.integers(3, 6))
    d1 = rng.normal(size=(q, 3))
    d1[:, 0] = np.abs(d1[:, 0]) + 1
    d1 /= np.linalg.norm(d1, axis=1)[:, None]
    far1 = np.array([0.9, 0, 0]) + d1 * rng.uniform(0.95, 1.1, (q, 1))
    rf = rng.uniform(0.1, 0.3, q)
    return (np.vstack([[-0.9, 0, 0], [0.9, 0, 0], k, tiny, far1]),
            np.concatenate([[1.0, 1.0, rk], rt, rf]))


def test_loop_of_balls_that_all_have_vertices():
    # sets 51 and 99 of this generator (seed 0) have the closed edge (0, 1, 2) with vertices on
    # all three balls; 5 of 400 such sets do, all found (by the seed of ball 2)
    from oracle import closed_edges_by_sampling

    rng = np.random.default_rng(0)
    sets = [_groove_with_caps(rng) for _ in range(100)]
    for c, r in (sets[51], sets[99]):
        d = voronoi.build(c, r)
        want = closed_edges_by_sampling(c, r, samples=512)
        assert (0, 1, 2) in want
        assert set(d.vertex_balls.ravel().tolist()) >= {0, 1, 2}
        assert sorted(map(tuple, d.closed_edges.tolist())) == want


def test_faces_of_satellites_match_sampling_oracle():
    # small balls on the surface of a big one, some clustered: their cells are cones that meet
    # only far out (edges infinite at both ends, with no vertex anywhere near), in parts of the
    # far graph that no traced edge reaches; ~1 in 160 such sets lost a face (set 2 of seed 11)
    # before the loop pass handed such crossings to the far walk (_loop_pass, _far_pass(extra=...))
    from oracle import faces_by_sampling

    rng = np.random.default_rng(11)
    for _ in range(30):
        c, r = satellite_set(rng)
        d = voronoi.build(c, r)
        want = set(faces_by_sampling(c, r, nrho=60, nphi=48))
        assert want <= set(map(tuple, d.faces.tolist()))


@pytest.mark.parametrize("seed", [1, 2, 4, 5])
def test_jittered_cubic_lattice_matches_brute_force(seed):
    # a cubic lattice moved by 1e-6: the 8-ball and 4-ball degeneracies split into distinct
    # vertices 1e-7..1e-6 apart. A start window of 1e-7 once took such a neighbour's root for a
    # round-off copy of the start (non-empty vertices, lost edges); now only the left-out ball's
    # own tangency gets that window (the others 1e-8)
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    c = 2.0 * g + rng.normal(scale=1e-6, size=g.shape)
    r = 0.7 + rng.normal(scale=1e-7, size=len(g))
    d = voronoi.build(c, r)
    assert (d.vertex_degree == 4).all()
    assert_same_vertices(d, c, r)
    assert _four_edge_ends(d)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 6, 8])
def test_lattice_jittered_by_1e8_against_a_strict_oracle(seed):
    # equal balls on a cubic lattice moved by 1e-8: the eight balls of a cell are cospherical to
    # ~1e-8, so several balls' tangency roots fall within the trace's start window (1e-8). All of
    # them used to count as "at the start" and the first offered won: vertices entered by a ball
    # of their own cell (a wrong split of the cell) and true vertices missing. The oracle with a
    # strict emptiness test (1e-12: its default 1e-9 accepts both splits) has one answer
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    c = 2.0 * g + rng.normal(scale=1e-8, size=g.shape)
    r = np.full(len(g), 0.7)
    d = voronoi.build(c, r)
    q, _, _ = brute_vertices(c, r, tol=1e-12)
    merged = [set(d.vertex_generators(v).tolist()) for v in np.nonzero(d.vertex_degree > 4)[0]]
    ours = set(map(tuple, d.vertex_balls.tolist()))
    missing = [k for k in map(tuple, q.tolist()) if k not in ours and not any(set(k) <= m for m in merged)]
    assert not missing
    for v in np.nonzero(d.vertex_degree == 4)[0]:
        gap = np.linalg.norm(c - d.vertex_centers[v], axis=1) - r - d.vertex_radii[v]
        assert np.delete(gap, d.vertex_balls[v]).min() > -1e-10, d.vertex_balls[v]
    want = {x for row in q.tolist() for x in itertools.combinations(row, 2)}
    assert want <= set(map(tuple, d.faces.tolist()))


def test_nearly_collinear_balls_keep_their_big_vertices():
    # five balls along a line (|y|, |z| <= 0.035 over x = 2..10.5): the two vertices of (1, 2, 3, 4)
    # have t ~ 19, twice the set's extent; the seeds' slide gave up on a first contact that far
    # (it needs the search over all balls) and the diagram had no vertex and no edge
    c = np.array([
        [1.9514842928435261, 0.015693272326263420, 0.026098939011233124],
        [4.3778332240539406, 0.025284522846008982, -0.0085087979265930543],
        [7.8607827994312762, -0.0075035582811473194, 0.025346018374209644],
        [9.2041007448414316, -0.0096436044777752482, -0.021847754048627138],
        [10.484873348911897, -0.034308967908646557, 0.021804627024292689]])
    r = np.array([0.5840341627645714, 0.6729976593078928, 0.4866788742457174, 0.6342258282273654,
                  0.7730862540274961])
    d = voronoi.build(c, r)
    assert_same_vertices(d, c, r)
    assert len(d.vertex_radii) == 2 and (d.vertex_radii > 19).all()
    assert {(1, 2), (1, 3), (1, 4), (2, 3), (2, 4), (3, 4)} <= set(map(tuple, d.faces.tolist()))


def test_update_and_edge_points_reject_bad_arguments():
    rng = np.random.default_rng(4)
    c, r = random_set(rng, 20, "overlapping")
    d = voronoi.build(c, r)
    with pytest.raises(ValueError, match="new_centers has shape"):
        d.update(c[:5])
    with pytest.raises(ValueError, match="radius must be finite"):
        d.edge_points_at_radius(float("nan"))


def test_indices_and_thread_counts_are_checked():
    rng = np.random.default_rng(0)
    c, r = rng.uniform(0, 4, (10, 3)), rng.uniform(0.5, 1.0, 10)
    d = voronoi.build(c, r)
    np.testing.assert_array_equal(d.neighbors(-1), d.neighbors(9))
    np.testing.assert_array_equal(d.vertex_generators(-1), d.vertex_generators(len(d.vertex_radii) - 1))
    for bad in (10, -11):
        with pytest.raises(IndexError, match="out of range for 10 balls"):
            d.neighbors(bad)
    with pytest.raises(IndexError, match="vertices"):
        d.vertex_generators(len(d.vertex_radii))
    with pytest.raises(TypeError, match="integer"):
        d.neighbors(1.5)
    for bad in (1.5, True, 0, "2"):
        with pytest.raises(ValueError, match="whole number"):
            voronoi.build(c, r, threads=bad)
    assert voronoi.build(c, r, threads=np.int64(2)).threads == 2


def _gabriel_pairs(c, r):
    """Pairs whose sphere on the segment between them (equal distances) is empty: faces."""
    hid = hidden_mask(c, r)
    out = set()
    for i in range(len(r)):
        for k in range(i + 1, len(r)):
            if hid[i] or hid[k]:
                continue
            u = c[k] - c[i]
            dist = np.linalg.norm(u)
            g = dist - r[i] - r[k]
            p = c[i] + (r[i] + 0.5 * g) / dist * u
            dd = np.linalg.norm(c - p, axis=1) - r - 0.5 * g
            dd[[i, k]] = 1.0
            dd[hid] = 1.0
            if (dd > -1e-9 * (1.0 + abs(g))).all():
                out.add((i, k))
    return out


def test_collinear_balls_keep_faces_to_both_sides():
    # balls on a line whose faces have no edge: seeds found only each ball's nearest-gap face, so
    # at x = 0, 1, 3, 4 the face (1, 2) was lost (neither is the other's nearest)
    c = np.array([[0.0, 0, 0], [1, 0, 0], [3, 0, 0], [4, 0, 0]])
    r = np.array([0.5, 0.6, 0.6, 0.5])
    assert voronoi.build(c, r).faces.tolist() == [[0, 1], [1, 2], [2, 3]]
    rng = np.random.default_rng(9)
    for jitter in (0.0, 1e-6, 0.01):
        x = np.sort(rng.uniform(0, 20, 12))
        c = np.column_stack([x, jitter * rng.normal(size=(12, 2))]) @ np.linalg.qr(rng.normal(size=(3, 3)))[0]
        r = rng.uniform(0.3, 0.9, 12)
        d = voronoi.build(c, r)
        assert _gabriel_pairs(c, r) <= set(map(tuple, d.faces.tolist()))
        assert_same_vertices(d, c, r)


def test_slide_plane_nearly_perpendicular_to_the_centres_plane():
    # nine balls of a box packing, all on the floor z = 0, ball 2 touching the other eight: the
    # seed slide over the face (6, 1) cut the trisector (6, 1, 2) in a plane nearly perpendicular to
    # its centres' plane (k ~ 1e-10, just above the exact-mirror threshold); the near-double root
    # lost the root ahead, the seed sphere held ball 2, and tracing from it reported "a vertex"
    # that was ball 2 itself (degree 8, not empty by 2 r_2)
    c = np.array([[9.999992098543, 17.156616601185, 2.843383398815],
                  [14.067420751457, 18.40776428652, 1.59223571348],
                  [12.045837790535, 19.247583961025, 0.752416038973],
                  [10.805040476186, 19.471757721643, 0.528242278357],
                  [12.284117901923, 19.476474517257, 1.984835800285],
                  [12.284117901923, 18.015164199713, 0.523525482743],
                  [13.061329951161, 19.612996475867, 0.387003524133],
                  [11.187251957272, 19.661786721435, 1.282263892596],
                  [11.18725195727, 18.717736107404, 0.338213278565]])
    r = np.array([2.843383398615, 1.5922357132799392, 0.7524160387563907, 0.5282422781569678,
                  0.5235254825430005, 0.5235254825428615, 0.38700352393299997, 0.33821327836456616,
                  0.3382132783638201])
    d = voronoi.build(c, r)
    assert_same_vertices(d, c, r)
    gap = np.linalg.norm(c[None] - d.vertex_centers[:, None], axis=2) - r[None] - d.vertex_radii[:, None]
    assert gap.min() > -1e-9


def test_packing_less_a_tenth_of_its_balls_builds_without_run_away():
    # a box packing (Box 20, rmin 0.3, rmax 3) less a tenth of its balls: each removed ball leaves
    # a hole tangent to its 10-110 contacts (to ~1e-8). Joining the quadruples of such a sphere by
    # zero-length arcs visited up to C(k, 4) of them (over a million "vertices", a run-away and a
    # lossy restart, 26-36 s); hull-facet tracing (_HullVertices) makes each hole one vertex
    c, r = read_balls(Path(__file__).parent / "data" / "packing_box20_minus_tenth_2672.xyzr")
    d = voronoi.build(c, r)
    assert "runaway_restart" not in d.stats
    assert 7000 < len(d.vertex_radii) < 9000
    assert d.vertex_degree.max() >= 30  # the holes, each one vertex with all its generators
    # every vertex is an empty sphere tangent to all its generators
    gap = np.concatenate([(np.linalg.norm(c[None] - d.vertex_centers[k:k + 500, None], axis=2) - r[None]
                           - d.vertex_radii[k:k + 500, None]).min(axis=1) for k in range(0, len(d.vertex_radii), 500)])
    assert gap.min() > -1e-9
    gv = np.repeat(np.arange(len(d.vertex_radii)), d.vertex_degree)
    tg = np.linalg.norm(c[d.vertex_gen_indices] - d.vertex_centers[gv], axis=1) - r[d.vertex_gen_indices]
    np.testing.assert_allclose(tg, d.vertex_radii[gv], atol=1e-7)
    # independent oracle: balls in contact share a face (the contact point is in no other ball)
    i, j = np.nonzero(np.triu(np.linalg.norm(c[:, None] - c[None], axis=2) - r[:, None] - r[None] < 1e-9, 1))
    nb = {(a, b) for a, b in d.faces.tolist()}
    missing = [(a, b) for a, b in zip(i.tolist(), j.tolist()) if (a, b) not in nb]
    assert len(i) > 5000 and not missing, missing[:5]
    # a vertex of four generators ends four edges (at most a handful next to the holes' merged
    # vertices differ: 1 of 7301 here)
    ends = np.bincount(d.edge_vertices[d.edge_vertices >= 0], minlength=len(d.vertex_radii))
    assert np.count_nonzero(ends[d.vertex_degree == 4] != 4) <= 5


def test_hull_facets_of_points_on_a_sphere():
    rng = np.random.default_rng(5)
    for k in (4, 9, 20, 40):
        u = rng.normal(size=(k, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        tri, nrm = voronoi._hull_facets(u)
        assert len(tri) == 2 * k - 4  # a triangulated sphere with k vertices (general position)
        h = (u @ nrm.T) - (nrm * u[tri[:, 0]]).sum(axis=1)
        assert (h < 1e-9).all()  # every point on or below each facet's plane
        assert (np.sort(h, axis=0)[-4] < -1e-6).all()  # exactly three on it
    circle = np.column_stack([np.cos(np.arange(12)), np.sin(np.arange(12)), np.zeros(12)])
    assert voronoi._hull_facets(circle) is None  # flat


@pytest.mark.parametrize("k", [6, 12, 20])
def test_k_balls_tangent_to_one_sphere_give_one_vertex_and_its_hull_edges(k):
    # k balls of different radii tangent to the unit sphere in random directions, and outer balls
    # that do not enter it: one vertex of degree k, left by one edge per facet of the hull of the
    # tangency directions (k = 6: zero-length arcs join its quadruples; 12, 20: _HullVertices);
    # every other vertex as the brute-force oracle has it (which lists C(k, 4) quadruples there)
    rng = np.random.default_rng(k)
    u = rng.normal(size=(k, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    rk = rng.uniform(0.2, 0.8, k)
    c, r = list((1 + rk)[:, None] * u), list(rk)
    while len(c) < k + 12:
        p, s = rng.uniform(-4, 4, 3), rng.uniform(0.3, 0.9)
        if np.linalg.norm(p) - s > 1.05:
            c.append(p)
            r.append(s)
    c, r = np.array(c), np.array(r)
    d = voronoi.build(c, r)
    v = np.nonzero(d.vertex_degree > 4)[0]
    assert len(v) == 1 and d.vertex_degree[v[0]] == k
    assert set(d.vertex_generators(v[0]).tolist()) == set(range(k))
    np.testing.assert_allclose(d.vertex_radii[v[0]], 1.0, atol=1e-9)
    np.testing.assert_allclose(d.vertex_centers[v[0]], 0.0, atol=1e-9)
    # the hull of the directions, by its own test: a triple is a facet when no direction lies
    # above its plane
    want = set()
    for t in itertools.combinations(range(k), 3):
        nrm = np.cross(u[t[1]] - u[t[0]], u[t[2]] - u[t[0]])
        h = (u - u[t[0]]) @ nrm
        if (h <= 1e-12).all() or (h >= -1e-12).all():
            want.add(t)
    assert len(want) == 2 * k - 4
    at = (d.edge_vertices == v[0]).any(axis=1)
    assert {tuple(t) for t in d.edge_balls[at].tolist()} == want
    q, p, t = brute_vertices(c, r)
    gen = (q < k).all(axis=1) & (np.abs(t - 1.0) < 1e-6)
    other = np.nonzero(d.vertex_degree == 4)[0]
    np.testing.assert_array_equal(d.vertex_balls[other], q[~gen])
    np.testing.assert_allclose(d.vertex_radii[other], t[~gen], atol=1e-7, rtol=1e-7)


def test_edge_curves_lie_on_trisectors_and_end_at_vertices():
    rng = np.random.default_rng(3)
    c = rng.uniform(0, 8, (60, 3))
    r = rng.uniform(0.5, 1.5, 60)
    d = voronoi.build(c, r)
    R = 3.0
    eid, counts, pts = d.edge_curves(max_radius=R, pieces=3)
    assert (counts == 10).all() and counts.sum() == len(pts) and len(eid) > 100
    ne = len(d.edge_balls)
    ev = d.edge_vertices
    off = np.r_[0, np.cumsum(counts)]
    for k, e in enumerate(eid):
        P = pts[off[k] : off[k + 1]]
        tri = d.edge_balls[e] if e < ne else d.closed_edges[e - ne]
        if e < ne:
            for end, v in zip((P[0], P[-1]), ev[e]):
                if v >= 0:  # a finite end is its vertex; an unbounded one is cut at radius R
                    np.testing.assert_allclose(end, d.vertex_centers[v], atol=1e-9)
                    assert d.vertex_radii[v] <= R
                else:
                    assert abs(np.linalg.norm(c[tri[0]] - end) - r[tri[0]] - R) < 1e-6
        for s in range(0, len(P) - 1, 3):  # the cubics stay on the trisector (to 1e-3 of a chord)
            B = P[s : s + 4]
            chord = np.linalg.norm(B[3] - B[0])
            for u in (0.2, 0.5, 0.8):
                bern = np.array([(1 - u) ** 3, 3 * (1 - u) ** 2 * u, 3 * (1 - u) * u**2, u**3])
                x = bern @ B
                t = np.linalg.norm(c[tri] - x, axis=1) - r[tri]
                assert t.max() - t.min() <= 1e-3 * chord + 1e-12
    # drawn: exactly the edges whose vertices are within R (and the unbounded ones from such a vertex)
    tv = np.where(ev >= 0, d.vertex_radii[np.maximum(ev, 0)], -np.inf)
    want = np.nonzero((tv <= R).all(axis=1) & ((ev >= 0).any(axis=1)))[0]
    np.testing.assert_array_equal(np.sort(eid[eid < ne]), want)
    with pytest.raises(ValueError, match="max_radius"):
        d.edge_curves(max_radius=-1.0)


def test_resting_bed_in_a_cup_has_no_merged_hull_vertex_and_updates_in_place(monkeypatch):
    # two consecutive steps of the cup scene (400 balls settled on its floor, float32 positions):
    # the huge spheres under the bed are tangent to many floor balls within 1e-8 x |t|; merging
    # them as one hull vertex (no size limit) made every update of the scene a build (24.7 -> 86 s)
    z = np.load(Path(__file__).parent / "data" / "cup_bed_steps_179_180.npz")
    c0, c1, r = z["before"], z["after"], z["radii"]
    d0 = voronoi.build(c0, r)
    assert (d0.vertex_degree == 4).all() and _empty_and_tangent(d0, c0, r)
    fresh = voronoi.build(c1, r)
    calls = []
    real = voronoi.build
    monkeypatch.setattr(voronoi, "build", lambda *a, **k: calls.append(1) or real(*a, **k))
    d1 = d0.update(c1)
    assert calls == []  # repaired in place, no fall-back build
    assert_same_diagram(d1, fresh)


def test_seeds_that_reach_no_infinity_still_start_the_walk_at_infinity():
    """Nine balls (stress regime near_hidden, seed 21): balls 0 and 1 lie 1e-9 outside being
    hidden in 2 and 3, ball 5 is hidden in 8. Every seed met a closed edge or no third ball, so
    nothing traced reached infinity, the walk at infinity never started, and the one vertex
    (2, 3, 7, 8), with its four unbounded edges and the face (2, 8), was missing. The walk now
    starts from crossings of the far sphere found directly. Oracle: brute force."""
    a = np.array([
        [-0.28776484979076133, 3.726823711801389, 2.9921168541331054, 0.7164466647823305],
        [1.4357126855933067, 1.3535810285849363, 3.544880053313301, 0.501042539311063],
        [0.19276812116230146, 3.371436086439105, 3.4523284215417656, 1.4707721818515234],
        [1.8499874480215226, 1.6507011106994653, 3.649551994151796, 1.0214847898429662],
        [3.087991355753626, 1.1176390901901636, 0.03549536886638586, 0.7396208736839106],
        [2.973043288013482, 2.350596451537574, 0.6447225264798949, 0.7689245433179027],
        [0.46522164149290135, 2.6486737489035543, 0.6945351694539663, 0.630137318950191],
        [0.1468475996662809, 2.283646634672293, 1.493225527075744, 1.4478030772456405],
        [3.057364839213712, 1.7522259122065005, 0.44008400157988886, 1.4730423315725067],
    ])
    c, r = a[:, :3], a[:, 3]
    d = voronoi.build(c, r)
    q, p, t = brute_vertices(c, r)
    assert {tuple(x) for x in d.vertex_balls.tolist()} == {tuple(x) for x in q.tolist()} == {(2, 3, 7, 8)}
    np.testing.assert_allclose(d.vertex_radii, t, rtol=1e-9)
    assert (d.edge_vertices[:, 1] == -1).sum() == 4  # four edges from the vertex to infinity
    faces = set(map(tuple, d.faces.tolist()))
    assert {tuple(sorted(x)) for x in itertools.combinations((2, 3, 7, 8), 2)} <= faces
    # an update of a small move equals the build of the moved set
    c2 = c + np.random.default_rng(0).normal(scale=1e-3, size=c.shape)
    du, db = d.update(c2), voronoi.build(c2, r)
    assert np.array_equal(du.vertex_balls, db.vertex_balls) and np.array_equal(du.faces, db.faces)
    assert np.array_equal(du.edge_balls, db.edge_balls)


def test_insert_that_keeps_no_edge_keeps_the_edges_it_traces():
    """Inserting 11 balls into the diagram of 29 (two sizes, 0.3 and 3) leaves one old vertex
    and no old edge, and cuts two closed ellipses into edges between two new vertices. The step
    that drops the old edges of re-traced triples took the first batch of traced edges for the
    kept ones, and dropped those two new edges: four vertices ended 3 edges, unlike build."""
    c, r = read_balls(Path(__file__).parent / "data" / "insert_cuts_closed_ellipses_40.xyzr")
    d = voronoi.build(c[:29], r[:29]).insert(c[29:], r[29:])
    b = voronoi.build(c, r)
    for k in ("vertex_balls", "edge_balls", "edge_vertices", "closed_edges", "faces", "hidden_by"):
        assert np.array_equal(getattr(d, k), getattr(b, k)), k
    assert _four_edge_ends(d)


def test_insert_into_two_radius_lattices_equals_build():
    """3 x 3 x 3 lattices of radii 0.5 / 1.0 moved by 1e-6 (nearly collinear triples of different
    radii, joined after the tracing by _close_collinear): an insertion dropped the old edges of
    re-traced triples after those joins had merged every batch of edges into one, so it dropped
    new edges too (6 of 10 and 10 of 15 such insertions differed from build in two sweeps)."""
    bad = 0
    for seed in range(6):
        rng = np.random.default_rng(seed)
        g = np.stack(np.meshgrid(*[np.arange(3.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
        c, r = g + rng.normal(scale=1e-6, size=g.shape), rng.choice([0.5, 1.0], len(g))
        perm = rng.permutation(len(r))
        c, r = c[perm], r[perm]
        m = int(rng.integers(1, 9))
        d = voronoi.build(c[:-m], r[:-m]).insert(c[-m:], r[-m:])
        b = voronoi.build(c, r)
        bad += not all(np.array_equal(getattr(d, k), getattr(b, k))
                       for k in ("vertex_balls", "edge_balls", "edge_vertices", "closed_edges", "faces"))
    assert bad == 0


def test_flat_faces_find_a_floor_and_walls_only_where_balls_touch_one_plane():
    # the trace's cost hint (BallGrid.flat_lo/flat_hi): a bed on the floor z = 0 and against the
    # wall x = 1 has those two faces flat; a random set none, nor a floor that five balls touch
    rng = np.random.default_rng(3)
    r = rng.uniform(0.02, 0.04, 60)
    c = rng.uniform(0.0, 1.0, (60, 3))
    lo, hi = voronoi._flat_faces(c, r)
    assert np.isneginf(lo).all() and np.isposinf(hi).all()
    c[:30, 2] = r[:30]  # resting on z = 0
    c[30:45, 0] = 1.0 - r[30:45]  # touching x = 1
    lo, hi = voronoi._flat_faces(c, r)
    assert lo[2] == pytest.approx(0.0, abs=1e-15) and np.isneginf(lo[:2]).all()
    assert hi[0] == pytest.approx(1.0) and np.isposinf(hi[1:]).all()
    c[:30, 2] += rng.uniform(0.0, 0.01, 30)  # only a few still touch z = 0
    c[:30, 2][:5] = r[:30][:5]
    lo, _ = voronoi._flat_faces(c, r)
    assert np.isneginf(lo[2])


def test_flat_face_hint_changes_the_work_not_the_diagram(monkeypatch):
    # a bed settled on the cup's floor: the floor is a flat face, edges under it take the tail
    # test early (fewer solves), and the diagram is that of a build without the hint
    z = np.load(Path(__file__).parent / "data" / "cup_bed_steps_179_180.npz")
    c, r = z["after"], z["radii"]
    lo, hi = voronoi._flat_faces(c, r)
    assert np.isfinite(np.concatenate([lo, hi])).sum() >= 1
    with_hint = voronoi.build(c, r, threads=1)
    monkeypatch.setattr(voronoi, "_flat_faces", lambda c, r: (np.full(3, -np.inf), np.full(3, np.inf)))
    without = voronoi.build(c, r, threads=1)
    assert with_hint.stats["solves"] != without.stats["solves"]
    assert_same_diagram(with_hint, without)


def test_known_ends_change_the_work_not_the_diagram(monkeypatch, shared):
    # a frontier half-edge whose triple one other known vertex holds is certified up to that
    # vertex at once (the update's one-piece test, else one segment): fewer solves, the same
    # diagram as tracing every half-edge blind
    rng = np.random.default_rng(11)
    z = np.load(Path(__file__).parent / "data" / "cup_bed_steps_179_180.npz")
    sets = [read_balls(shared / "data/balls/voronota_1ema_gfp.xyzr"), random_set(rng, 800, "overlapping"),
            (z["after"], z["radii"])]

    def none(b, table, vq, slot):
        m = len(vq)
        none_ = np.full(m, -1, dtype=np.int64)
        return (none_, none_), np.zeros((m, 3)), np.full(m, 1.0e300), none_.copy()

    for c, r in sets:
        with_ends = voronoi.build(c, r, threads=1)
        monkeypatch.setattr(voronoi, "_known_ends", none)
        blind = voronoi.build(c, r, threads=1)
        monkeypatch.undo()
        assert with_ends.stats["solves"] < 0.8 * blind.stats["solves"]
        assert_same_diagram(with_ends, blind)
