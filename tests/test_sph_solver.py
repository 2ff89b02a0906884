"""SPHModel / SPHState / SPHSolver: conservation, a settling column, API round trips, CPU/CUDA parity."""

import numpy as np
import pytest
import warp as wp

import vdswarp._warp as vw
from vdswarp.sph import (
    FLUIDS_V2,
    PRESETS,
    WATER,
    Emitter,
    SPHModel,
    SPHParams,
    SPHSolver,
    lattice_block,
    random_block,
    sample_radii,
)

DEVICE = "cpu"


def _momentum(s):
    m = s.masses.numpy().astype(np.float64)
    v = s.velocities.numpy().astype(np.float64)
    return (m[:, None] * v).sum(0), (m * np.linalg.norm(v, axis=1)).sum()


def test_momentum_conserved_without_walls_and_gravity():
    """Polydisperse blob with random velocities and a bulk drift: |P - P0| <= 1e-5 |P0|."""
    rng = np.random.default_rng(11)
    x, r = random_block((0, 0, 0), (0.1, 0.1, 0.1), 500, radius=(0.003, 0.006), seed=2)
    assert len(x) == 500
    v = rng.normal(scale=0.3, size=(len(x), 3)) + [0.5, -0.2, 0.1]
    params = WATER.replace(gravity=(0.0, 0.0, 0.0), accel_limit=0.0, speed_limit=0.0)
    model = SPHModel(params, domain=((-0.1, -0.1, -0.1), (0.2, 0.2, 0.2)), device=DEVICE)
    s = model.state(x * 0.7, velocities=v, radii=r)  # compressed: strong pressure forces
    solver = SPHSolver(model)
    p0, scale = _momentum(s)
    v0 = s.velocities.numpy().copy()
    for _ in range(200):
        solver.step(s, s, params.dt)
    p1, _ = _momentum(s)
    assert np.abs(s.velocities.numpy() - v0).max() > 0.1  # forces really acted
    assert np.linalg.norm(p1 - p0) <= 1e-5 * np.linalg.norm(p0), (p0, p1)
    assert np.linalg.norm(p1 - p0) <= 1e-5 * scale


def test_ping_pong_states_match_in_place():
    x, r = lattice_block((0, 0, 0), (0.04, 0.04, 0.06), radius=0.005, jitter=0.0005, seed=1)
    model = SPHModel(WATER, box=((0, 0, 0), (0.05, 0.05, 0.1)), device=DEVICE)
    solver = SPHSolver(model)
    a = model.state(x, radii=r)
    b0 = model.state(x, radii=r)
    b1 = model.state(np.zeros((len(x), 3)), radii=r)
    for _ in range(20):
        solver.step(a, a, WATER.dt)
        solver.step(b0, b1, WATER.dt)
        b0, b1 = b1, b0
    np.testing.assert_array_equal(a.positions.numpy(), b0.positions.numpy())
    np.testing.assert_array_equal(a.velocities.numpy(), b0.velocities.numpy())


def test_hydrostatic_column_settles():
    """A water column in a box settles: no ball leaves the box, interior density within 3% of rho0."""
    params = WATER
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([0.06, 0.06, 0.3])
    x, r = lattice_block(lo, (0.06, 0.06, 0.1), radius=params.particle_radius)
    model = SPHModel(params, box=(lo, hi), device=DEVICE)
    s = model.state(x, radii=r)
    solver = SPHSolver(model)
    for _ in range(2500):
        solver.step(s, s, params.dt)
    xs = s.positions.numpy().astype(np.float64)
    vs = s.velocities.numpy()
    assert np.isfinite(xs).all()
    assert ((xs >= lo + r[:, None] - 1e-6) & (xs <= hi - r[:, None] + 1e-6)).all()
    solver.compute_density(s)
    rho = s.density.numpy()
    h = params.smoothing_length
    top = xs[:, 2].max()
    interior = (xs[:, :2] > h).all(1) & (xs[:, :2] < 0.06 - h).all(1) & (xs[:, 2] > h) & (xs[:, 2] < top - h)
    assert interior.sum() >= 20
    med = np.median(rho[interior])
    assert abs(med / params.rest_density - 1.0) < 0.03, med
    assert np.abs(rho[interior] / params.rest_density - 1.0).max() < 0.06
    # it has settled: speeds small compared with the free-fall speed of the column height
    assert np.sqrt((vs**2).sum(1)).mean() < 0.05 * np.sqrt(2 * 9.81 * 0.1)
    assert 0.08 < top < 0.105  # neither collapsed nor exploded


def test_state_read_write_round_trip_and_walls_alone():
    """The granular coupling pattern: read positions, move them on the host, write back, re-apply walls."""
    x, r = lattice_block((0.01, 0.01, 0.01), (0.05, 0.05, 0.05), radius=0.005)
    model = SPHModel(WATER, box=((0, 0, 0), (0.06, 0.06, 0.06)), device=DEVICE)
    s = model.state(x, radii=r)
    solver = SPHSolver(model)
    solver.step(s, s, WATER.dt)
    before = s.positions.numpy().copy()
    moved = before + np.array(
        [0.0, 0.0, -0.05], dtype=np.float32
    )  # pushes the bottom layers through the floor
    s.positions.assign(moved)
    np.testing.assert_array_equal(s.positions.numpy(), moved)
    solver.apply_boundaries(s, prev_positions=before)
    after = s.positions.numpy()
    assert (after[:, 2] >= r - 1e-6).all()
    untouched = moved[:, 2] >= r
    np.testing.assert_array_equal(after[untouched], moved[untouched])


