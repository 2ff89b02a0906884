"""Boundaries of kernels/collide.py: analytic walls, mesh validation, tunnelling, and balls poured into
a cup-shaped mesh and onto the bunny, checked with an independent numpy oracle (closest point on
triangles, generalised winding number), not with the Warp mesh queries under test."""

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
import warp as wp

from vdswarp.sph import WATER, Cylinder, Emitter, SPHModel, SPHSolver, apply_boundaries, load_mesh

DEVICE = "cpu"
MESHES = Path(__file__).resolve().parents[1] / ".." / "shared" / "meshes"


def _mesh_file(name):
    p = MESHES / name
    if not p.is_file():
        pytest.skip(f"shared mesh {p} is absent")
    return p


# --------------------------------------------------------------------------------------------------
# numpy oracle
# --------------------------------------------------------------------------------------------------
def closest_points_on_triangles(p, a, b, c):
    """Closest point of each triangle (a, b, c: (m, 3)) to the point p (3,) (Ericson, float64)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        out = a + ab * (vb / denom)[:, None] + ac * (vc / denom)[:, None]
        w_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
        out[m] = (b + (c - b) * w_bc[:, None])[m]
        w_ac = d2 / (d2 - d6)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out[m] = (a + ac * w_ac[:, None])[m]
        m = (d6 >= 0) & (d5 <= d6)
        out[m] = c[m]
        v_ab = d1 / (d1 - d3)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out[m] = (a + ab * v_ab[:, None])[m]
        m = (d3 >= 0) & (d4 <= d3)
        out[m] = b[m]
        m = (d1 <= 0) & (d2 <= 0)
        out[m] = a[m]
    return out


def mesh_distance_and_winding(points, mesh):
    """(unsigned distance to the surface, generalised winding number) per point, brute force."""
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    dist = np.empty(len(points))
    wind = np.empty(len(points))
    for i, p in enumerate(np.asarray(points, dtype=np.float64)):
        q = closest_points_on_triangles(p, a, b, c)
        dist[i] = np.sqrt(((q - p) ** 2).sum(1).min())
        x, y, z = a - p, b - p, c - p
        lx, ly, lz = (np.linalg.norm(v, axis=1) for v in (x, y, z))
        num = np.einsum("ij,ij->i", x, np.cross(y, z))
        den = lx * ly * lz + (x * y).sum(1) * lz + (y * z).sum(1) * lx + (z * x).sum(1) * ly
        wind[i] = np.arctan2(num, den).sum() / (2.0 * math.pi)
    return dist, wind


def test_oracle_on_a_box():
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    d, w = mesh_distance_and_winding(np.array([[0.0, 0, 0], [3.0, 0, 0], [0.5, 0.5, 2.0]]), box)
    np.testing.assert_allclose(d, [1.0, 2.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(w, [1.0, 0.0, 0.0], atol=1e-9)


def make_cup(r_out=0.05, r_in=0.04, height=0.08, floor=0.01, sections=48):
    """A closed cup-shaped solid (revolved profile), z up, its floor's bottom at z = 0."""
    prof = np.array([[0, 0], [r_out, 0], [r_out, height], [r_in, height], [r_in, floor], [0, floor]])
    m = trimesh.creation.revolve(prof, sections=sections)
    assert m.is_watertight
    return m


# --------------------------------------------------------------------------------------------------
# analytic walls
# --------------------------------------------------------------------------------------------------
def _state(model, x, v, r):
    return model.state(x, velocities=v, radii=r)


