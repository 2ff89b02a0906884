"""Granular step: overlap resolution and contact impulses checked by brute force (not the diagram)."""

from __future__ import annotations

import numpy as np
import pytest

from vdswarp.granular import (
    GranularParams,
    GranularSolver,
    _separate,
    candidate_pairs,
    granular_sph_params,
    resolve_overlaps,
    update_diagram,
)
from vdswarp.sph import SPHModel, random_block


def brute_pairs(x, r, tol=0.0):
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    ov = r[:, None] + r[None] - d
    i, j = np.nonzero(np.triu(ov > tol, 1))
    return np.column_stack([i, j]), ov


def max_ov(x, r):
    _, ov = brute_pairs(x, r)
    np.fill_diagonal(ov, -np.inf)
    return max(0.0, float(ov.max()))


def test_head_on_pair_touches_and_reflects():
    p = np.array([[0.0, 0, 0], [0.03, 0, 0]])
    v = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    x1 = p + 0.01 * v  # 2 cm apart centre to centre, radii 1.5 cm: overlap 1 cm
    r = np.array([0.015, 0.015])
    m = np.array([1.0, 3.0])
    gp = GranularParams(restitution=0.5, friction=0.0)
    x, vn, info = resolve_overlaps(p, x1, v, r, m, np.array([[0, 1]]), params=gp)
    d = np.linalg.norm(x[0] - x[1])
    assert d >= 0.03 - 1e-6 * 0.015 and d < 0.03 * (1 + 1e-3)
    # relative normal velocity reversed and scaled by e; momentum conserved
    assert np.isclose((vn[0] - vn[1])[0], -0.5 * 2.0, rtol=1e-9)
    np.testing.assert_allclose(m @ vn, m @ v, atol=1e-12)
    assert info["contacts"] == 1


def test_friction_never_reverses_sliding_and_never_adds_energy():
    rng = np.random.default_rng(1)
    for _ in range(20):
        p = np.array([[0.0, 0, 0], [0.02 + 1e-4, 0, 0]])
        v = rng.normal(size=(2, 3))
        v[0, 0], v[1, 0] = abs(v[0, 0]) + 0.5, -abs(v[1, 0]) - 0.5
        x1 = p + 0.004 * v
        r = np.array([0.01, 0.01])
        m = rng.uniform(0.5, 2.0, 2)
        x, vn, _ = resolve_overlaps(p, x1, v, r, m, np.array([[0, 1]]), params=GranularParams(friction=0.5))
        ke0 = 0.5 * (m * (v**2).sum(1)).sum()
        ke1 = 0.5 * (m * (vn**2).sum(1)).sum()
        assert ke1 <= ke0 * (1 + 1e-12)
        t0 = (v[0] - v[1])[1:]
        t1 = (vn[0] - vn[1])[1:]
        assert np.dot(t0, t1) >= -1e-12  # tangential slip not reversed


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_cluster_resolved_exactly(seed):
    rng = np.random.default_rng(seed)
    p, r = random_block((0, 0, 0), (0.05, 0.05, 0.05), 300, radius=(0.001, 0.004), seed=seed)
    x1 = p + rng.normal(scale=0.0015, size=p.shape)
    m = r**3
    pairs, _ = brute_pairs(x1, r, -0.01)  # every pair within 1 cm: a superset of any contact
    x, v, info = resolve_overlaps(p, x1, np.zeros_like(p), r, m, pairs)
    assert info["converged"]
    x32 = x.astype(np.float32).astype(np.float64)
    assert max_ov(x32, r) <= 1e-6 * r.min()
    assert max_ov(x1, r) > 1e-4  # the input really overlapped


def _box_solver(contacts, n=150, seed=0):
    x, r = random_block((0.0, 0.0, 0.02), (0.04, 0.04, 0.06), n, radius=(0.0015, 0.003), seed=seed)
    params = granular_sph_params(0.00225)
    model = SPHModel(params, box=((0.0, 0.0, 0.0), (0.04, 0.04, 0.08)), device="cpu")
    state = model.state(x, radii=r)
    return model, state, GranularSolver(model, GranularParams(contacts=contacts))


def _energy(state, g=9.81):
    x = state.positions.numpy().astype(np.float64)
    v = state.velocities.numpy().astype(np.float64)
    m = state.masses.numpy().astype(np.float64)
    return float(0.5 * (m * (v**2).sum(1)).sum() + (m * g * x[:, 2]).sum())


