"""SPH smoothing kernels and kernels of kernels/sph.py against analytic and brute-force oracles (CPU)."""

import math

import numpy as np
import pytest
import warp as wp

import vdswarp._warp as vw

vw.init()
from vdswarp.kernels import sph  # noqa: E402

DEVICE = "cpu"


@wp.kernel
def _eval_kernels_on_grid(h: float, n: int, out: wp.array2d(dtype=float)):
    i, j, k = wp.tid()
    c = 2.0 * h / float(n)
    x = wp.vec3(-h + (float(i) + 0.5) * c, -h + (float(j) + 0.5) * c, -h + (float(k) + 0.5) * c)
    r2 = wp.dot(x, x)
    r = wp.sqrt(r2)
    idx = (i * n + j) * n + k
    out[0, idx] = sph.poly6(r2, h)
    out[1, idx] = sph.spiky(r, h)
    out[2, idx] = sph.viscosity_kernel(r, h)


@pytest.mark.parametrize("h", [0.01, 1.7])
def test_kernels_integrate_to_one(h):
    """Midpoint rule over the cube [-h, h]^3 (even n keeps r = 0 off the grid): integral = 1 within 1%."""
    n = 120
    out = wp.zeros((3, n**3), dtype=float, device=DEVICE)
    wp.launch(_eval_kernels_on_grid, dim=(n, n, n), inputs=[h, n], outputs=[out], device=DEVICE)
    cell = (2.0 * h / n) ** 3
    integrals = out.numpy().astype(np.float64).sum(axis=1) * cell
    for name, val in zip(("poly6", "spiky", "viscosity"), integrals, strict=True):
        assert abs(val - 1.0) < 0.01, f"{name} kernel integrates to {val}"


@wp.kernel
def _radial(h: float, r: wp.array(dtype=float), out: wp.array2d(dtype=float)):
    i = wp.tid()
    x = wp.vec3(r[i], 0.0, 0.0)
    out[0, i] = sph.spiky(r[i], h)
    out[1, i] = sph.spiky_grad(x, h)[0]
    out[2, i] = sph.viscosity_kernel(r[i], h)
    out[3, i] = sph.viscosity_laplacian(r[i], h)
    out[4, i] = sph.poly6(r[i] * r[i], h)


def _radial_values(h, r):
    ra = wp.array(r.astype(np.float32), dtype=float, device=DEVICE)
    out = wp.zeros((5, len(r)), dtype=float, device=DEVICE)
    wp.launch(_radial, dim=len(r), inputs=[h, ra], outputs=[out], device=DEVICE)
    return out.numpy().astype(np.float64)


def test_kernel_formulas_match_muller_2003():
    h = 0.02
    r = np.linspace(0.0, 1.2 * h, 57)[1:]
    vals = _radial_values(h, r)
    inside = r < h
    poly6 = np.where(inside, 315 / (64 * math.pi * h**9) * (h * h - r * r) ** 3, 0.0)
    spiky = np.where(inside, 15 / (math.pi * h**6) * (h - r) ** 3, 0.0)
    q = r / h
    visc = np.where(inside, 15 / (2 * math.pi * h**3) * (-0.5 * q**3 + q**2 + 0.5 / q - 1), 0.0)
    np.testing.assert_allclose(vals[4], poly6, rtol=1e-4, atol=1e-6 * poly6.max())
    np.testing.assert_allclose(vals[0], spiky, rtol=1e-4, atol=1e-6 * spiky.max())
    np.testing.assert_allclose(vals[2], visc, rtol=1e-4, atol=1e-6 * visc.max())


def _spiky_np(r, h):
    return np.where(r < h, 15 / (math.pi * h**6) * (h - r) ** 3, 0.0)


def _visc_np(r, h):
    q = r / h
    return np.where(r < h, 15 / (2 * math.pi * h**3) * (-0.5 * q**3 + q**2 + 0.5 / q - 1), 0.0)