def test_plane_box_cylinder_keep_balls_at_distance_r():
    rng = np.random.default_rng(1)
    n = 2000
    r = rng.uniform(0.002, 0.01, n)
    x0 = rng.uniform(-0.04, 0.04, (n, 3)) + [0, 0, 0.05]
    # keep starting points inside the cylinder so the side test sees them inside
    rad0 = np.linalg.norm(x0[:, :2], axis=1)
    x0[:, :2] *= np.minimum(1.0, 0.05 / np.maximum(rad0, 1e-12))[:, None]
    x1 = x0 + rng.normal(scale=0.05, size=(n, 3))
    v = rng.normal(size=(n, 3))
    params = WATER.replace(restitution=1.0, friction=0.0)
    lo, hi = np.array([-0.08, -0.08, 0.0]), np.array([0.08, 0.08, 0.12])
    model = SPHModel(
        params,
        ground=0.01,
        planes=[((1.0, 1.0, 0.0), -0.09)],
        box=(lo, hi),
        cylinder=Cylinder((0.0, 0.0), 0.06, 0.0, 0.1, closed_top=True),
        device=DEVICE,
    )
    s = _state(model, x1, v, r)
    apply_boundaries(model, s, prev_positions=x0)
    x = s.positions.numpy().astype(np.float64)
    tol = 2e-6
    assert (x[:, 2] >= 0.01 + r - tol).all()  # ground
    assert ((x[:, 0] + x[:, 1]) / math.sqrt(2) >= -0.09 / math.sqrt(2) + r - tol).all()
    assert ((x >= lo + r[:, None] - tol) & (x <= hi - r[:, None] + tol)).all()
    rad = np.linalg.norm(x[:, :2], axis=1)
    assert (rad <= 0.06 - r + tol).all() and (x[:, 2] <= 0.1 - r + tol).all()
    assert np.isfinite(s.velocities.numpy()).all()


def test_box_and_cylinder_limits_never_round_through_the_wall():
    """float32 ``lo + r`` rounds to either side: balls placed on a box wall were up to half an ulp
    through it (5e-10 m at 0.02 m: 1e-6 r_min of a 0.5 mm ball), and on a cylinder's wall up to
    8e-6 r_min. Exactly (float64 of the float32 result): x - r >= lo, x + r <= hi, floor, rim top."""
    rng = np.random.default_rng(4)
    n = 4000
    r = rng.uniform(0.0005, 0.005, n).astype(np.float32).astype(np.float64)
    lo, hi = np.array([0.013, -0.021, 0.0007]), np.array([0.0731, 0.0419, 0.0913])
    params = WATER.replace(particle_radius=0.001, smoothing_length=0.004)
    box = SPHModel(params, box=(lo, hi), device=DEVICE)
    x1 = np.where(rng.random((n, 3)) < 0.5, lo, hi) + rng.normal(scale=1e-3, size=(n, 3))
    s = _state(box, x1, np.zeros((n, 3)), r)
    apply_boundaries(box, s, prev_positions=s.positions)
    x = s.positions.numpy().astype(np.float64)
    lo32, hi32 = lo.astype(np.float32).astype(np.float64), hi.astype(np.float32).astype(np.float64)
    assert ((x - r[:, None] >= lo32) & (x + r[:, None] <= hi32)).all()
    wall = Cylinder((0.011, -0.007), 0.031, 0.0023, 0.05, closed_top=True)
    cyl = SPHModel(params, cylinder=wall, device=DEVICE)
    ang = rng.uniform(0, 2 * np.pi, n)
    x1 = np.column_stack([0.011 + 0.0305 * np.cos(ang), -0.007 + 0.0305 * np.sin(ang),
                          rng.uniform(0.0, 0.052, n)])
    s = _state(cyl, x1, np.zeros((n, 3)), r)
    x0 = x1.copy()
    x0[:, :2] = [0.011, -0.007]
    x0[:, 2] = 0.025
    apply_boundaries(cyl, s, prev_positions=wp.array(x0.astype(np.float32), dtype=wp.vec3, device=DEVICE))
    x = s.positions.numpy().astype(np.float64)
    rho = np.linalg.norm(x[:, :2] - np.array([0.011, -0.007]).astype(np.float32), axis=1)
    assert (rho + r <= np.float32(0.031)).all()
    assert (x[:, 2] - r >= np.float32(0.0023)).all() and (x[:, 2] + r <= np.float32(0.05)).all()


