"""SPH smoothing kernels, density summation, equations of state and symmetric pair forces.

Kernels of Müller, Charypar and Gross (2003), the ones Fluids v.2 uses, all with compact support
``h`` [m] and ``r = |x_i - x_j|`` [m]:

- Poly6 (density):            ``W(r) = 315 / (64 pi h^9) (h^2 - r^2)^3``
- Spiky (pressure gradient):  ``W(r) = 15 / (pi h^6) (h - r)^3``, ``grad W = -45 / (pi h^6) (h - r)^2 r_hat``
- Viscosity (its Laplacian):  ``W(r) = 15 / (2 pi h^3) (-r^3 / (2 h^3) + r^2 / h^2 + h / (2 r) - 1)``,
  ``lap W = 45 / (pi h^6) (h - r)``

Polydisperse balls: ball ``i`` of radius ``r_i`` has smoothing length ``h_i = kappa * r_i`` (``kappa`` =
the preset's smoothing length over its reference radius) and a pair uses the arithmetic mean
``h_ij = (h_i + h_j) / 2 = kappa (r_i + r_j) / 2``, which is symmetric in ``i, j`` so every pair force is
equal and opposite. The hash-grid query radius is ``kappa * max(r)``.

Pair forces (``m`` masses [kg], ``rho`` densities [kg/m^3], ``p`` pressures [Pa], ``mu`` dynamic
viscosity [Pa s]), the symmetric form of Fluids v.2::

    F_ij = -m_i m_j (p_i + p_j) / (2 rho_i rho_j) grad W_spiky(x_i - x_j, h_ij)
           + mu m_i m_j (v_j - v_i) / (rho_i rho_j) lap W_visc(r, h_ij)

Each term is computed with operands in a symmetric order, so ``F_ji = -F_ij`` holds bit for bit in
float32 and total momentum is conserved up to the rounding of the per-ball sums.
"""

from __future__ import annotations

import math

import warp as wp

# forward-only kernels: no adjoint code (smaller, faster CPU builds)
wp.set_module_options({"enable_backward": False})

PI = wp.constant(math.pi)

#: equation-of-state codes (``SPHParams.eos``)
EOS_LINEAR = wp.constant(0)
EOS_TAIT = wp.constant(1)


# --------------------------------------------------------------------------------------------------
# smoothing kernels (pure functions; tests call them on the CPU)
# --------------------------------------------------------------------------------------------------
@wp.func
def poly6(r2: float, h: float) -> float:
    """Poly6 kernel W(r) [1/m^3] from the squared distance ``r2`` [m^2] and support ``h`` [m]."""
    h2 = h * h
    if r2 >= h2:
        return 0.0
    d = h2 - r2
    return 315.0 / (64.0 * PI * h2 * h2 * h2 * h2 * h) * d * d * d


@wp.func
def spiky(r: float, h: float) -> float:
    """Spiky kernel W(r) [1/m^3] at distance ``r`` [m]."""
    if r >= h:
        return 0.0
    d = h - r
    return 15.0 / (PI * h * h * h * h * h * h) * d * d * d


@wp.func
def spiky_grad(xij: wp.vec3, h: float) -> wp.vec3:
    """Gradient of the Spiky kernel with respect to ``x_i`` [1/m^4]; ``xij = x_i - x_j`` [m].

    Odd in ``xij``: ``spiky_grad(-xij) == -spiky_grad(xij)`` exactly. Zero at ``xij = 0``.
    """
    r = wp.sqrt(wp.dot(xij, xij))
    if r >= h or r <= 0.0:
        return wp.vec3(0.0)
    d = h - r
    return xij * (-45.0 / (PI * h * h * h * h * h * h) * d * d / r)


@wp.func
def viscosity_kernel(r: float, h: float) -> float:
    """Viscosity kernel W(r) [1/m^3] (singular like 1/r at r = 0, integrable)."""
    if r >= h:
        return 0.0
    q = r / h
    return 15.0 / (2.0 * PI * h * h * h) * (-0.5 * q * q * q + q * q + 0.5 / q - 1.0)


@wp.func
def viscosity_laplacian(r: float, h: float) -> float:
    """Laplacian of the viscosity kernel [1/m^5] at distance ``r`` [m]."""
    if r >= h:
        return 0.0
    return 45.0 / (PI * h * h * h * h * h * h) * (h - r)


@wp.func
def pair_support(ri: float, rj: float, kappa: float) -> float:
    """Pair smoothing length ``h_ij = kappa (r_i + r_j) / 2`` [m] from ball radii [m]."""
    return kappa * 0.5 * (ri + rj)


@wp.func
def pressure_eos(
    rho: float,
    rest_density: float,
    eos: int,
    stiffness: float,
    tait_b: float,
    tait_gamma: float,
    clamp_negative: int,
) -> float:
    """Pressure [Pa] from density [kg/m^3].

    ``eos == EOS_LINEAR``: Fluids v.2, ``p = stiffness (rho - rho0)`` (stiffness [m^2/s^2]).
    ``eos == EOS_TAIT``: ``p = B ((rho / rho0)^gamma - 1)`` with ``B = rho0 c^2 / gamma`` [Pa].
    With ``clamp_negative`` the pressure is clamped at 0 (no tensile forces at the free surface).
    """
    p = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    if eos == EOS_TAIT:
        p = tait_b * (wp.pow(rho / rest_density, tait_gamma) - 1.0)
    else:
        p = stiffness * (rho - rest_density)
    if clamp_negative != 0:
        p = wp.max(p, 0.0)
    return p


