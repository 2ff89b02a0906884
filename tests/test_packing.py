"""Sphere packing: validity by brute force for every container, the Voronoi cross-check of the
lowest-first candidates, analytic cases, reproducibility, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from vdswarp import packing, voronoi
from vdswarp.cli import main as cli_main
from vdswarp.io import read_balls

MESHES = Path(__file__).resolve().parents[1] / ".." / "shared" / "meshes"
REL = 1e-9


def _no_overlap(C, R):
    """Brute force: every pair at distance >= (r_i + r_j)(1 - 1e-9)."""
    D = np.sqrt(((C[:, None, :] - C[None, :, :]) ** 2).sum(-1))
    np.fill_diagonal(D, np.inf)
    S = R[:, None] + R[None, :]
    return bool((D >= S * (1 - REL)).all())


def _inside_box(C, R, L):
    L = np.asarray(L, dtype=float)
    return bool(((C - R[:, None] >= -REL * L.max()) & (C + R[:, None] <= L * (1 + REL))).all())


def _inside_cylinder(C, R, D, H):
    rho = np.sqrt(C[:, 0] ** 2 + C[:, 1] ** 2)
    s = max(D, H)
    return bool(((rho + R <= D / 2 + REL * s) & (C[:, 2] - R >= -REL * s) & (C[:, 2] + R <= H + REL * s)).all())


def _point_triangle_distance(P, tri):
    """Brute-force distance from points P (n, 3) to triangles tri (m, 3, 3), min over triangles."""
    best = np.full(len(P), np.inf)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    for k in range(0, len(P), 64):
        p = P[k : k + 64, None, :]
        ab, ac, ap = b - a, c - a, p - a
        d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
        bp = p - b
        d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
        cp = p - c
        d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
        va = d3 * d6 - d5 * d4
        vb = d5 * d2 - d1 * d6
        vc = d1 * d4 - d3 * d2
        denom = va + vb + vc
        with np.errstate(divide="ignore", invalid="ignore"):
            v = vb / denom
            w = vc / denom
        q = a + v[..., None] * ab + w[..., None] * ac  # interior projection
        # edges and vertices
        cands = [q]
        for e0, e1 in ((a, b), (b, c), (c, a)):
            e = e1 - e0
            tt = np.clip(((p - e0) * e).sum(-1) / (e * e).sum(-1), 0, 1)
            cands.append(e0 + tt[..., None] * e)
        inside = (va >= 0) & (vb >= 0) & (vc >= 0)
        dist = np.full(inside.shape, np.inf)
        dist = np.where(inside, np.linalg.norm(p - q, axis=-1), dist)
        for qq in cands[1:]:
            dist = np.minimum(dist, np.linalg.norm(p - qq, axis=-1))
        best[k : k + 64] = dist.min(axis=1)
    return best


def _winding_inside(P, tri):
    """Generalised winding number (solid angles), > 0.5 inside."""
    w = np.zeros(len(P))
    for k in range(0, len(P), 64):
        a = tri[None, :, 0] - P[k : k + 64, None]
        b = tri[None, :, 1] - P[k : k + 64, None]
        c = tri[None, :, 2] - P[k : k + 64, None]
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        num = (a * np.cross(b, c)).sum(-1)
        den = la * lb * lc + (a * b).sum(-1) * lc + (b * c).sum(-1) * la + (c * a).sum(-1) * lb
        w[k : k + 64] = (2 * np.arctan2(num, den)).sum(-1) / (4 * np.pi)
    return w > 0.5


# -- exact solver ---------------------------------------------------------------------------


def test_tangent_spheres_plane_and_three_balls_is_tangent():
    rng = np.random.default_rng(1)
    C = rng.uniform(2, 8, (3, 3))
    R = rng.uniform(0.5, 1.5, 3)
    A, B = packing._stack_rows(
        [packing._rows_ball(C[[k]], R[[k]]) for k in range(3)] + [packing._rows_plane([0, 0, 1.0, 0.0])]
    )
    c, t, ok = packing.tangent_spheres(A, B)
    assert ok.any()
    for p, tt in zip(c[ok], t[ok]):
        assert abs(p[2] - tt) < 1e-9
        np.testing.assert_allclose(np.linalg.norm(C - p, axis=1), R + tt, rtol=1e-10)


def test_cylinder_wall_tangent_spheres_touch_wall_and_balls():
    R = 10.0
    C = np.array([[3.0, 1.0, 4.0], [2.0, -3.0, 5.0], [4.0, 2.0, 8.0]])
    r = np.array([1.0, 1.5, 1.2])
    A3, B3 = packing._stack_rows([packing._rows_ball(C[[k]], r[[k]]) for k in range(3)])
    cen, t = packing._cylinder_variable_t(A3, B3, R, 0.01, R)
    assert len(t) >= 1
    for p, tt in zip(cen, t):
        assert abs(np.hypot(p[0], p[1]) - (R - tt)) < 1e-9
        np.testing.assert_allclose(np.linalg.norm(C - p, axis=1), r + tt, rtol=1e-9)


# -- validity for every container -------------------------------------------------------------


@pytest.mark.parametrize("algorithm", ["dense", "V", "VE"])
def test_box_equal_radii_valid(algorithm):
    res = packing.pack(packing.Box(20, 16, 12), radius=2.0, algorithm=algorithm)
    assert res.stats["count"] > 5
    assert _inside_box(res.centers, res.radii, (20, 16, 12))
    assert _no_overlap(res.centers, res.radii)
    assert res.stats["count"] == len(res.radii)  # scaffolding not counted


@pytest.mark.parametrize("L", [20.0, 30.0])
def test_box_different_radii_valid(L):
    res = packing.pack(packing.Box(L, L, L), rmin=2.0)
    assert res.stats["count"] > 3
    assert res.radii.min() >= 2.0 * (1 - REL)
    assert _inside_box(res.centers, res.radii, (L, L, L))
    assert _no_overlap(res.centers, res.radii)


@pytest.mark.parametrize("D, H", [(20.0, 20.0), (16.0, 24.0)])
def test_cylinder_different_radii_dense_valid_and_saturated(D, H):
    """Different radii in a cylinder: the first (inscribed) ball alone has no Voronoi edge or face,
    so the first wall candidates are ball + plane + cylinder wall on meridian planes; the packing
    must go on past that ball, stay valid and leave no void that holds a ball of rmin."""
    rmin = 1.5
    res = packing.pack(packing.Cylinder(D, H), rmin=rmin)
    assert res.stats["count"] > 10
    assert res.radii.min() >= rmin * (1 - REL)
    assert _inside_cylinder(res.centers, res.radii, D, H)
    assert _no_overlap(res.centers, res.radii)
    # saturation by brute force on random points: no point clears rmin from the walls and balls
    rng = np.random.default_rng(0)
    P = rng.uniform([-D / 2, -D / 2, 0], [D / 2, D / 2, H], (40000, 3))
    wall = np.minimum(np.minimum(P[:, 2], H - P[:, 2]), D / 2 - np.hypot(P[:, 0], P[:, 1]))
    gap = (np.sqrt(((P[:, None] - res.centers[None]) ** 2).sum(-1)) - res.radii).min(1)
    assert np.minimum(wall, gap).max() < rmin
    assert res.stats["volume_fraction"] > 0.6


@pytest.mark.parametrize("kw", [dict(radius=2.0), dict(radius=2.0, algorithm="V"), dict(radius=2.0, algorithm="VE")])
def test_cylinder_valid(kw):
    res = packing.pack(packing.Cylinder(20, 14), **kw)
    assert res.stats["count"] > 5
    assert _inside_cylinder(res.centers, res.radii, 20, 14)
    assert _no_overlap(res.centers, res.radii)


def test_mesh_bunny_valid_by_brute_force():
    path = MESHES / "bunny.obj"
    if not path.exists():
        pytest.fail(f"{path} missing: the shared meshes are part of the test data")
    cont = packing.MeshContainer(path, scale=40.0)
    res = packing.pack(cont, radius=2.0, algorithm="VE", scaffold_points=800, seed=3)
    assert res.stats["count"] > 10
    tri = np.asarray(cont.mesh.vertices)[np.asarray(cont.mesh.faces)]
    assert _winding_inside(res.centers, tri).all()
    d = _point_triangle_distance(res.centers, tri)
    assert (d >= res.radii * (1 - REL)).all()
    assert _no_overlap(res.centers, res.radii)
    assert 0.2 < res.stats["volume_fraction"] < 0.75


def test_mesh_different_radii_dense_valid_by_brute_force():
    """The default (dense, largest first) with different radii in the bunny: every ball inside by
    the winding number and at least its radius from every triangle, no overlaps."""
    cont = packing.MeshContainer(MESHES / "bunny.obj", scale=40.0)
    res = packing.pack(cont, rmin=1.5, scaffold_points=1000, seed=2)
    assert res.stats["count"] > 10
    tri = np.asarray(cont.mesh.vertices)[np.asarray(cont.mesh.faces)]
    assert _winding_inside(res.centers, tri).all()
    d = _point_triangle_distance(res.centers, tri)
    assert (d >= res.radii * (1 - REL)).all()
    assert _no_overlap(res.centers, res.radii)
    assert res.radii.min() >= 1.5 * (1 - REL)
    # the exact wall-tangent candidates: most balls touch the wall (to the float32 mesh margin)
    assert ((d - res.radii) < 1e-3 * res.radii).mean() > 0.6


def _icosphere(tmp_path, R):
    import trimesh

    f = tmp_path / "sphere.obj"
    trimesh.creation.icosphere(subdivisions=4, radius=R).export(f)
    return packing.MeshContainer(f)


def test_mesh_push_finds_the_largest_ball(tmp_path):
    """The wall push (local search away from the nearest obstacle) on analytic cases in a sphere
    mesh of radius 10: alone, a candidate at x = 4 grows towards the inscribed ball (r -> 10); next
    to a ball of radius 5 at the centre, a candidate at x = 6 (fit 1) grows towards the ball in the
    gap, centred at x = 7.5 with r = 2.5. The results stay inside (brute force) and clear the ball."""
    R = 10.0
    cont = _icosphere(tmp_path, R)
    tri = np.asarray(cont.mesh.vertices)[np.asarray(cont.mesh.faces)]
    facet = R - np.abs(packing.MeshContainer.clearance(cont, np.zeros((1, 3))))[0]  # faceting error
    tol = 1e-11 * cont.size
    # alone
    index = packing._BallIndex(np.zeros((0, 3)), np.zeros(0))
    P = np.array([[4.0, 0.0, 0.0], [0.0, -3.0, 2.0]])
    clr, away = cont.query(P)
    rho = np.minimum(clr, R) - tol
    Q, r = packing._mesh_push(cont, index, np.zeros((0, 3)), P, rho, clr, away, R, tol)
    assert (r > rho + 2).all() and (r >= R - facet - 1.0).all()
    assert (_point_triangle_distance(Q, tri) >= r * (1 - REL)).all() and _winding_inside(Q, tri).all()
    # beside a ball
    bc, br = np.zeros((1, 3)), np.array([5.0])
    index = packing._BallIndex(bc, br)
    P = np.array([[6.0, 0.0, 0.0]])
    clr, away = cont.query(P)
    gap = index.gap(P, R)
    rho = np.minimum(np.minimum(gap, clr), R) - tol
    Q, r = packing._mesh_push(cont, index, bc, P, rho, clr, away, R, tol)
    assert rho[0] == pytest.approx(1.0, abs=0.05)
    assert 2.5 - facet - 0.15 <= r[0] <= 2.5 + 1e-9
    assert np.linalg.norm(Q[0]) - 5.0 >= r[0] * (1 - REL)
    assert (_point_triangle_distance(Q, tri) >= r * (1 - REL)).all()


def _wall_tangent_case(cont, C, r, s, x0):
    """Sphere tangent to the wall (starting from the face plane at surface point s) and the balls."""
    gens_c = np.concatenate([s[None], C])
    gens_r = np.concatenate([[0.0], r])
    q, nin = cont.closest(s[None])
    A, B, w = packing._generator_rows(np.array([[0, 1, 2, 3]]), gens_c, gens_r, 1, nin)
    x, t, ok = packing._mesh_wall_tangent(cont, A, B, w, np.asarray(x0, dtype=float)[None])
    assert ok[0] and t[0] > 0
    return x[0], t[0]


def test_mesh_wall_tangent_box_face_matches_the_plane_solution(tmp_path):
    """In a box mesh the wall-tangent sphere of a floor scaffold point and three balls is the exact
    sphere tangent to the plane z = 0 and the balls (independent check: the plane rows solved
    directly, and brute-force distances to the 12 triangles)."""
    import trimesh

    f = tmp_path / "box.obj"
    trimesh.creation.box(extents=[10, 10, 10]).apply_translation([5, 5, 5]).export(f)
    cont = packing.MeshContainer(f)
    C = np.array([[3.0, 3.0, 4.0], [6.0, 4.0, 3.5], [4.0, 7.0, 4.5]])
    r = np.array([1.5, 1.2, 1.0])
    x, t = _wall_tangent_case(cont, C, r, np.array([4.5, 4.5, 0.0]), [4.5, 4.5, 1.0])
    rows = [packing._rows_ball(C[[k]], r[[k]]) for k in range(3)] + [packing._rows_plane([0, 0, 1.0, 0.0])]
    A, B = packing._stack_rows(rows)
    c, tt, ok = packing.tangent_spheres(A, B)
    k = np.argmin(np.where(ok[0], np.linalg.norm(c[0] - x, axis=1), np.inf))
    np.testing.assert_allclose(x, c[0, k], atol=1e-9)
    np.testing.assert_allclose(t, tt[0, k], atol=1e-9)
    tri = np.asarray(cont.mesh.vertices)[np.asarray(cont.mesh.faces)]
    assert abs(_point_triangle_distance(x[None], tri)[0] - t) < 1e-9
    np.testing.assert_allclose(np.linalg.norm(C - x, axis=1), r + t, rtol=1e-10)


def test_mesh_wall_tangent_on_a_curved_mesh_touches_the_surface(tmp_path):
    """On a faceted sphere (radius 10) the start plane (the scaffold point's face) is only near the
    wall where the sphere touches it; after the tangent-plane moves the sphere touches the mesh
    (brute-force distance to the triangles = its radius) and the three balls exactly."""
    cont = _icosphere(tmp_path, 10.0)
    tri = np.asarray(cont.mesh.vertices)[np.asarray(cont.mesh.faces)]
    C = np.array([[2.0, 0.0, 0.0], [-1.0, 2.5, 0.5], [-1.0, -2.0, 2.0]])
    r = np.array([3.0, 2.0, 2.5])
    d = np.array([0.3, 0.2, -0.9])
    s = 10.0 * d / np.linalg.norm(d)
    s = cont.closest(s[None])[0][0]  # a point on the faceted surface
    x, t = _wall_tangent_case(cont, C, r, s, s * 0.8)
    np.testing.assert_allclose(np.linalg.norm(C - x, axis=1), r + t, rtol=1e-9)
    dist = _point_triangle_distance(x[None], tri)[0]
    assert _winding_inside(x[None], tri)[0]
    assert abs(dist - t) < 1e-5 * 10.0
    # the start (the face plane of s, not moved) is off the surface: the moves matter
    q, nin = cont.closest(s[None])
    gc, gr = np.concatenate([s[None], C]), np.concatenate([[0.0], r])
    A, B, w = packing._generator_rows(np.array([[0, 1, 2, 3]]), gc, gr, 1, nin)
    x0, t0, _ = packing._mesh_wall_tangent(cont, A, B, w, (s * 0.8)[None], iters=0)
    assert abs(_point_triangle_distance(x0, tri)[0] - t0[0]) > 100 * abs(dist - t)


# -- analytic cases ---------------------------------------------------------------------------


def test_one_row_simple_cubic_box():
    """A 2r x 2r x 2rk box holds exactly a column of k balls at the simple cubic sites; a
    2rk x 2r x 2r box a row."""
    r = 1.0
    res = packing.pack(packing.Box(2.0, 2.0, 10.0), radius=r)
    assert res.stats["count"] == 5
    np.testing.assert_allclose(np.sort(res.centers[:, 2]), [1, 3, 5, 7, 9], atol=1e-9)
    np.testing.assert_allclose(res.centers[:, :2], 1.0, atol=1e-9)
    res = packing.pack(packing.Box(8.0, 2.0, 2.0), radius=r)
    assert res.stats["count"] == 4
    np.testing.assert_allclose(np.sort(res.centers[:, 0]), [1, 3, 5, 7], atol=1e-9)


@pytest.mark.parametrize("L, n", [((12, 12, 4), 9), ((8, 8, 4), 4), ((8, 8, 8), 8), ((12, 12, 12), 27), ((16, 16, 16), 64)])
def test_exact_multiple_boxes_hold_the_simple_cubic_count(L, n):
    """A box an exact multiple of 2r holds the simple cubic lattice; the default keeps it where
    lowest-first's hexagonal rows hold fewer (12 x 12 x 4 with r = 2 gave 8, the 12-cube 23)."""
    res = packing.pack(packing.Box(*L), radius=2.0)
    assert res.stats["count"] >= n
    assert _inside_box(res.centers, res.radii, L) and _no_overlap(res.centers, res.radii)


def test_narrow_cylinders_equal_radii():
    """Cylinders with D <= 4r: D = 2r is a stack on the axis (6 balls in H = 40 with r = 3); D = 4r
    has two balls per layer, layers turned by 90 degrees (9 layers); both gave 1 ball before."""
    res = packing.pack(packing.Cylinder(6, 40), radius=3.0)
    assert res.stats["count"] == 6
    np.testing.assert_allclose(res.centers[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.sort(res.centers[:, 2]), [3, 9, 15, 21, 27, 33], atol=1e-9)
    for D, n in ((12, 18), (8, 7), (12.5, 19)):
        res = packing.pack(packing.Cylinder(D, 40), radius=3.0)
        assert res.stats["count"] >= n
        assert _inside_cylinder(res.centers, res.radii, D, 40) and _no_overlap(res.centers, res.radii)


@pytest.mark.parametrize(
    "cont, kw, n",
    [
        (("box", 7, 30, 30), dict(rmin=1.0), 80),
        (("box", 6, 30, 30), dict(rmin=1.0, rmax=3.0), 80),
        (("cyl", 10, 40), dict(rmin=1.0), 30),
        (("cyl", 6, 40), dict(rmin=2.0, rmax=3.0), 5),
        (("cyl", 40, 6), dict(rmin=1.0), 120),
    ],
)
def test_thin_containers_different_radii(cont, kw, n):
    """Dense with different radii starts from one inscribed ball; where it touches two opposite
    walls (a slab, a narrow or a flat cylinder) no sphere tangent to it and three other objects
    existed and the packing stopped at 1 ball (``--algorithm V``: 94 in the 7 x 30 x 30 box)."""
    c = packing.Box(*cont[1:]) if cont[0] == "box" else packing.Cylinder(*cont[1:])
    res = packing.pack(c, **kw)
    assert res.stats["count"] >= n
    assert res.radii.min() >= kw["rmin"] and res.radii.max() <= kw.get("rmax", math.inf)
    if cont[0] == "box":
        assert _inside_box(res.centers, res.radii, cont[1:])
    else:
        assert _inside_cylinder(res.centers, res.radii, *cont[1:])
    assert _no_overlap(res.centers, res.radii)
    assert res.stats["volume_fraction"] > 0.5


@pytest.mark.parametrize(
    "cont, r, algorithm, n",
    [(("box", 12, 12, 4), 2.0, "V", 4), (("box", 6, 30, 30), 3.0, "VE", 10), (("cyl", 60, 6), 3.0, "V", 40),
     (("cyl", 6, 40), 3.0, "VE", 3)],
)
def test_V_and_VE_in_containers_exactly_2r_thick(cont, r, algorithm, n):
    """A Voronoi vertex or edge point off the mid-plane of a slab exactly 2r thick never held a
    ball: 0 balls. Candidates are moved the least into the region where a ball fits the walls."""
    c = packing.Box(*cont[1:]) if cont[0] == "box" else packing.Cylinder(*cont[1:])
    res = packing.pack(c, radius=r, algorithm=algorithm)
    assert res.stats["count"] >= n
    if cont[0] == "box":
        assert _inside_box(res.centers, res.radii, cont[1:])
    else:
        assert _inside_cylinder(res.centers, res.radii, *cont[1:])
    assert _no_overlap(res.centers, res.radii)


def test_radii_are_never_below_rmin():
    """Balls that fit rmin only to round-off were emitted at rmin - 1e-11 L (0.99999999980 for
    rmin 1): every radius is now in [rmin, rmax] exactly, still without overlaps."""
    res = packing.pack(packing.Box(20, 20, 20), rmin=1.0, algorithm="VE")
    assert res.radii.min() >= 1.0 and (res.radii == 1.0).any()
    assert _no_overlap(res.centers, res.radii)
    res = packing.pack(packing.Box(20, 20, 20), rmin=1.0, rmax=2.0)
    assert res.radii.min() >= 1.0 and res.radii.max() <= 2.0


def test_cube_holding_exactly_one_ball():
    res = packing.pack(packing.Box(2.0, 2.0, 2.0), radius=1.0)
    assert res.stats["count"] == 1
    np.testing.assert_allclose(res.centers[0], [1.0, 1.0, 1.0], atol=1e-12)


def test_largest_first_puts_inscribed_ball_first():
    res = packing.pack(packing.Box(10, 10, 10), rmin=1.0)
    assert res.radii[0] == pytest.approx(5.0, rel=5e-3)  # shifted off-centre by ~1e-3 L
    # the eight corner balls touch three walls and the big ball: 5 (sqrt 3 - 1) / (sqrt 3 + 1)
    rc = 5 * (math.sqrt(3) - 1) / (math.sqrt(3) + 1)
    assert np.isclose(res.radii, rc, rtol=2e-2).sum() == 8


# -- the lowest-first candidates are the Voronoi edge points at radius r -----------------------


def test_ball_triple_candidates_match_voronoi_edge_points():
    rng = np.random.default_rng(5)
    # a 10-cube: the 14-cube's 370 balls make voronoi.build stall since the relative-tolerance
    # change (reproducer /tmp/packing2/stall_equal_cube14_r1.npz, reported to the Voronoi owner)
    L = 10
    res = packing.pack(packing.Box(L, L, L), radius=1.0)
    C = res.centers
    r = 1.0
    d = voronoi.build(C, np.full(len(C), r))
    _, pts = d.edge_points_at_radius(r)
    # every edge point at radius r is an empty sphere of radius r touching three balls
    gap = np.sqrt(((pts[:, None] - C[None]) ** 2).sum(-1)).min(1) - 2 * r
    assert np.abs(gap).max() < 1e-8
    # the saturated packing leaves no such point inside the container (else lowest-first would
    # have taken it): all lie outside [r, L - r]^3
    inside = ((pts >= r - 1e-9) & (pts <= L - r + 1e-9)).all(axis=1)
    assert not inside.any()
    _ = rng


# -- reproducibility and stats -----------------------------------------------------------------


def test_reproducible_with_seed(tmp_path):
    out = []
    for k in range(2):
        f = tmp_path / f"a{k}.xyzr"
        assert cli_main(["pack", "cube", "--size", "12", "--radius", "1.5", "--seed", "7", "--output", str(f), "--quiet"]) == 0
        out.append(read_balls(f))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    cont = packing.MeshContainer(MESHES / "bunny.obj", scale=30.0)
    a = packing.pack(cont, radius=2.0, algorithm="V", seed=11, scaffold_points=400)
    b = packing.pack(cont, radius=2.0, algorithm="V", seed=11, scaffold_points=400)
    np.testing.assert_array_equal(a.centers, b.centers)


def test_cli_outputs_and_stats(tmp_path):
    st = tmp_path / "s.json"
    for ext in (".xyzr", ".npz", ".ply", ".usd"):
        f = tmp_path / f"p{ext}"
        rc = cli_main(["pack", "cylinder", "--diameter", "12", "--height", "8", "--radius", "1.5",
                       "--output", str(f), "--stats", str(st), "--quiet"])
        assert rc == 0 and f.exists()
    s = json.loads(st.read_text())
    assert s["count"] > 0 and 0 < s["volume_fraction"] < 0.75
    assert sum(s["radius_histogram"]["counts"]) == s["count"]
    assert sum(r["accepted"] for r in s["iterations"]) == s["count"]
    c, r = read_balls(tmp_path / "p.npz")
    assert len(r) == s["count"]


# -- bad input ---------------------------------------------------------------------------------


def test_singular_tangent_system_is_skipped():
    """Four wall planes of a torus whose float32 normals lie in one meridian plane: rank 3, yet
    the cofactor test passed them (|u1| ~ 1e-9) and the batched solve raised 'Singular matrix'
    (``vdswarp pack mesh torus.obj --radius 1``). Now the candidate is skipped, the rest solved."""
    A1 = np.array([[-0.4527934646563147, 0.13735339473086683, -0.8809722602445762, -1.0, 0.0],
                   [0.9161057087818627, -0.27789762711853017, -0.289003873986442, -1.0, 0.0],
                   [-0.9523763602612619, 0.288900210671582, 0.09754966268227876, -1.0, 0.0],
                   [-0.8448483433069808, 0.25628193925803944, -0.46962841100341074, -1.0, 0.0]])
    B1 = np.array([-7.69123636395722, 6.554799983182142, -12.875698556672814, -11.760484041448986])
    A2, B2 = packing._stack_rows([packing._rows_ball([[3.0, 3, 3]], [1.0])] + [packing._rows_plane(p) for p in
                                  ([1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0])])
    c, t, ok = packing.tangent_spheres(np.stack([A1, A2[0]]), np.stack([B1, B2[0]]))
    assert not ok[0].any() and ok[1].any()
    k = np.nonzero(ok[1])[0][0]
    np.testing.assert_allclose(c[1, k], t[1, k], rtol=1e-12)  # touches the three planes


def test_mesh_smaller_than_a_ball_is_an_error(tmp_path, capsys):
    out = tmp_path / "o.xyzr"
    rc = cli_main(["pack", "mesh", str(MESHES / "bunny.obj"), "--radius", "5", "--output", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists()
    assert err.count("\n") == 1 and "radius 5" in err and "largest inscribed ball" in err
    with pytest.raises(ValueError, match="no ball of radius 5"):
        packing.pack(packing.MeshContainer(MESHES / "bunny.obj"), radius=5.0)


def test_max_balls_below_one_is_an_error(capsys):
    for m in (0, -2):
        with pytest.raises(ValueError, match="max_balls"):
            packing.pack(packing.Box(10, 10, 10), radius=1.0, max_balls=m)
        assert cli_main(["pack", "cube", "--size", "10", "--radius", "1", "--max-balls", str(m), "--quiet"]) == 2
        assert "--max-balls" in capsys.readouterr().err
    assert packing.pack(packing.Box(10, 10, 10), radius=1.0, max_balls=1).stats["count"] == 1


def test_mesh_error_texts(tmp_path, capsys):
    """A missing file says so only; an open mesh suggests repairing it (not an SPH option)."""
    assert cli_main(["pack", "mesh", str(tmp_path / "none.obj"), "--radius", "1"]) == 2
    err = capsys.readouterr().err
    assert "no such mesh file" in err and "closed" not in err
    with pytest.raises(ValueError) as e:
        packing.MeshContainer(MESHES / "bunny_with_holes.obj")
    assert "repair" in str(e.value) and "two-sided" not in str(e.value)


def test_progress_line_clears_the_previous_one(capsys, monkeypatch):
    import sys

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)  # rewritten in place
    p = packing._Progress(False, "dense")
    p("a long message " * 4, force=True)
    p("short", force=True)
    first, second = capsys.readouterr().err.split("\r")[1:]
    assert len(second) >= len(first) and second.rstrip().endswith("short")



@pytest.mark.parametrize("name", ["bunny_with_holes.obj", "mug_nonmanifold.obj"])
def test_open_meshes_are_refused(name, capsys):
    with pytest.raises(ValueError, match="not closed"):
        packing.MeshContainer(MESHES / name)
    assert cli_main(["pack", "mesh", str(MESHES / name), "--rmin", "1"]) == 2
    assert "not closed" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["cube", "--size", "10", "--rmin", "3", "--rmax", "2"], "larger than rmax"),
        (["cube", "--size", "4", "--radius", "3"], "smaller than one ball"),
        (["cube", "--size", "-1", "--radius", "1"], "positive"),
        (["cylinder", "--diameter", "0", "--height", "5", "--radius", "1"], "positive"),
        (["cube", "--size", "10", "--radius", "0"], "positive"),
        (["cube", "--size", "10"], "radius"),
        (["cube", "--size", "10", "--radius", "1", "--output", "x.usdc"], "unknown format"),
        (["cylinder", "--diameter", "5", "--radius", "1"], "--height"),
        (["cube", "--size", "10", "--diameter", "5", "--radius", "1"], "--diameter"),
        (["cylinder", "--diameter", "5", "--height", "5", "--scale", "3", "--radius", "1"], "--scale"),
        (["mesh", str(MESHES / "bunny.obj"), "--size", "10", "--radius", "1"], "--size"),
        (["cube", "--size", "10", "--radius", "1", "--output", "/tmp/vdswarp_same.npz", "--stats",
          "/tmp/../tmp/vdswarp_same.npz"], "name the same file"),
    ],
)
def test_bad_inputs_clear_errors(argv, msg, capsys):
    assert cli_main(["pack", *argv, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1


def test_tiny_radius_with_max_balls_is_quick_and_too_tiny_is_an_error():
    # the exact-box second run once built the whole simple cubic lattice ((L / 2r)^3 sites) even
    # when --max-balls had capped the first run: 3 GB at r = 0.01 in a 10 cube, a MemoryError at 1e-4
    from vdswarp import packing

    res = packing.pack(packing.Box(10.0, 10.0, 10.0), radius=1e-4, max_balls=50, quiet=True)
    assert len(res.radii) == 50
    with pytest.raises(ValueError, match="below 1e-07 x the container size"):
        packing.pack(packing.Box(10.0, 10.0, 10.0), radius=1e-300, quiet=True)


def test_V_in_a_cylinder_slightly_wider_than_a_ball_stacks_two():
    # D = 2.05 r: a second ball touches only the first and the wall, never a Voronoi vertex or
    # edge point; V placed 1 ball where 2 stack (H = 4.01 r)
    res = packing.pack(packing.Cylinder(5.85685, 11.4539), radius=2.857, algorithm="V", quiet=True)
    assert len(res.radii) == 2
    c = res.centers
    assert np.linalg.norm(c[0] - c[1]) >= 2 * 2.857 * (1 - 1e-9)


@pytest.mark.parametrize("cont, kw", [
    (packing.Box(2, 2, 2), dict(rmin=1.0, rmax=2.0)),
    (packing.Box(10, 10, 10), dict(rmin=5.0)),
    (packing.Box(10, 3, 7), dict(rmin=1.499, rmax=1.5)),
    (packing.Cylinder(2.0, 40.0), dict(rmin=1.0)),
    (packing.Cylinder(2.0, 10.0), dict(rmin=0.9995)),
])
def test_rmin_about_the_inradius_keeps_radii_and_counts(cont, kw):
    # the first (inscribed) ball was moved off the centre by 1e-3 of the size and shrunk below
    # rmin (cube 2, rmin 1: one ball of 0.998); and it was in no iteration's counts
    res = packing.pack(cont, **kw)
    assert res.stats["count"] >= 1 and res.radii.min() >= kw["rmin"]
    assert _no_overlap(res.centers, res.radii)
    assert sum(it["accepted"] for it in res.stats["iterations"]) == res.stats["count"]


@pytest.mark.parametrize("cont", [packing.Box(1.0, 24.0, 1.0), packing.Cylinder(3.0, 24.0)])
def test_V_with_rmin_fills_long_thin_containers(cont):
    # the start generators were spaced by 1/12 of the largest side: a 1 x 100 x 1 box had four per
    # long face, its diagram offered almost no candidate and V stopped at 18 balls (0.6%)
    # (before: 0.17 and 0.50; now 0.57 and 0.63)
    res = packing.pack(cont, rmin=0.1 if isinstance(cont, packing.Box) else 0.3, algorithm="V")
    assert res.stats["volume_fraction"] > 0.55
    assert _no_overlap(res.centers, res.radii)


@pytest.mark.parametrize("algorithm", ["V", "VE"])
def test_V_VE_place_the_inscribed_ball_when_only_it_fits(algorithm):
    # no Voronoi vertex of the boundary generators fits rmin = the inradius: "no ball of radius 1
    # was placed ...; its largest inscribed ball has radius 1" (exit 2)
    res = packing.pack(packing.Box(2.0, 2.0, 2.0), rmin=1.0, rmax=2.0, algorithm=algorithm)
    assert res.stats["count"] == 1 and res.radii[0] == 1.0
    np.testing.assert_allclose(res.centers[0], [1.0, 1.0, 1.0])
    assert sum(it["accepted"] for it in res.stats["iterations"]) == 1


def test_mesh_with_a_nan_vertex_names_it(tmp_path, capsys):
    # was refused as "not closed (3 boundary edges)" with a trimesh warning
    p = tmp_path / "nan.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 nan\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    assert cli_main(["pack", "mesh", str(p), "--radius", "0.1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "vertex 3 has a non-finite coordinate" in err and err.count("\n") == 1


# -- units, thin containers with different radii, outputs naming the input ---------------------


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (5.0, 5.0, 5.0), (-3.0, 7.0, 100.0)])
def test_tangent_spheres_do_not_depend_on_the_unit_of_length(offset):
    """Three balls of radius s, centres (0,0,0), (2,0,0), (1,sqrt 3,0) (+ offset) times s, and a
    fixed radius s: two tangent spheres at every scale. A fixed 1e-10 threshold on rows whose w
    column carries length^2 found none at s <= 1e-6 and one with the offset at s >= 1e6."""
    base = np.array([[0.0, 0, 0], [2, 0, 0], [1, math.sqrt(3), 0]]) + offset
    for k in range(-18, 19):
        s = 10.0 ** (k / 2)
        A1, B1 = packing._rows_ball(base * s, np.full(3, s))
        A2, B2 = packing._rows_fix(s, 1)
        A, B = np.concatenate([A1, A2])[None], np.concatenate([B1, B2])[None]
        c, t, ok = packing.tangent_spheres(A, B)
        assert ok.sum() == 2, s
        d = np.linalg.norm(c[0][:, None, :] - base[None] * s, axis=2)
        np.testing.assert_allclose(d, 2 * s, rtol=1e-9)
        np.testing.assert_allclose(t[0], s, rtol=1e-9)