def test_reflection_restitution_and_friction():
    """R = V - 2 (V.N) N for e = 1, mu = 0; e = 0.5 halves the normal part; big mu stops sliding."""
    x0 = np.array([[0.0, 0.0, 0.05]])
    x1 = np.array([[0.0, 0.0, -0.01]])
    v = np.array([[0.3, -0.2, -1.0]])
    for e, mu, expect in [(1.0, 0.0, [0.3, -0.2, 1.0]), (0.5, 0.0, [0.3, -0.2, 0.5]), (0.0, 10.0, [0, 0, 0])]:
        model = SPHModel(WATER.replace(restitution=e, friction=mu), ground=0.0, device=DEVICE)
        s = _state(model, x1, v, 0.005)
        apply_boundaries(model, s, prev_positions=x0)
        np.testing.assert_allclose(s.velocities.numpy()[0], expect, atol=1e-6)
        np.testing.assert_allclose(s.positions.numpy()[0], [0, 0, 0.005], atol=1e-7)
    # an oblique plane: pure reflection about its normal
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    model = SPHModel(WATER.replace(restitution=1.0), planes=[(n, 0.0)], device=DEVICE)
    s = _state(model, [[-0.01, -0.01, -0.01]], [[0.1, -0.5, 0.2]], 0.004)
    apply_boundaries(model, s)
    vv = np.array([0.1, -0.5, 0.2])
    np.testing.assert_allclose(s.velocities.numpy()[0], vv - 2 * vv.dot(n) * n, atol=1e-6)
    assert abs(s.positions.numpy()[0].astype(np.float64).dot(n) - 0.004) < 1e-7


def test_open_cylinder_outside_ball_stays_outside():
    model = SPHModel(WATER, cylinder=Cylinder((0.0, 0.0), 0.05, 0.0, 0.1), device=DEVICE)
    x0 = np.array([[0.07, 0.0, 0.05], [0.03, 0.0, 0.05], [0.0, 0.0, 0.15]])
    x1 = np.array([[0.0, 0.0, 0.05], [0.09, 0.0, 0.05], [0.07, 0.0, 0.14]])  # in, out, above the rim
    s = _state(model, x1, np.zeros((3, 3)), 0.005)
    apply_boundaries(model, s, prev_positions=x0)
    x = s.positions.numpy()
    np.testing.assert_allclose(x[0], [0.055, 0, 0.05], atol=1e-6)
    np.testing.assert_allclose(x[1], [0.045, 0, 0.05], atol=1e-6)
    np.testing.assert_allclose(x[2], x1[2], atol=1e-7)  # no wall above an open rim


# --------------------------------------------------------------------------------------------------
# meshes: validation
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["bunny_with_holes.obj", "mug_nonmanifold.obj"])
def test_open_mesh_rejected_for_inside_outside(name):
    path = _mesh_file(name)
    for side in ("outside", "inside"):
        with pytest.raises(ValueError, match=rf"{name}.*not closed"):
            SPHModel(WATER, mesh=path, mesh_side=side, device=DEVICE)
    model = SPHModel(WATER, mesh=path, mesh_side="two-sided", device=DEVICE)  # an open shell is fine
    assert model.mesh is not None


def test_mesh_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="nope.obj"):
        load_mesh(tmp_path / "nope.obj")
    bad = tmp_path / "empty.obj"
    bad.write_text("# nothing here\n")
    with pytest.raises(ValueError, match="empty.obj"):
        load_mesh(bad)
    with pytest.raises(ValueError, match="mesh_side"):
        SPHModel(WATER, mesh=_mesh_file("bunny.obj"), mesh_side="sideways", device=DEVICE)


def test_bunny_loads_closed_and_outward():
    m = load_mesh(_mesh_file("bunny.obj"), up_axis="y")
    assert m.is_watertight and m.volume > 0
    assert len(m.vertices) == 3301  # normal-split OBJ vertices merged


# --------------------------------------------------------------------------------------------------
# meshes: tunnelling and containment
# --------------------------------------------------------------------------------------------------
def _fast_ball_run(model, steps=6, dt=1e-3):
    s = model.state([[-0.05, 0.0, 0.0]], velocities=[[40.0, 0.0, 0.0]], radii=0.005)
    solver = SPHSolver(model)
    xs = []
    for _ in range(steps):
        solver.step(s, s, dt)
        xs.append(s.positions.numpy()[0].copy())
    return np.array(xs), s


