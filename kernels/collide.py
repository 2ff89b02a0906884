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
which also resolves concave corners. A plain wall (cylinder, box, plane) applied after the mesh can
push a ball back into it (a ball on the floor under an overhang of the mesh); then the mesh push-out
runs again sliding along that wall, so the ball ends in the wedge at distance ``r`` from both (up to
three rounds, :func:`collide_particle`); a ball that finds no room there (a slot under the mesh
narrower than the ball) stops at the last point of its motion where it was clear. Mesh modes:
``MESH_OUTSIDE`` (the mesh is a solid obstacle, balls stay outside; needs a closed, outward-oriented
mesh), ``MESH_INSIDE`` (the mesh is a closed container, balls stay inside) and ``MESH_TWO_SIDED`` (a
thin open shell: a ball stays on the side it is on). A ball whose centre is already deeper than
``r`` on the forbidden side of a closed mesh is not recovered (the sweep prevents it from getting
there).

Cylinder (axis z, centre ``(cx, cy)``, radius ``R``, from ``z0`` to ``z1``): a thin wall with a floor at
``z0``; a ball whose previous centre was inside (radial distance < R) stays at radial distance
``<= R - r`` while below the rim ``z1`` (always, with a closed top, which also caps it at
``z1 - r``); a ball that was outside stays at ``>= R + r`` while below the rim.
"""

from __future__ import annotations

import warp as wp

# forward-only kernels: no adjoint code (smaller, faster CPU builds)
wp.set_module_options({"enable_backward": False})

#: relative inward margin of the cylinder's radial limits: four float32 ulps of the coordinates
F32_MARGIN = wp.constant(4.8e-7)
MESH_NONE = wp.constant(0)
MESH_OUTSIDE = wp.constant(1)
MESH_INSIDE = wp.constant(2)
MESH_TWO_SIDED = wp.constant(3)


@wp.struct
class Boundaries:
    """Static boundary description passed to the collision kernels.

    planes: half-spaces ``n . x >= d`` as ``vec4(n, d)`` with unit ``n`` (allowed side), shape (k,).
    rest_speed: resting-contact threshold [m/s]: a ball approaching a wall slower than this gets
    restitution 0 (set per step by the SPH solver to ``resting_factor |g| dt``; 0 disables it).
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
    rest_speed: float


@wp.func
def resting_restitution(approach: float, restitution: float, rest_speed: float) -> float:
    """Restitution of a contact approaching at ``approach`` >= 0 [m/s]: 0 below ``rest_speed``.

    A resting ball approaches its support at about ``|g| dt`` every step (the speed gravity gave it);
    bouncing that back would give it an upward velocity it never moves with.
    """
    if approach < rest_speed:
        return 0.0
    return restitution


@wp.func
def reflect_velocity(v: wp.vec3, n: wp.vec3, b: Boundaries) -> wp.vec3:
    """Velocity after contact with a wall of unit normal ``n`` (pointing to the allowed side).

    Unchanged if ``v . n >= 0`` (separating); else ``v_t * s - e v_n`` with the Coulomb factor
    ``s = max(0, 1 - mu (1 + e) |v_n| / |v_t|)`` (``e = b.restitution``, ``mu = b.friction``);
    ``e = 1, mu = 0`` gives ``R = V - 2 (V.N) N``; ``e = 0`` when ``|v_n| < b.rest_speed``
    (:func:`resting_restitution`).
    """
    vn = wp.dot(v, n)
    if vn >= 0.0:
        return v
    restitution = resting_restitution(-vn, b.restitution, b.rest_speed)
    friction = b.friction
    v_n = n * vn
    v_t = v - v_n
    vt = wp.length(v_t)
    s = float(1.0)  # noqa: UP018 (a dynamic Warp variable)
    if vt > 0.0:
        s = wp.max(0.0, 1.0 - friction * (1.0 + restitution) * (-vn) / vt)
    return v_t * s - v_n * restitution


@wp.func
def collide_plane(x: wp.vec3, v: wp.vec3, r: float, plane: wp.vec4, b: Boundaries):
    """Keep a ball on the allowed side of ``plane = (n, d)``: ``n . x >= d + r``."""
    n = wp.vec3(plane[0], plane[1], plane[2])
    pen = plane[3] + r - wp.dot(n, x)
    if pen > 0.0:
        x = x + n * pen
        v = reflect_velocity(v, n, b)
    return x, v