@pytest.mark.parametrize("s", [1e-9, 1e6])
def test_a_scaled_container_packs_the_same_balls(s):
    """cube --size 2e-8 --rmin 2e-9 --rmax 5e-9 placed 15 balls where --size 20 --rmin 2 --rmax 5
    places 30; now the packing is the unit one times s (power-of-ten scales: to round-off)."""
    a = packing.pack(packing.Box(12.0, 12.0, 12.0), rmin=2.0, rmax=4.0)
    b = packing.pack(packing.Box(12 * s, 12 * s, 12 * s), rmin=2 * s, rmax=4 * s)
    assert b.stats["count"] == a.stats["count"]
    np.testing.assert_allclose(b.centers / s, a.centers, atol=1e-9 * 12)
    np.testing.assert_allclose(b.radii / s, a.radii, rtol=1e-9)


def test_scaling_by_a_power_of_2_to_the_14_packs_bit_identically():
    """Scales 2^(14 k) keep the round-off of every tangent-sphere system (``tangent_spheres``), so
    even chaotic lowest-first (equal radii) gives the same balls times the scale."""
    a = packing.pack(packing.Box(20.0, 20.0, 20.0), radius=3.0)
    for s in (2.0**-28, 2.0**28):
        b = packing.pack(packing.Box(20 * s, 20 * s, 20 * s), radius=3 * s)
        np.testing.assert_array_equal(b.centers / s, a.centers)


