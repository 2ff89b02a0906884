"""Radius-aware boundaries: planes, box, z-axis cylinder and triangle meshes in ``wp.Mesh``.

A ball of radius ``r`` touches a wall when its centre is at distance ``r`` from it; the collision
step never leaves a centre closer than ``r`` (up to float32 rounding). On contact the centre is
projected out to distance ``r`` along the wall normal ``N`` and the velocity is reflected,
``R = V - 2 (V.N) N`` generalised by a restitution ``e`` (normal part scaled by ``e``; ``e = 1`` is
the pure reflection) and a Coulomb friction coefficient ``mu`` (the tangential speed loses at most
``mu`` times the normal impulse ``(1 + e)|V.N|``, never reversing). Only a velocity that points into
the wall is reflected, so resting contact is stable.

Mesh walls (thesis Algorithm 6.2.3): first the swept segment of the centre, ``x_prev -> x``, is cast
with ``wp.mesh_query_ray``; if it crosses a face from the allowed side the ball is stopped at the
hit point ``A`` and placed at ``A + r N`` on the side it came from. Then up to three closest-point
passes (``wp.mesh_query_point_sign_normal`` within ``r``) push the centre out to distance ``r``,
which also resolves concave corners. Mesh modes: ``MESH_OUTSIDE`` (the mesh is a solid obstacle,
balls stay outside; needs a closed, outward-oriented mesh), ``MESH_INSIDE`` (the mesh is a closed
container, balls stay inside) and ``MESH_TWO_SIDED`` (a thin open shell: a ball stays on the side it
is on). A ball whose centre is already deeper than ``r`` on the forbidden side of a closed mesh is
not recovered (the sweep prevents it from getting there).

Cylinder (axis z, centre ``(cx, cy)``, radius ``R``, from ``z0`` to ``z1``): a thin wall with a floor at
``z0``; a ball whose previous centre was inside (radial distance < R) stays at radial distance
``<= R - r`` while below the rim ``z1`` (always, with a closed top, which also caps it at
``z1 - r``); a ball that was outside stays at ``>= R + r`` while below the rim.
"""

from __future__ import annotations

import warp as wp

# forward-only kernels: no adjoint code (smaller, faster CPU builds)
wp.set_module_options({"enable_backward": False})

MESH_NONE = wp.constant(0)
MESH_OUTSIDE = wp.constant(1)
MESH_INSIDE = wp.constant(2)
MESH_TWO_SIDED = wp.constant(3)


@wp.struct
class Boundaries:
    """Static boundary description passed to the collision kernels.

    planes: half-spaces ``n . x >= d`` as ``vec4(n, d)`` with unit ``n`` (allowed side), shape (k,).
    """

    planes: wp.array(dtype=wp.vec4)
    num_planes: int
    box_enabled: int
    box_lo: wp.vec3
    box_hi: wp.vec3
    cyl_enabled: int
    cyl_center: wp.vec2
    cyl_radius: float
    cyl_z0: float
    cyl_z1: float
    cyl_closed_top: int
    mesh: wp.uint64
    mesh_mode: int
    restitution: float
    friction: float


@wp.func
def reflect_velocity(v: wp.vec3, n: wp.vec3, restitution: float, friction: float) -> wp.vec3:
    """Velocity after contact with a wall of unit normal ``n`` (pointing to the allowed side).

    Unchanged if ``v . n >= 0`` (separating); else ``v_t * s - e v_n`` with the Coulomb factor
    ``s = max(0, 1 - mu (1 + e) |v_n| / |v_t|)``; ``e = 1, mu = 0`` gives ``R = V - 2 (V.N) N``.
    """
    vn = wp.dot(v, n)
    if vn >= 0.0:
        return v
    v_n = n * vn
    v_t = v - v_n
    vt = wp.length(v_t)
    s = float(1.0)  # noqa: UP018 (a dynamic Warp variable)
    if vt > 0.0:
        s = wp.max(0.0, 1.0 - friction * (1.0 + restitution) * (-vn) / vt)
    return v_t * s - v_n * restitution


@wp.func
def collide_plane(x: wp.vec3, v: wp.vec3, r: float, plane: wp.vec4, restitution: float, friction: float):
    """Keep a ball on the allowed side of ``plane = (n, d)``: ``n . x >= d + r``."""
    n = wp.vec3(plane[0], plane[1], plane[2])
    pen = plane[3] + r - wp.dot(n, x)
    if pen > 0.0:
        x = x + n * pen
        v = reflect_velocity(v, n, restitution, friction)
    return x, v


@wp.func
def collide_box(
    x: wp.vec3, v: wp.vec3, r: float, lo: wp.vec3, hi: wp.vec3, restitution: float, friction: float
):
    """Keep a ball inside the axis-aligned box ``[lo, hi]`` [m]."""
    for k in range(3):
        n = wp.vec3(0.0)
        if x[k] < lo[k] + r:
            x[k] = lo[k] + r
            n[k] = 1.0
            v = reflect_velocity(v, n, restitution, friction)
        elif x[k] > hi[k] - r:
            x[k] = hi[k] - r
            n[k] = -1.0
            v = reflect_velocity(v, n, restitution, friction)
    return x, v