@wp.func
def add_inward(a: float, b: float, side: float):
    """``a + b`` in float32, rounded towards ``side`` (+1: up, -1: down) when it is not exact
    (TwoSum error term), so that the limit it gives is never past the exact one."""
    s = a + b
    bb = s - a
    err = (a - (s - bb)) + (b - bb)
    if err * side > 0.0:
        s = s + side * wp.abs(s) * 1.1920929e-07
    return s


@wp.func
def collide_box(x: wp.vec3, v: wp.vec3, r: float, b: Boundaries):
    """Keep a ball inside the axis-aligned box ``[b.box_lo, b.box_hi]`` [m]."""
    lo = b.box_lo
    hi = b.box_hi
    for k in range(3):
        n = wp.vec3(0.0)
        # the limits rounded inwards: lo + r rounds to either side, and a ball placed there was
        # up to half an ulp (1e-9 m at 0.02 m: 2e-6 r_min) through the wall
        a = add_inward(lo[k], r, 1.0)
        z = add_inward(hi[k], -r, -1.0)
        if x[k] < a:
            x[k] = a
            n[k] = 1.0
            v = reflect_velocity(v, n, b)
        elif x[k] > z:
            x[k] = z
            n[k] = -1.0
            v = reflect_velocity(v, n, b)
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
    # limits moved inwards by float32 round-off of the placed point (see collide_box)
    m = F32_MARGIN * (wp.abs(c[0]) + wp.abs(c[1]) + R)
    r_in = R - r - m
    r_out = R + r + m
    z_lo = add_inward(b.cyl_z0, r, 1.0)
    z_hi = add_inward(b.cyl_z1, -r, -1.0)
    if was_inside:
        if below_rim and rho > r_in:
            u = wp.vec2(1.0, 0.0)
            if rho > 0.0:
                u = d / rho
            x = wp.vec3(c[0] + u[0] * r_in, c[1] + u[1] * r_in, x[2])
            v = reflect_velocity(v, wp.vec3(-u[0], -u[1], 0.0), b)
        if x[2] < z_lo:
            x = wp.vec3(x[0], x[1], z_lo)
            v = reflect_velocity(v, wp.vec3(0.0, 0.0, 1.0), b)
        if b.cyl_closed_top != 0 and x[2] > z_hi:
            x = wp.vec3(x[0], x[1], z_hi)
            v = reflect_velocity(v, wp.vec3(0.0, 0.0, -1.0), b)
    else:
        if x[2] < b.cyl_z1 and x[2] > b.cyl_z0 - r and rho < r_out:
            u = wp.vec2(1.0, 0.0)
            if rho > 0.0:
                u = d / rho
            x = wp.vec3(c[0] + u[0] * r_out, c[1] + u[1] * r_out, x[2])
            v = reflect_velocity(v, wp.vec3(u[0], u[1], 0.0), b)
    return x, v


@wp.func
def sweep_mesh(x: wp.vec3, v: wp.vec3, x_prev: wp.vec3, r: float, b: Boundaries):
    """Swept ray test of ``x_prev -> x``: a ball crossing a face from the allowed side stops at ``A + r N``.

    (Only the centre's path is tested; :func:`push_out_of_mesh` handles the rest of the ball.)
    """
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
                v = reflect_velocity(v, n, b)
    return x, v


@wp.func
def push_out_of_mesh(x: wp.vec3, v: wp.vec3, x_prev: wp.vec3, r: float, b: Boundaries, wall: wp.vec3):
    """Closest-point passes pushing the centre out to distance ``r`` from the mesh; ``(x, v, moved)``.

    ``wall`` is the unit normal of a plain wall the ball rests on (zero: none). A push that points
    into that wall slides along it instead (the projection onto both half-spaces, the mesh face's
    tangent plane and the wall's), so a ball in the wedge between the mesh and a floor is not pushed
    back and forth between them. Up to three passes (concave corners of the mesh).
    """
    mesh = b.mesh
    mode = b.mesh_mode
    moved = int(0)  # noqa: UP018 (a dynamic Warp variable)
    for _it in range(3):
        q = wp.mesh_query_point_sign_normal(mesh, x, r, 1.0e-3)
        if not q.result:
            break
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
        push = (mode == MESH_TWO_SIDED and dist < r) or (mode == MESH_OUTSIDE and (q.sign < 0.0 or dist < r))
        push = push or (mode == MESH_INSIDE and (q.sign > 0.0 or dist < r))
        if not push:
            break
        depth = r - wp.dot(n, x - p)  # to distance r along n
        t = n
        c = wp.dot(n, wall)
        if c < 0.0 and c > -0.999:
            t = n - wall * c  # along the wall: its constraint stays as it is
        x = x + t * (depth / wp.dot(t, n))
        v = reflect_velocity(v, n, b)
        moved = 1
    return x, v, moved


