"""Semi-implicit (symplectic) Euler integration with Fluids v.2's limiter, optionally fused with walls.

One step of length ``dt`` [s]::

    a   = limit(a_sph, accel_limit) + g        # Fluids v.2 SPH_LIMIT clamps |a_sph| [m/s^2]
    v'  = limit(v + dt a, speed_limit)         # optional clamp of |v'| [m/s]
    x'  = x + dt v'

Fluids v.2 calls its limiter a "speed limit" (``SPH_LIMIT``, 200 in its defaults) but applies it to
the magnitude of the SPH acceleration before gravity, as here; ``speed_limit`` is a true velocity
clamp on top of it. A limit <= 0 or infinite disables it. Limiters break exact momentum
conservation, so the momentum test runs with both off.
"""

from __future__ import annotations

import warp as wp

from .collide import Boundaries, collide_particle

# forward-only kernels: no adjoint code (smaller, faster CPU builds)
wp.set_module_options({"enable_backward": False})


@wp.func
def clamp_length(a: wp.vec3, limit: float) -> wp.vec3:
    """``a`` scaled down to length ``limit`` if longer (``limit <= 0`` means no limit)."""
    if limit > 0.0:
        l2 = wp.dot(a, a)
        if l2 > limit * limit:
            return a * (limit / wp.sqrt(l2))
    return a


@wp.func
def total_acceleration(a_sph: wp.vec3, gravity: wp.vec3, accel_limit: float) -> wp.vec3:
    """``limit(a_sph, accel_limit) + g`` [m/s^2]."""
    return clamp_length(a_sph, accel_limit) + gravity


@wp.func
def integrate_particle(
    x: wp.vec3,
    v: wp.vec3,
    a_sph: wp.vec3,
    gravity: wp.vec3,
    dt: float,
    accel_limit: float,
    speed_limit: float,
):
    """One semi-implicit Euler step of a single ball; returns ``(x', v')``."""
    a = total_acceleration(a_sph, gravity, accel_limit)
    v1 = clamp_length(v + a * dt, speed_limit)
    return x + v1 * dt, v1


@wp.kernel
def integrate_particles(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    accel: wp.array(dtype=wp.vec3),
    gravity: wp.vec3,
    dt: float,
    accel_limit: float,
    speed_limit: float,
    x_out: wp.array(dtype=wp.vec3),
    v_out: wp.array(dtype=wp.vec3),
):
    """Semi-implicit Euler: positions [m], velocities [m/s], SPH accelerations [m/s^2], all (n,).

    ``x_out``/``v_out`` may alias ``x``/``v``.
    """
    i = wp.tid()
    xn, vn = integrate_particle(x[i], v[i], accel[i], gravity, dt, accel_limit, speed_limit)
    x_out[i] = xn
    v_out[i] = vn


@wp.kernel
def integrate_and_collide(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    accel: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    gravity: wp.vec3,
    dt: float,
    accel_limit: float,
    speed_limit: float,
    b: Boundaries,
    resting_factor: float,
    x_out: wp.array(dtype=wp.vec3),
    v_out: wp.array(dtype=wp.vec3),
):
    """:func:`integrate_particles` followed by all boundaries of ``b`` (swept from ``x``), one launch.

    A ball approaching a wall slower than ``resting_factor |a| dt`` (``a``: its total acceleration
    of the step, SPH plus gravity: the speed a resting ball gains) gets restitution 0 there.
    ``x_out``/``v_out`` may alias ``x``/``v``.
    """
    i = wp.tid()
    x0 = x[i]
    xn, vn = integrate_particle(x0, v[i], accel[i], gravity, dt, accel_limit, speed_limit)
    bi = b
    bi.rest_speed = resting_factor * wp.length(total_acceleration(accel[i], gravity, accel_limit)) * dt
    xc, vc = collide_particle(xn, vn, x0, radius[i], bi)
    x_out[i] = xc
    v_out[i] = vc