# --------------------------------------------------------------------------------------------------
# kernels
# --------------------------------------------------------------------------------------------------
@wp.kernel
def compute_density(
    grid: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    mass: wp.array(dtype=float),
    kappa: float,
    query_radius: float,
    rho: wp.array(dtype=float),
):
    """Density by summation, ``rho_i = sum_j m_j W_poly6(|x_ij|, h_ij)`` (self term included).

    Args: positions [m] (n,), radii [m] (n,), masses [kg] (n,); writes densities [kg/m^3] (n,).
    ``query_radius`` [m] must be >= ``kappa * max(radius)``.
    """
    tid = wp.tid()
    i = wp.hash_grid_point_id(grid, tid)
    if i == -1:
        return
    xi = x[i]
    ri = radius[i]
    s = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    q2 = query_radius * query_radius
    for j in wp.hash_grid_query(grid, xi, query_radius):
        d = xi - x[j]
        r2 = wp.dot(d, d)
        if r2 < q2:  # most grid candidates are out of range: skip their other loads
            h = pair_support(ri, radius[j], kappa)
            if r2 < h * h:
                s += mass[j] * poly6(r2, h)
    rho[i] = s


@wp.kernel
def compute_pressure(
    rho: wp.array(dtype=float),
    rest_density: float,
    eos: int,
    stiffness: float,
    tait_b: float,
    tait_gamma: float,
    clamp_negative: int,
    pressure: wp.array(dtype=float),
):
    """Pressure [Pa] (n,) from density [kg/m^3] (n,) through :func:`pressure_eos`."""
    i = wp.tid()
    pressure[i] = pressure_eos(rho[i], rest_density, eos, stiffness, tait_b, tait_gamma, clamp_negative)


@wp.func
def pair_force(
    xij: wp.vec3,
    vij: wp.vec3,
    mi: float,
    mj: float,
    rhoi: float,
    rhoj: float,
    pi: float,
    pj: float,
    h: float,
    viscosity: float,
) -> wp.vec3:
    """Force on ``i`` from ``j`` [N]; ``xij = x_i - x_j`` [m], ``vij = v_i - v_j`` [m/s].

    Antisymmetric: swapping ``i`` and ``j`` (and negating ``xij``, ``vij``) negates the result.
    """
    r = wp.sqrt(wp.dot(xij, xij))
    if r >= h:
        return wp.vec3(0.0)
    mm = mi * mj
    rr = rhoi * rhoj
    fp = spiky_grad(xij, h) * (-(pi + pj) * 0.5 * mm / rr)
    fv = vij * (-viscosity * mm / rr * viscosity_laplacian(r, h))
    return fp + fv


@wp.kernel
def eval_forces(
    grid: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    mass: wp.array(dtype=float),
    rho: wp.array(dtype=float),
    pressure: wp.array(dtype=float),
    kappa: float,
    query_radius: float,
    viscosity: float,
    accel: wp.array(dtype=wp.vec3),
):
    """SPH acceleration [m/s^2] (n,) = (sum of symmetric pressure and viscosity pair forces) / m_i.

    Gravity is not included (the integrator adds it). Inputs as :func:`compute_density`, plus
    velocities [m/s], densities [kg/m^3], pressures [Pa] and dynamic viscosity [Pa s].
    """
    tid = wp.tid()
    i = wp.hash_grid_point_id(grid, tid)
    if i == -1:
        return
    xi = x[i]
    vi = v[i]
    ri = radius[i]
    mi = mass[i]
    rhoi = rho[i]
    pi = pressure[i]
    f = wp.vec3(0.0)
    q2 = query_radius * query_radius
    for j in wp.hash_grid_query(grid, xi, query_radius):
        if j != i:
            d = xi - x[j]
            r2 = wp.dot(d, d)
            if r2 < q2:  # load the neighbour's other fields only when it can be in range
                h = pair_support(ri, radius[j], kappa)
                if r2 < h * h:
                    f += pair_force(d, vi - v[j], mi, mass[j], rhoi, rho[j], pi, pressure[j], h, viscosity)
    accel[i] = f / mi


@wp.kernel
def compute_density_pressure(
    grid: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    mass: wp.array(dtype=float),
    kappa: float,
    query_radius: float,
    rest_density: float,
    eos: int,
    stiffness: float,
    tait_b: float,
    tait_gamma: float,
    clamp_negative: int,
    rho: wp.array(dtype=float),
    pressure: wp.array(dtype=float),
):
    """:func:`compute_density` and :func:`compute_pressure` fused into one launch (what the solver runs)."""
    tid = wp.tid()
    i = wp.hash_grid_point_id(grid, tid)
    if i == -1:
        return
    xi = x[i]
    ri = radius[i]
    s = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    q2 = query_radius * query_radius
    for j in wp.hash_grid_query(grid, xi, query_radius):
        d = xi - x[j]
        r2 = wp.dot(d, d)
        if r2 < q2:  # most grid candidates are out of range: skip their other loads
            h = pair_support(ri, radius[j], kappa)
            if r2 < h * h:
                s += mass[j] * poly6(r2, h)
    rho[i] = s
    pressure[i] = pressure_eos(s, rest_density, eos, stiffness, tait_b, tait_gamma, clamp_negative)