@pytest.mark.parametrize("side", ["outside", "two-sided"])
def test_fast_ball_does_not_tunnel_through_thin_wall(side):
    """40 m/s, dt = 1 ms: 4 cm per step against a 1 mm wall (or a zero-thickness quad)."""
    if side == "outside":
        wall = trimesh.creation.box(extents=(0.001, 0.2, 0.2))
    else:
        wall = trimesh.Trimesh(
            [[0, -0.1, -0.1], [0, 0.1, -0.1], [0, 0.1, 0.1], [0, -0.1, 0.1]],
            [[0, 1, 2], [0, 2, 3]],
            process=False,
        )
    params = WATER.replace(gravity=(0.0, 0.0, 0.0), restitution=1.0)
    model = SPHModel(
        params, mesh=wall, mesh_side=side, domain=((-0.3, -0.3, -0.3), (0.3, 0.3, 0.3)), device=DEVICE
    )
    xs, s = _fast_ball_run(model)
    half = 0.0005 if side == "outside" else 0.0
    assert (xs[:, 0] <= -half - 0.005 + 1e-6).all(), xs[:, 0]
    assert s.velocities.numpy()[0, 0] < 0  # bounced back
    # control: the same move applied without the swept test ends beyond the wall
    s2 = model.state([[0.0 - 0.01, 0, 0]], radii=0.005)
    s2.positions.assign(np.array([[0.03, 0.0, 0.0]], dtype=np.float32))
    apply_boundaries(model, s2)  # no prev_positions: closest point only
    assert s2.positions.numpy()[0, 0] > 0.0


def _check_against_mesh(x, r, mesh, *, allowed="outside", tol=None):
    d, w = mesh_distance_and_winding(x, mesh)
    inside = w > 0.5
    tol = 0.01 * r if tol is None else tol
    if allowed == "outside":
        bad = inside | (d < r - tol)
    else:
        bad = ~inside | (d < r - tol)
    return bad, d, w


def test_balls_stay_inside_closed_mesh_container():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    rng = np.random.default_rng(5)
    n = 300
    r = rng.uniform(0.003, 0.008, n)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    x0 = d * rng.uniform(0.0, 0.08, n)[:, None]
    x1 = x0 + rng.normal(scale=0.08, size=(n, 3))  # many jump far outside
    model = SPHModel(WATER, mesh=sphere, mesh_side="inside", device=DEVICE)
    s = model.state(x1, radii=r)
    apply_boundaries(model, s, prev_positions=x0)
    bad, dist, _ = _check_against_mesh(s.positions.numpy(), r, sphere, allowed="inside")
    assert not bad.any(), f"{bad.sum()} balls outside or in the wall, min clearance {np.min(dist - r)}"


def _pour(model, emitter, steps, dt, total):
    s = model.state(np.zeros((0, 3)), capacity=total)
    solver = SPHSolver(model)
    for _ in range(steps):
        if s.count < total:
            emitter.emit(s, dt, model)
        solver.step(s, s, dt)
    return s


def test_pour_into_cup_mesh():
    """3,500 steps of balls poured into a cup: none outside the cavity, none inside the wall."""
    cup = make_cup()
    params = WATER.replace(friction=0.2)
    model = SPHModel(
        params,
        mesh=cup,
        mesh_side="outside",
        ground=0.0,
        box=((-0.1, -0.1, 0.0), (0.1, 0.1, 0.25)),
        device=DEVICE,
    )
    em = Emitter(
        (0.0, 0.0, 0.1),
        (0.0, 0.0, -1.0),
        spread=5.0,
        rate=300.0,
        speed=0.5,
        radius=0.005,
        nozzle_radius=0.02,
        seed=3,
    )
    s = _pour(model, em, 3500, params.dt, 150)
    assert s.count == 150
    x = s.positions.numpy().astype(np.float64)
    r = s.radii.numpy().astype(np.float64)
    assert np.isfinite(x).all()
    bad, dist, _ = _check_against_mesh(x, r, cup)
    assert not bad.any(), f"{bad.sum()} balls in the cup wall; min clearance {np.min(dist - r)}"
    rad = np.linalg.norm(x[:, :2], axis=1)
    in_cavity = (rad < 0.04) & (x[:, 2] > 0.01) & (x[:, 2] < 0.12)
    assert in_cavity.all(), f"{(~in_cavity).sum()} balls outside the cup's cavity"
    assert x[:, 2].max() < 0.08  # they have fallen in and settled below the rim