@pytest.mark.parametrize("algorithm", ["V", "VE"])
@pytest.mark.parametrize("cont, kw, n", [
    (packing.Box(40.0, 8.0, 8.0), dict(rmin=3.9, rmax=4.0), 5),
    (packing.Box(2.0, 2.0, 16.0), dict(rmin=0.99, rmax=1.0), 6),
    (packing.Cylinder(2.0, 16.0), dict(rmin=1.0), 6),
])
def test_V_VE_with_different_radii_fill_containers_about_2_rmin_thick(algorithm, cont, kw, n):
    """Only the inscribed ball was placed (1): no Voronoi vertex lies where a ball of rmin fits a
    slab or tube about 2 rmin thick. Candidates are now moved there, as for equal radii."""
    res = packing.pack(cont, algorithm=algorithm, **kw)
    assert res.stats["count"] >= n
    assert res.radii.min() >= kw["rmin"] and res.radii.max() <= kw.get("rmax", math.inf)
    assert _no_overlap(res.centers, res.radii)
    if isinstance(cont, packing.Box):
        assert _inside_box(res.centers, res.radii, (cont.lx, cont.ly, cont.lz))
    else:
        assert _inside_cylinder(res.centers, res.radii, cont.diameter, cont.height)


def test_outputs_never_overwrite_the_input_mesh(tmp_path, capsys):
    import os

    import trimesh

    mesh = tmp_path / "in.ply"
    trimesh.creation.box(extents=(4, 4, 4)).export(mesh)
    before = mesh.read_bytes()
    (tmp_path / "link.ply").symlink_to(mesh)
    os.link(mesh, tmp_path / "hard.ply")
    (tmp_path / "sub").mkdir()
    for flag, out in [("--output", mesh), ("--stats", mesh), ("--output", tmp_path / "link.ply"),
                      ("--stats", tmp_path / "hard.ply"), ("--output", tmp_path / "sub" / ".." / "in.ply")]:
        assert cli_main(["pack", "mesh", str(mesh), "--radius", "1", flag, str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"{flag} " in err and "is the input mesh" in err
    assert cli_main(["pack", "mesh", str(tmp_path / "link.ply"), "--radius", "1", "--stats", str(mesh)]) == 2
    assert "is the input mesh" in capsys.readouterr().err
    assert mesh.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == [
        "hard.ply", "in.ply", "link.ply", "sub"]


def test_negative_seed_names_the_flag(capsys):
    assert cli_main(["pack", "cube", "--size", "10", "--radius", "3", "--seed", "-1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--seed" in err and err.count("\n") == 1
    with pytest.raises(ValueError, match="seed must be"):
        packing.pack(packing.Box(10.0, 10.0, 10.0), radius=3.0, seed=-1)


@pytest.mark.parametrize("flag", ["--stats", "--plot", "--output"])
def test_empty_output_paths_are_errors(tmp_path, monkeypatch, capsys, flag):
    """``--stats ""`` was taken for no stats file (a shell variable left empty went unnoticed)."""
    from vdswarp import cli

    monkeypatch.chdir(tmp_path)
    assert cli.main(["pack", "cube", "--size", "10", "--radius", "2", flag, ""]) == 2
    assert "empty path" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