@pytest.mark.parametrize("contacts", ["diagram", "grid"])
def test_steps_keep_invariants_and_lose_energy(contacts):
    model, state, solver = _box_solver(contacts, n=150)
    r = state.radii.numpy().astype(np.float64)
    e0 = _energy(state)
    scale = float(state.masses.numpy().sum()) * 9.81 * float(r.max())
    for _ in range(24):
        st = solver.step(state, 1.0 / 120.0)
        x = state.positions.numpy().astype(np.float64)
        assert np.isfinite(x).all()
        assert max_ov(x, r) <= 1e-6 * r.min()
        lo, hi = model.box
        assert ((x >= lo + r[:, None] - 1e-6) & (x <= hi - r[:, None] + 1e-6)).all()
        assert st["missed_pairs"] == 0 or contacts == "grid"
    assert st["contacts"] > 0  # the balls landed
    assert _energy(state) <= e0 + 0.01 * scale
    assert set(solver.timers.seconds) >= {"sph", "diagram", "resolve", "walls", "to_host", "to_device"}


def test_diagram_candidates_contain_all_overlaps():
    rng = np.random.default_rng(3)
    p, r = random_block((0, 0, 0), (0.04, 0.04, 0.04), 200, radius=(0.001, 0.004), seed=3)
    x1 = p + rng.normal(scale=0.0005, size=p.shape)
    d, mode = update_diagram(None, x1, r)
    assert mode == "build"
    cand = {tuple(q) for q in candidate_pairs(d)}
    over, _ = brute_pairs(x1, r)
    assert len(over) > 0
    assert {tuple(q) for q in over} <= cand


def test_update_falls_back_to_build():
    class NoUpdate:
        num_balls = 3
        radii = np.ones(3)

        def update(self, c):
            raise NotImplementedError

    d, mode = update_diagram(NoUpdate(), np.eye(3) * 5, np.ones(3))
    assert mode == "build" and d.num_balls == 3


def test_certificate_matches_brute_force():
    model, state, solver = _box_solver("grid", n=120)
    x = state.positions.numpy().astype(np.float64)
    r = state.radii.numpy().astype(np.float64)
    got = {tuple(q) for q in solver.certify(state, -0.002)}
    want = {tuple(q) for q in brute_pairs(x.astype(np.float32).astype(np.float64), r, -0.002)[0]}
    assert got == want and len(want) > 0