def test_pour_onto_bunny():
    """3,500 steps of balls poured onto the (scaled) Stanford bunny: none inside it, none out of the box."""
    mesh0 = load_mesh(_mesh_file("bunny.obj"), up_axis="y", scale=0.1)
    mesh0 = load_mesh(mesh0, translate=(0.0, 0.0, -mesh0.bounds[0][2]))
    params = WATER.replace(friction=0.2)
    lo, hi = np.array([-0.12, -0.12, 0.0]), np.array([0.12, 0.12, 0.3])
    model = SPHModel(params, mesh=mesh0, mesh_side="outside", ground=0.0, box=(lo, hi), device=DEVICE)
    top = mesh0.bounds[1][2]
    em = Emitter(
        (0.0, 0.0, top + 0.04),
        (0.0, 0.0, -1.0),
        spread=10.0,
        rate=500.0,
        speed=0.5,
        radius=(0.004, 0.006),
        nozzle_radius=0.03,
        seed=4,
    )
    s = _pour(model, em, 3500, params.dt, 300)
    assert s.count == 300
    x = s.positions.numpy().astype(np.float64)
    r = s.radii.numpy().astype(np.float64)
    assert np.isfinite(x).all()
    bad, dist, _ = _check_against_mesh(x, r, model.mesh)
    assert not bad.any(), f"{bad.sum()} balls inside the bunny; min clearance {np.min(dist - r)}"
    tol = 1e-6
    assert ((x >= lo + r[:, None] - tol) & (x <= hi - r[:, None] + tol)).all()
    # some balls must actually have touched the bunny (the test is not vacuous)
    assert (dist < r + 0.002).sum() >= 10


def test_ball_in_the_wedge_of_mesh_and_floor_touches_neither():
    """Balls on the floor moving under the bunny's overhangs. The floor (applied after the mesh)
    pushed them back into the mesh (bunny scene, 1:10 radii: 0.26 mm deep); now the mesh push-out
    slides along the floor, and a ball with no room (a slot narrower than it) stops where it was clear."""
    from vdswarp.scenes._shapes import mesh_distance, winding_number

    mesh0 = load_mesh(_mesh_file("bunny.obj"), up_axis="y", scale=0.1)
    mesh0 = load_mesh(mesh0, translate=(0.0, 0.0, -mesh0.bounds[0][2]))
    rng = np.random.default_rng(2)
    n = 1500
    r = rng.uniform(0.0005, 0.003, n)
    lo, hi = mesh0.bounds
    x0 = np.column_stack([rng.uniform(lo[0], hi[0], n), rng.uniform(lo[1], hi[1], n), r])
    d = mesh_distance(x0, mesh0.vertices, mesh0.faces, 0.01)
    w = winding_number(x0, mesh0.vertices, mesh0.faces)
    keep = (w < 0.5) & (d > r) & (d < r + 0.002)  # clear of the bunny, within 2 mm of it
    x0, r = x0[keep], r[keep]
    assert len(r) > 100
    step = mesh0.centroid[:2] - x0[:, :2]
    x1 = x0.copy()
    x1[:, :2] += 0.003 * step / np.linalg.norm(step, axis=1)[:, None]  # 3 mm towards the bunny
    x1[:, 2] -= 0.0005  # and into the floor
    model = SPHModel(WATER, box=((-0.13, -0.13, 0.0), (0.13, 0.13, 0.3)), mesh=mesh0, device=DEVICE)
    s = model.state(x1, radii=r)
    apply_boundaries(model, s, prev_positions=x0)
    xs = s.positions.numpy().astype(np.float64)
    bad, dist, _ = _check_against_mesh(xs, r, mesh0, tol=1e-6)
    assert not bad.any(), f"{bad.sum()} of {len(r)} balls in the bunny, min clearance {np.min(dist - r)}"
    assert (xs[:, 2] >= r - 1e-6).all()