def test_gradient_and_laplacian_match_finite_differences():
    """Warp's analytic derivatives against float64 central differences of the kernels' formulas."""
    h = 1.0
    r = np.linspace(0.1, 0.9, 17)
    v = _radial_values(h, r)
    eps = 1e-4
    dw = (_spiky_np(r + eps, h) - _spiky_np(r - eps, h)) / (2 * eps)
    np.testing.assert_allclose(v[1], dw, rtol=1e-4)
    wm, w0, wp_ = _visc_np(r - eps, h), _visc_np(r, h), _visc_np(r + eps, h)
    lap = (wp_ - 2 * w0 + wm) / eps**2 + 2.0 / r * (wp_ - wm) / (2 * eps)  # radial Laplacian
    np.testing.assert_allclose(v[3], lap, rtol=1e-4)


@wp.kernel
def _antisym(d: wp.array(dtype=wp.vec3), dv: wp.array(dtype=wp.vec3), h: float, g: wp.array2d(dtype=wp.vec3)):
    i = wp.tid()
    g[0, i] = sph.spiky_grad(d[i], h)
    g[1, i] = sph.spiky_grad(-d[i], h)
    g[2, i] = sph.pair_force(d[i], dv[i], 1.3e-4, 0.7e-4, 990.0, 1013.0, 250.0, -40.0, h, 0.3)
    g[3, i] = sph.pair_force(-d[i], -dv[i], 0.7e-4, 1.3e-4, 1013.0, 990.0, -40.0, 250.0, h, 0.3)


def test_gradient_and_pair_force_antisymmetric():
    rng = np.random.default_rng(3)
    d = rng.uniform(-0.02, 0.02, (500, 3)).astype(np.float32)
    dv = rng.normal(size=(500, 3)).astype(np.float32)
    g = wp.zeros((4, 500), dtype=wp.vec3, device=DEVICE)
    wp.launch(
        _antisym,
        dim=500,
        inputs=[wp.array(d, dtype=wp.vec3, device=DEVICE), wp.array(dv, dtype=wp.vec3, device=DEVICE), 0.025],
        outputs=[g],
        device=DEVICE,
    )
    g = g.numpy()
    assert np.count_nonzero(np.abs(g[0]).sum(axis=1)) > 200  # most pairs are inside the support
    np.testing.assert_array_equal(g[0], -g[1])  # bit-exact
    np.testing.assert_array_equal(g[2], -g[3])
    # the gradient points from j to i for a repulsive kernel: -grad W is along +xij
    assert (np.einsum("ij,ij->i", g[0], d) <= 0).all()


def _brute_density(x, r, m, kappa):
    d = x[:, None, :] - x[None, :, :]
    r2 = (d * d).sum(-1)
    h = kappa * 0.5 * (r[:, None] + r[None, :])
    w = np.where(r2 < h * h, 315 / (64 * np.pi * h**9) * np.clip(h * h - r2, 0, None) ** 3, 0.0)
    return (w * m[None, :]).sum(1)


def _brute_accel(x, v, r, m, rho, p, kappa, mu):
    d = x[:, None, :] - x[None, :, :]
    dist = np.sqrt((d * d).sum(-1))
    h = kappa * 0.5 * (r[:, None] + r[None, :])
    inside = (dist < h) & (dist > 0)
    safe = np.where(inside, dist, 1.0)
    grad = np.where(
        inside[..., None], -45 / (np.pi * h[..., None] ** 6) * ((h - safe) ** 2 / safe)[..., None] * d, 0
    )
    mm = m[:, None] * m[None, :]
    rr = rho[:, None] * rho[None, :]
    fp = -(p[:, None] + p[None, :])[..., None] * 0.5 * (mm / rr)[..., None] * grad
    lap = np.where(inside, 45 / (np.pi * h**6) * (h - safe), 0.0)
    fv = mu * (mm / rr * lap)[..., None] * (v[None, :, :] - v[:, None, :])
    return (fp + fv).sum(1) / m[:, None]