@wp.func
def collide_cylinder(x: wp.vec3, v: wp.vec3, x_prev: wp.vec3, r: float, b: Boundaries):
    """Cylinder wall with floor (see the module docstring)."""
    c = b.cyl_center
    R = b.cyl_radius
    dp = wp.vec2(x_prev[0] - c[0], x_prev[1] - c[1])
    was_inside = wp.length(dp) < R
    d = wp.vec2(x[0] - c[0], x[1] - c[1])
    rho = wp.length(d)
    below_rim = x[2] < b.cyl_z1 or b.cyl_closed_top != 0
    if was_inside:
        if below_rim and rho > R - r:
            u = wp.vec2(1.0, 0.0)
            if rho > 0.0:
                u = d / rho
            x = wp.vec3(c[0] + u[0] * (R - r), c[1] + u[1] * (R - r), x[2])
            v = reflect_velocity(v, wp.vec3(-u[0], -u[1], 0.0), b.restitution, b.friction)
        if x[2] < b.cyl_z0 + r:
            x = wp.vec3(x[0], x[1], b.cyl_z0 + r)
            v = reflect_velocity(v, wp.vec3(0.0, 0.0, 1.0), b.restitution, b.friction)
        if b.cyl_closed_top != 0 and x[2] > b.cyl_z1 - r:
            x = wp.vec3(x[0], x[1], b.cyl_z1 - r)
            v = reflect_velocity(v, wp.vec3(0.0, 0.0, -1.0), b.restitution, b.friction)
    else:
        if x[2] < b.cyl_z1 and x[2] > b.cyl_z0 - r and rho < R + r:
            u = wp.vec2(1.0, 0.0)
            if rho > 0.0:
                u = d / rho
            x = wp.vec3(c[0] + u[0] * (R + r), c[1] + u[1] * (R + r), x[2])
            v = reflect_velocity(v, wp.vec3(u[0], u[1], 0.0), b.restitution, b.friction)
    return x, v


@wp.func
def collide_mesh(x: wp.vec3, v: wp.vec3, x_prev: wp.vec3, r: float, b: Boundaries):
    """Swept ray test of ``x_prev -> x`` then closest-point push-out to distance ``r`` (module docs)."""
    mesh = b.mesh
    mode = b.mesh_mode
    delta = x - x_prev
    if wp.dot(delta, delta) > 0.0:
        hit = wp.mesh_query_ray(mesh, x_prev, delta, 1.0)
        if hit.result:
            n = wp.normalize(hit.normal)  # outward for an outward-oriented closed mesh
            moving_out = wp.dot(n, delta) > 0.0
            blocked = True
            if mode == MESH_OUTSIDE and moving_out:
                blocked = False  # leaving the solid is allowed
            if mode == MESH_INSIDE and not moving_out:
                blocked = False  # entering the container is allowed
            if blocked:
                if moving_out:
                    n = -n  # face the side the ball came from
                a = x_prev + delta * hit.t
                x = a + n * r
                v = reflect_velocity(v, n, b.restitution, b.friction)
    for _it in range(3):
        q = wp.mesh_query_point_sign_normal(mesh, x, r, 1.0e-3)
        if q.result:
            p = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
            diff = x - p
            dist = wp.length(diff)
            n = wp.vec3(0.0)
            if dist > 1.0e-9 * r:
                n = diff / dist
            else:
                n = wp.mesh_eval_face_normal(mesh, q.face)
                if mode == MESH_INSIDE:
                    n = -n
                if mode == MESH_TWO_SIDED and wp.dot(n, x_prev - p) < 0.0:
                    n = -n
            if mode == MESH_OUTSIDE and q.sign < 0.0:
                n = -n  # centre inside the solid: push out through the nearest face
            if mode == MESH_INSIDE and q.sign > 0.0:
                n = -n  # centre outside the container: push back in
            push = (mode == MESH_TWO_SIDED and dist < r) or (
                mode == MESH_OUTSIDE and (q.sign < 0.0 or dist < r)
            )
            push = push or (mode == MESH_INSIDE and (q.sign > 0.0 or dist < r))
            if push:
                x = p + n * r
                v = reflect_velocity(v, n, b.restitution, b.friction)
            else:
                break
        else:
            break
    return x, v


@wp.func
def collide_particle(x: wp.vec3, v: wp.vec3, x_prev: wp.vec3, r: float, b: Boundaries):
    """All boundaries of ``b`` in a fixed order: mesh, cylinder, box, planes (the plain walls last)."""
    if b.mesh_mode != MESH_NONE:
        x, v = collide_mesh(x, v, x_prev, r, b)
    if b.cyl_enabled != 0:
        x, v = collide_cylinder(x, v, x_prev, r, b)
    if b.box_enabled != 0:
        x, v = collide_box(x, v, r, b.box_lo, b.box_hi, b.restitution, b.friction)
    for k in range(b.num_planes):
        x, v = collide_plane(x, v, r, b.planes[k], b.restitution, b.friction)
    return x, v


@wp.kernel
def collide_particles(
    b: Boundaries,
    x_prev: wp.array(dtype=wp.vec3),
    use_prev: int,
    radius: wp.array(dtype=float),
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
):
    """Apply all boundaries in place to positions [m] and velocities [m/s] (n,).

    ``x_prev`` [m] (n,) are the positions before the move (swept mesh test); with ``use_prev == 0``
    the sweep is skipped (closest-point push-out only) and ``x_prev`` is only read for the side tests.
    """
    i = wp.tid()
    xi = x[i]
    xp = xi
    if use_prev != 0:
        xp = x_prev[i]
    xn, vn = collide_particle(xi, v[i], xp, radius[i], b)
    x[i] = xn
    v[i] = vn