@pytest.mark.parametrize(
    "kw",
    [{"restitution": 1.5}, {"friction": -1}, {"sph_substeps": 0}, {"contacts": "kdtree"}, {"tolerance": 0},
     {"shock_sweeps": -1}],
)
def test_bad_params_raise(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        GranularParams(**kw)


def _scene(name, balls):
    import argparse
    import importlib

    from vdswarp.scenes._common import add_common_arguments

    mod = importlib.import_module(f"vdswarp.scenes.{name}")
    p = argparse.ArgumentParser()
    mod.add_arguments(p)
    add_common_arguments(p)
    sc = mod.build(p.parse_args(["--balls", str(balls)]))
    return sc, GranularSolver(sc.model, sc.granular)


def _frames(sc, solver, k):
    for _ in range(k * sc.steps_per_frame):
        solver.step(sc.state, sc.dt)


def test_settled_pile_gains_no_energy_and_rests():
    """A settled 1:10 cube pile: kinetic + gravitational energy never grows over 30 more frames.

    Before the resting-contact threshold and the walls in the velocity solve, the pile's centre of
    mass kept rising (the separation lifted balls that kept the speed gravity and SPH gave them)."""
    from vdswarp.scenes._common import energy

    sc, solver = _scene("cube", 150)
    g = sc.model.params.gravity
    mass = float(sc.state.masses.numpy().sum())
    _frames(sc, solver, 40)
    e0 = energy(sc.state, g) / mass
    es = []
    for _ in range(30):
        _frames(sc, solver, 1)
        es.append(energy(sc.state, g) / mass)
    assert es[-1] <= e0  # J/kg
    assert max(es) <= e0 + 1e-4  # at most a 10 um rise of the centre of mass on the way
    speed = np.linalg.norm(sc.state.velocities.numpy(), axis=1)
    assert np.median(speed) < 1e-3 and np.quantile(speed, 0.9) < 0.05


def test_balls_resting_on_the_floor_keep_no_bounce_velocity():
    """Plane scene: a ball at rest on the ground exported +9.4 mm/s up every frame (the restitution
    bounce of the speed one step of gravity gave it); below the resting threshold e = 0."""
    sc, solver = _scene("plane", 60)
    _frames(sc, solver, 30)
    x = sc.state.positions.numpy()
    v = sc.state.velocities.numpy()
    r = sc.state.radii.numpy()
    floor = x[:, 2] <= r + 1e-6
    assert floor.sum() > 30
    assert np.abs(v[floor]).max() < 1e-3


def _reference_separate(x, r, im, pairs, tol, gap, omega, max_iter, shock_sweeps, up):
    """Projected Gauss-Seidel as documented in ``separate_gauss_seidel`` (no walls, none pinned),
    every pair tested every sweep: the oracle for the kernel, which tests only pairs whose balls
    moved since their last test."""
    x = x.copy()
    r32 = lambda v: v.astype(np.float32).astype(np.float64)  # noqa: E731
    touched = np.zeros(len(pairs), dtype=bool)
    it = 0
    while it < max_iter:
        nact = 0
        for k, (i, j) in enumerate(pairs):
            rs = r[i] + r[j]
            if rs - np.linalg.norm(r32(x[i]) - r32(x[j])) > tol:
                nact += 1
                touched[k] = True
                q = x[i] - x[j]
                d = np.linalg.norm(q)
                nrm = q / d if d > 0 else np.array([0.0, 0.0, 1.0])
                depth = max(rs - d, 0.0) + gap
                wi, wj = im[i], im[j]
                if it < shock_sweeps:
                    hi, hj = x[i] @ up, x[j] @ up
                    if hi < hj and wj > 0:
                        wi = 0.0
                    elif hj < hi and wi > 0:
                        wj = 0.0
                s = omega * depth / (wi + wj)
                x[i] = x[i] + nrm * (s * wi)
                x[j] = x[j] - nrm * (s * wj)
        if nact == 0:
            return x, touched, it, True
        it += 1
    return x, touched, it, False


@pytest.mark.parametrize("seed", [0, 1])
def test_separation_skipping_unmoved_pairs_equals_full_sweeps(seed):
    rng = np.random.default_rng(seed)
    n = 80
    x = rng.uniform(0.0, 1.0, (n, 3)) * [0.25, 0.25, 0.5]
    r = rng.uniform(0.02, 0.04, n)
    im = 1.0 / rng.uniform(0.5, 2.0, n)
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    i, j = np.nonzero(np.triu(d < 2.5 * (r[:, None] + r[None]), 1))
    pairs = np.column_stack([i, j])
    up = np.array([0.0, 0.0, 1.0])
    tol, gap = 1e-9, 1e-7
    got = _separate(x, r, im, pairs, tol, gap, 300, omega=1.0, up=up, shock_sweeps=5)
    want = _reference_separate(x, r, im, pairs, 0.5 * tol, gap, 1.0, 300, 5, up)  # _separate's margin
    assert want[3] and got[3] and got[2] == want[2] > 3  # converged, same number of sweeps
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-12)


def test_energy_cap_takes_the_gain_from_the_moved_balls_first():
    from vdswarp.granular import cap_energy

    g = np.array([0.0, 0.0, -9.81])
    m = np.array([1.0, 2.0, 0.5])
    p = np.array([[0.0, 0, 1.0], [1.0, 0, 1.0], [2.0, 0, 1.0]])
    v0 = np.array([[0.0, 0, -1.0], [0.5, 0, 0.0], [0.0, 0, 0.0]])
    x1 = p + [[0, 0, -0.01], [0.005, 0, 0], [0, 0, 0]]  # after the SPH substeps
    x = x1.copy()
    x[0, 2] += 0.02  # the contact phase lifts ball 0 above its start
    v = np.array([[0.0, 0, 0.9], [0.5, 0, 0.0], [0.0, 0, 0.0]])

    def energy(x, v):
        return float((m * (0.5 * (v**2).sum(1) - x @ g)).sum())

    assert energy(x, v) > energy(p, v0)
    v2, removed = cap_energy(p, v0, x, v, x1, m, g)
    assert energy(x, v2) == pytest.approx(energy(p, v0), abs=1e-12)
    assert removed == pytest.approx(energy(x, v) - energy(p, v0))
    np.testing.assert_array_equal(v2[1:], v[1:])  # balls the contact phase did not move keep theirs
    assert np.allclose(np.cross(v2[0], v[0]), 0) and v2[0] @ v[0] > 0  # same direction, slower
    # a gain larger than the moved balls' kinetic energy: they stop, the others pay the rest
    # (one factor), down to zero; what no kinetic energy pays stays
    x[0, 2] += 0.05
    vf = v.copy()
    vf[1, 0] = 3.0  # enough kinetic energy in ball 1 for the rest
    gain = energy(x, vf) - energy(p, v0)
    v3, removed = cap_energy(p, v0, x, vf, x1, m, g)
    assert (v3[0] == 0).all() and removed == pytest.approx(gain)
    assert energy(x, v3) == pytest.approx(energy(p, v0), abs=1e-12)
    assert 0 < v3[1, 0] < vf[1, 0] and (v3[2] == 0).all()
    x[0, 2] += 1.0
    v3, removed = cap_energy(p, v0, x, v, x1, m, g)
    assert (v3 == 0).all() and removed == pytest.approx(0.5 * m[0] * 0.81 + 0.5 * m[1] * 0.25)
    # no gain: nothing changes
    v4, removed = cap_energy(p, v0, x1, v0 * 0.5, x1, m, g)
    assert removed == 0.0 and (v4 == v0 * 0.5).all()