def test_masses_default_to_volume_and_lattice_starts_at_rest_density():
    model = SPHModel(WATER, device=DEVICE)
    m = model.default_masses([0.005, 0.01])
    assert m[1] / m[0] == pytest.approx(8.0)
    x, r = lattice_block((0, 0, 0), (0.12, 0.12, 0.12), radius=0.005)
    s = model.state(x, radii=r)
    SPHSolver(model).compute_density(s)
    xs = s.positions.numpy()
    deep = ((xs > 0.03) & (xs < 0.09)).all(1)
    np.testing.assert_allclose(s.density.numpy()[deep], WATER.rest_density, rtol=1e-4)


def test_blocks_and_emitter():
    x, r = random_block((0, 0, 0), (0.05, 0.05, 0.05), 300, radius=(0.002, 0.005), seed=9)
    assert len(x) > 100
    d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    assert (d >= (r[:, None] + r[None, :]) - 1e-12).all()  # no overlaps
    assert ((x - r[:, None] >= 0) & (x + r[:, None] <= 0.05)).all()
    xl, rl = lattice_block((0, 0, 0), (0.1, 0.02, 0.05), radius=0.005)
    assert len(xl) == 10 * 2 * 5 and (xl.max(0) + 0.005 <= [0.1, 0.02, 0.05]).all()
    rng = np.random.default_rng(0)
    assert (sample_radii((0.001, 0.002), 50, rng) >= 0.001).all()
    with pytest.raises(ValueError, match="radius range"):
        sample_radii((0.002, 0.001), 5, rng)
    model = SPHModel(WATER, ground=0.0, device=DEVICE)
    em = Emitter((0, 0, 0.1), (0, 0, -1), spread=20.0, rate=1000.0, speed=2.0, radius=0.004, seed=1)
    s = model.state(np.zeros((0, 3)), capacity=25)
    for _ in range(150):
        em.emit(s, 1e-3, model)
    assert s.count == 25  # capped at capacity
    v = s.velocities.numpy()
    cosang = -v[:, 2] / np.linalg.norm(v, axis=1)
    assert (cosang >= np.cos(np.radians(20.0)) - 1e-6).all()
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 2.0, rtol=1e-5)


def test_validation_messages_name_the_bad_value():
    with pytest.raises(ValueError, match="smoothing_length"):
        SPHParams(smoothing_length=-1.0)
    with pytest.raises(ValueError, match="eos"):
        WATER.replace(eos="ideal")
    with pytest.raises(ValueError, match="restitution"):
        WATER.replace(restitution=1.5)
    model = SPHModel(WATER, device=DEVICE)
    with pytest.raises(ValueError, match=r"radii\[1\]"):
        model.state(np.zeros((2, 3)), radii=[0.01, -0.01])
    with pytest.raises(ValueError, match=r"positions\[0\]"):
        model.state([[np.nan, 0, 0]])
    with pytest.raises(ValueError, match="box hi"):
        SPHModel(WATER, box=((0, 0, 0), (1, -1, 1)), device=DEVICE)
    with pytest.raises(ValueError, match="device"):
        SPHModel(WATER, device="tpu:7")


def test_fluids_v2_preset_mirrors_code_5_3():
    p = FLUIDS_V2
    assert p.smoothing_length == 0.01 and p.rest_density == 600.0 and p.viscosity == 1e-4
    assert p.lattice_spacing == 0.0059 and p.eos == "linear" and p.accel_limit == 200.0
    assert p.particle_mass == pytest.approx(2.0543e-4)
    assert PRESETS["fluids_v2"] is FLUIDS_V2
    # a Fluids block falls, stays finite and inside its box
    lo, hi = np.zeros(3), np.array([0.1, 0.1, 0.1])
    x, r = lattice_block(lo, (0.05, 0.05, 0.05), radius=p.particle_radius, spacing=p.lattice_spacing)
    model = SPHModel(p, box=(lo, hi), device=DEVICE)
    s = model.state(x, radii=r)
    solver = SPHSolver(model)
    for _ in range(100):
        solver.step(s, s, p.dt)
    xs = s.positions.numpy()
    assert np.isfinite(xs).all() and ((xs >= lo) & (xs <= hi)).all()
    # Fluids' limiter: no SPH acceleration above 200 m/s^2, so |dv| <= (200 + g) dt per step
    v0 = s.velocities.numpy()
    solver.step(s, s, p.dt)
    # walls may also change v; check only balls away from them
    xi = s.positions.numpy()
    free = ((xi > 0.01) & (xi < 0.09)).all(1)
    dv = np.linalg.norm(s.velocities.numpy() - v0, axis=1)[free]
    assert (dv <= (200.0 + 9.8) * p.dt * (1 + 1e-4)).all()


def _cuda_available():
    vw.init()
    return wp.is_cuda_available()


@pytest.mark.skipif(not _cuda_available(), reason="no CUDA device")
def test_cpu_cuda_parity():
    x, r = lattice_block((0, 0, 0), (0.04, 0.04, 0.08), radius=0.005, jitter=0.001, seed=3)
    out = {}
    for dev in ("cpu", "cuda:0"):
        model = SPHModel(WATER, box=((0, 0, 0), (0.1, 0.05, 0.1)), device=dev)
        s = model.state(x, radii=r)
        solver = SPHSolver(model)
        for _ in range(30):
            solver.step(s, s, WATER.dt)
        out[dev] = s.positions.numpy()
    np.testing.assert_allclose(out["cpu"], out["cuda:0"], atol=2e-5)