def test_density_and_forces_match_brute_force_polydisperse():
    """Hash-grid density and forces against an O(n^2) numpy oracle, with mixed radii."""
    rng = np.random.default_rng(7)
    n = 400
    x = rng.uniform(0.0, 0.08, (n, 3))
    r = rng.uniform(0.003, 0.006, n)
    m = 1000.0 * (2 * r) ** 3
    v = rng.normal(scale=0.1, size=(n, 3))
    kappa = 3.4
    hmax = kappa * r.max()
    xa = wp.array(x.astype(np.float32), dtype=wp.vec3, device=DEVICE)
    va = wp.array(v.astype(np.float32), dtype=wp.vec3, device=DEVICE)
    ra = wp.array(r.astype(np.float32), dtype=float, device=DEVICE)
    ma = wp.array(m.astype(np.float32), dtype=float, device=DEVICE)
    rho = wp.zeros(n, dtype=float, device=DEVICE)
    p = wp.zeros(n, dtype=float, device=DEVICE)
    acc = wp.zeros(n, dtype=wp.vec3, device=DEVICE)
    grid = wp.HashGrid(8, 8, 8, device=DEVICE)
    grid.build(xa, hmax)
    wp.launch(
        sph.compute_density, dim=n, inputs=[grid.id, xa, ra, ma, kappa, hmax], outputs=[rho], device=DEVICE
    )
    rho_ref = _brute_density(x, r, m, kappa)
    np.testing.assert_allclose(rho.numpy(), rho_ref, rtol=1e-4)
    wp.launch(
        sph.compute_pressure, dim=n, inputs=[rho, 500.0, 0, 3.0, 0.0, 7.0, 0], outputs=[p], device=DEVICE
    )
    np.testing.assert_allclose(p.numpy(), 3.0 * (rho.numpy() - 500.0), rtol=1e-5, atol=1e-3)
    wp.launch(
        sph.eval_forces,
        dim=n,
        inputs=[grid.id, xa, va, ra, ma, rho, p, kappa, hmax, 0.05],
        outputs=[acc],
        device=DEVICE,
    )
    a_ref = _brute_accel(
        x, v, r, m, rho.numpy().astype(np.float64), p.numpy().astype(np.float64), kappa, 0.05
    )
    scale = np.abs(a_ref).max()
    assert scale > 0
    np.testing.assert_allclose(acc.numpy(), a_ref, rtol=1e-3, atol=1e-4 * scale)
    # fused density + pressure kernel gives the same numbers
    rho2 = wp.zeros(n, dtype=float, device=DEVICE)
    p2 = wp.zeros(n, dtype=float, device=DEVICE)
    wp.launch(
        sph.compute_density_pressure,
        dim=n,
        inputs=[grid.id, xa, ra, ma, kappa, hmax, 500.0, 0, 3.0, 0.0, 7.0, 0],
        outputs=[rho2, p2],
        device=DEVICE,
    )
    np.testing.assert_array_equal(rho2.numpy(), rho.numpy())
    np.testing.assert_array_equal(p2.numpy(), p.numpy())


def test_tait_eos_and_clamp():
    rho = np.array([900.0, 1000.0, 1050.0], dtype=np.float32)
    ra = wp.array(rho, dtype=float, device=DEVICE)
    p = wp.zeros(3, dtype=float, device=DEVICE)
    b = 1000.0 * 20.0**2 / 7.0
    wp.launch(sph.compute_pressure, dim=3, inputs=[ra, 1000.0, 1, 0.0, b, 7.0, 0], outputs=[p], device=DEVICE)
    np.testing.assert_allclose(p.numpy(), b * ((rho / 1000.0) ** 7 - 1), rtol=1e-4, atol=1e-2)
    wp.launch(sph.compute_pressure, dim=3, inputs=[ra, 1000.0, 1, 0.0, b, 7.0, 1], outputs=[p], device=DEVICE)
    assert p.numpy()[0] == 0.0 and p.numpy()[2] > 0.0