def test_fast_balls_do_not_pass_through_each_other():
    """Two balls 10 m/s head-on, 40 mm per step against 4 mm diameters, in zero gravity: they swapped
    sides with no contact (only pairs overlapping at the end of the motion were contacts)."""
    box = ((-0.02, -0.02, 0.0), (0.02, 0.02, 0.04))
    model = SPHModel(granular_sph_params(0.002, gravity=(0, 0, 0)), box=box, device="cpu")
    state = model.state([[-0.01, 0, 0.01], [0.01, 0, 0.01]], radii=0.002, velocities=[[10.0, 0, 0], [-10.0, 0, 0]])
    solver = GranularSolver(model, GranularParams(restitution=1.0, friction=0.0))
    stats = solver.step(state, 0.004)
    x = state.positions.numpy().astype(np.float64)
    v = state.velocities.numpy()
    assert stats["contacts"] >= 1
    assert x[0, 0] < x[1, 0] - 0.004 * (1 - 1e-6)  # still in order, not overlapping
    assert v[0, 0] < 0 < v[1, 0]  # bounced


def test_a_lattice_as_wide_as_its_box_is_not_frozen():
    """A touching lattice that fits the box exactly has no room for the separation's gap per
    contact: every step reverted nearly every ball to its start (frozen). Brute force: no overlap
    beyond 1e-6 r_min, no revert, the pile moves."""
    rad = 0.005
    g = np.stack(np.meshgrid(np.arange(6), np.arange(6), np.arange(3), indexing="ij"), -1).reshape(-1, 3)
    x0 = g * 2 * rad + np.array([rad - 0.03, rad - 0.03, rad])
    model = SPHModel(granular_sph_params(rad), box=((-0.03, -0.03, 0.0), (0.03, 0.03, 0.1)), device="cpu")
    state = model.state(x0, radii=rad)
    solver = GranularSolver(model, GranularParams())
    for _ in range(2):
        stats = solver.step(state, 0.004)
        assert stats["reverted"] == 0
        x = state.positions.numpy().astype(np.float64)
        d = np.linalg.norm(x[:, None] - x[None], axis=2) + np.eye(len(x))
        assert (2 * rad - d).max() <= 1e-6 * rad
    assert np.abs(x - x0).max() > 1e-5


def _spray(seed=3, speed=2.0):
    """175 balls of radii 0.5-5 mm (1:10) in a closed 4 cm box, random velocities (sigma = speed)."""
    x, r = random_block((0, 0, 0), (0.04, 0.04, 0.04), 200, radius=(0.0005, 0.005), seed=seed)
    v = np.random.default_rng(seed).normal(scale=speed, size=x.shape)
    model = SPHModel(granular_sph_params(0.00275), box=((0, 0, 0), (0.04, 0.04, 0.04)), device="cpu")
    return model, model.state(x, radii=r, velocities=v)


@pytest.mark.parametrize("max_outer", [24, 1])
def test_fast_polydisperse_spray_ends_every_step_without_overlap(max_outer):
    """A 1:10 spray at 2 m/s (several radii per step): the diagram of the end positions misses
    contacts made on the way, the rounds did not converge, and the balls put back at their start
    were checked against known pairs only: 141 of 175 balls reverted and pairs overlapping by 7.7
    r_min. Now the resolution runs again with the swept pairs of the overlapping balls (no revert
    left with the default rounds), and with one round only (forcing reverts) every return is certified again.
    Brute force over all pairs after every step: overlap <= 1e-6 r_min."""
    model, state = _spray()
    solver = GranularSolver(model, GranularParams(max_outer=max_outer))
    r = state.radii.numpy().astype(np.float64)
    for _ in range(2):
        stats = solver.step(state, 1 / 120)
        x = state.positions.numpy().astype(np.float64)
        assert max_ov(x, r) <= 1e-6 * r.min()
        if max_outer == 24:
            assert stats["reverted"] == 0