@wp.func
def collide_mesh(x: wp.vec3, v: wp.vec3, x_prev: wp.vec3, r: float, b: Boundaries):
    """Swept ray test of ``x_prev -> x`` then closest-point push-out to distance ``r`` (module docs)."""
    x, v = sweep_mesh(x, v, x_prev, r, b)
    x, v, moved = push_out_of_mesh(x, v, x_prev, r, b, wp.vec3(0.0))
    return x, v


@wp.func
def in_mesh(x: wp.vec3, r: float, b: Boundaries) -> int:
    """1 if a ball at ``x`` is closer than ``r (1 - 1e-4)`` to the mesh or its centre is on the wrong side."""
    q = wp.mesh_query_point_sign_normal(b.mesh, x, r, 1.0e-3)
    if not q.result:
        return 0
    p = wp.mesh_eval_position(b.mesh, q.face, q.u, q.v)
    if wp.length(x - p) < r * (1.0 - 1.0e-4):
        return 1
    if b.mesh_mode == MESH_OUTSIDE and q.sign < 0.0:
        return 1
    if b.mesh_mode == MESH_INSIDE and q.sign > 0.0:
        return 1
    return 0


@wp.func
def back_to_mesh_contact(x: wp.vec3, x_prev: wp.vec3, r: float, b: Boundaries) -> wp.vec3:
    """The last point of ``x_prev -> x`` clear of the mesh (bisection, 12 halvings), when ``x_prev`` is clear.

    The fallback of :func:`collide_particle` when no push-out frees the ball (a slot between the
    mesh and a wall narrower than the ball): it stops where it was about to enter, as a time of
    impact would. Both ends inside the plain (convex) walls, so is every point between them.
    """
    if in_mesh(x_prev, r, b) != 0:
        return x
    lo = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    hi = float(1.0)  # noqa: UP018 (a dynamic Warp variable)
    for _it in range(12):
        mid = 0.5 * (lo + hi)
        if in_mesh(x_prev + (x - x_prev) * mid, r, b) != 0:
            hi = mid
        else:
            lo = mid
    return x_prev + (x - x_prev) * lo


@wp.func
def collide_plain_walls(x: wp.vec3, v: wp.vec3, x_prev: wp.vec3, r: float, b: Boundaries):
    """Cylinder, box and planes of ``b``, in this order."""
    if b.cyl_enabled != 0:
        x, v = collide_cylinder(x, v, x_prev, r, b)
    if b.box_enabled != 0:
        x, v = collide_box(x, v, r, b)
    for k in range(b.num_planes):
        x, v = collide_plane(x, v, r, b.planes[k], b)
    return x, v


@wp.func
def collide_particle(x: wp.vec3, v: wp.vec3, x_prev: wp.vec3, r: float, b: Boundaries):
    """All boundaries of ``b``: the mesh, then the plain walls (cylinder, box, planes).

    When a plain wall moves a ball back into the mesh (a ball on the floor under an overhang of the
    mesh), the mesh push-out runs again sliding along that wall (:func:`push_out_of_mesh`), and
    the walls once more, up to three rounds: the ball ends at distance ``>= r`` from both. A ball
    still in the mesh then (no room for it: a slot narrower than the ball) goes back along its
    motion to where it was still clear (:func:`back_to_mesh_contact`).
    """
    if b.mesh_mode != MESH_NONE:
        x, v = collide_mesh(x, v, x_prev, r, b)
    xw, v = collide_plain_walls(x, v, x_prev, r, b)
    if b.mesh_mode != MESH_NONE:
        for _round in range(3):
            dw = xw - x
            if wp.dot(dw, dw) == 0.0:
                break
            x, v, moved = push_out_of_mesh(xw, v, x_prev, r, b, wp.normalize(dw))
            if moved == 0:
                x = xw
                break
            xw, v = collide_plain_walls(x, v, x_prev, r, b)
        if in_mesh(xw, r, b) != 0:
            xw = back_to_mesh_contact(xw, x_prev, r, b)
    return xw, v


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
