"""Ball-ball contact kernels of the granular step: overlap resolution and a hash-grid certificate.

The granular step (``vdswarp/granular.py``) takes its contact candidates from the Voronoi diagram of
the balls (pairs ``i < j`` as ``vec2i``) and resolves overlaps here, on the CPU device in float64:
``first_contact_toi`` / ``first_contact_owner`` / ``first_contact_move`` (one thread per pair, atomic
minimum per ball, then one per ball) move each overlapping ball back to its first contact and slide
it on; ``separate_gauss_seidel`` (``dim=1``) pushes the remaining overlaps apart with the walls in
the loop; ``contact_impulses_gauss_seidel`` (``dim=1``) reflects the approaching contact velocities.
``find_overlaps`` is the independent certificate run at the end of every step: every pair ``i < j``
with ``r_i + r_j - |x_i - x_j| > tol`` (evaluated in float64) found on a ``wp.HashGrid`` (query
radius ``r_i + r_max + max(0, -tol)``; a negative ``tol`` lists pairs within reach) is written out,
so a pair the diagram did not list cannot survive unnoticed. ``project_walls`` applies the walls of
``kernels/collide.py`` to positions alone.
"""

from __future__ import annotations

import warp as wp

from .collide import MESH_NONE, Boundaries, collide_particle

# forward-only kernels: no adjoint code (smaller, faster CPU builds)
wp.set_module_options({"enable_backward": False})


@wp.func
def pair_overlap(xi: wp.vec3, ri: float, xj: wp.vec3, rj: float) -> float:
    """Overlap depth [m] of two balls, ``r_i + r_j - |x_i - x_j|`` (negative: a gap)."""
    return ri + rj - wp.length(xi - xj)


@wp.kernel
def find_overlaps(
    grid: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    r_max: float,
    tol: float,
    capacity: int,
    count: wp.array(dtype=int),
    pairs: wp.array(dtype=wp.vec2i),
):
    """Write the pairs ``(i, j)``, ``i < j``, overlapping by more than ``tol`` [m].

    ``count[0]`` is incremented for every such pair; only the first ``capacity`` are stored in
    ``pairs`` (the caller retries with a larger buffer when ``count[0] > capacity``).
    """
    tid = wp.tid()
    i = wp.hash_grid_point_id(grid, tid)
    if i == -1:
        i = tid
    xi = x[i]
    ri = radius[i]
    query = wp.hash_grid_query(grid, xi, ri + r_max + wp.max(0.0, -tol))
    j = int(0)  # noqa: UP018 (a dynamic Warp variable)
    while wp.hash_grid_query_next(query, j):
        if j > i:
            # evaluated in float64 (as the brute-force checks do): no float32 rounding near ``tol``
            ov = wp.float64(ri) + wp.float64(radius[j]) - wp.length(wp.vec3d(xi) - wp.vec3d(x[j]))
            if ov > wp.float64(tol):
                k = wp.atomic_add(count, 0, 1)
                if k < capacity:
                    pairs[k] = wp.vec2i(i, j)


@wp.kernel
def project_walls(
    b: Boundaries,
    x_prev: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    x: wp.array(dtype=wp.vec3),
):
    """Positions [m] (n,) pushed back inside all walls of ``b`` in place (velocities untouched).

    The sweep runs from ``x_prev`` (the step's start positions), as in the SPH substeps.
    """
    i = wp.tid()
    xn, vn = collide_particle(x[i], wp.vec3(0.0), x_prev[i], radius[i], b)
    x[i] = xn


# --------------------------------------------------------------------------------------------------
# overlap resolution (float64 positions on the CPU device; see vdswarp/granular.py, step 4)
# --------------------------------------------------------------------------------------------------
@wp.func
def round32(x: wp.vec3d) -> wp.vec3d:
    """``x`` rounded to float32 (the device's precision), back in float64."""
    return wp.vec3d(wp.vec3(x))


@wp.func
def pair_normal(q: wp.vec3d) -> wp.vec3d:
    """Unit vector along ``q`` (``x_i - x_j``: from j to i); +z for coincident centres."""
    d = wp.length(q)
    if d > wp.float64(0.0):
        return q / d
    return wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(1.0))


@wp.kernel
def first_contact_toi(
    pairs: wp.array(dtype=wp.vec2i),
    p: wp.array(dtype=wp.vec3d),
    x1: wp.array(dtype=wp.vec3d),
    r: wp.array(dtype=wp.float64),
    tol: wp.float64,
    gap: wp.float64,
    active: wp.array(dtype=int),
    tau: wp.array(dtype=wp.float64),
    tau_ball: wp.array(dtype=wp.float64),
):
    """Step 4a, per pair: overlapping at the end of the motion (float32 positions, depth > ``tol``),
    or through each other on the way (the linear relative motion comes closer than contact)?

    Then ``tau[k]`` in [0, 1] is the time of impact of the linear motions ``p -> x1`` at distance
    ``r_i + r_j + gap`` (0 when the pair starts closer than that), and ``tau_ball`` gets the
    per-ball minimum (atomic). ``tau_ball`` must be initialised above 1.
    """
    k = wp.tid()
    i = pairs[k][0]
    j = pairs[k][1]
    zero = wp.float64(0.0)
    q0 = p[i] - p[j]
    w = (x1[i] - p[i]) - (x1[j] - p[j])
    s = r[i] + r[j] + gap
    c = wp.dot(q0, q0) - s * s
    b = wp.dot(q0, w)
    a = wp.dot(w, w)
    ov = r[i] + r[j] - wp.length(round32(x1[i]) - round32(x1[j]))
    hit = ov > tol
    if not hit and c > zero and b < zero and a > zero:
        # apart at both ends but through each other in between (tunnelling: two balls 10 m/s
        # head-on swapped sides with no contact): the nearest point of the relative motion is
        # inside contact
        qm = q0 + w * wp.min(-b / a, wp.float64(1.0))
        rc = r[i] + r[j] - tol
        hit = wp.dot(qm, qm) < rc * rc
    if not hit:
        active[k] = 0
        return
    active[k] = 1
    den = -b + wp.sqrt(wp.max(b * b - a * c, zero))
    t = zero
    if c > zero and den > zero:
        t = wp.min(c / den, wp.float64(1.0))
    tau[k] = t
    wp.atomic_min(tau_ball, i, t)
    wp.atomic_min(tau_ball, j, t)


@wp.kernel
def first_contact_owner(
    pairs: wp.array(dtype=wp.vec2i),
    active: wp.array(dtype=int),
    tau: wp.array(dtype=wp.float64),
    tau_ball: wp.array(dtype=wp.float64),
    owner: wp.array(dtype=int),
):
    """Step 4a: each ball's earliest contact, the lowest pair index among ties (atomic min)."""
    k = wp.tid()
    if active[k] == 0:
        return
    i = pairs[k][0]
    j = pairs[k][1]
    if tau[k] == tau_ball[i]:
        wp.atomic_min(owner, i, k)
    if tau[k] == tau_ball[j]:
        wp.atomic_min(owner, j, k)


@wp.kernel
def first_contact_move(
    pairs: wp.array(dtype=wp.vec2i),
    p: wp.array(dtype=wp.vec3d),
    x1: wp.array(dtype=wp.vec3d),
    owner: wp.array(dtype=int),
    tau_ball: wp.array(dtype=wp.float64),
    num_pairs: int,
    x: wp.array(dtype=wp.vec3d),
):
    """Step 4a, per ball: back along its motion to its first contact C, the rest slid on the tangent plane."""
    b = wp.tid()
    k = owner[b]
    if k >= num_pairs:
        x[b] = x1[b]
        return
    i = pairs[k][0]
    j = pairs[k][1]
    s = tau_ball[b]
    w = (x1[i] - p[i]) - (x1[j] - p[j])
    nrm = pair_normal(p[i] - p[j] + w * s)
    if b == j:
        nrm = -nrm
    dm = x1[b] - p[b]
    rem = dm * (wp.float64(1.0) - s)
    rn = wp.dot(rem, nrm)
    if rn < wp.float64(0.0):
        rem = rem - nrm * rn  # drop the part into the neighbour; slide on
    x[b] = p[b] + dm * s + rem


@wp.func
def wall_clearance(x: wp.vec3, r: float, b: Boundaries, reach: float) -> float:
    """How far [m] (at most ``reach``) a ball at ``x`` can move before any wall of ``b`` can act on it.

    Conservative: the distance from the ball's surface to the mesh, to every plane and box face, and
    to the cylinder's side, floor and rim planes (either side); <= 0 means the walls may act now.
    """
    c = reach
    if b.mesh_mode != MESH_NONE:
        q = wp.mesh_query_point_no_sign(b.mesh, x, r + reach)
        if q.result:
            pm = wp.mesh_eval_position(b.mesh, q.face, q.u, q.v)
            c = wp.min(c, wp.length(x - pm) - r)
    if b.cyl_enabled != 0:
        rho = wp.length(wp.vec2(x[0] - b.cyl_center[0], x[1] - b.cyl_center[1]))
        c = wp.min(c, wp.abs(rho - b.cyl_radius) - r)
        c = wp.min(c, wp.abs(x[2] - b.cyl_z0) - r)
        c = wp.min(c, wp.abs(x[2] - b.cyl_z1) - r)
    if b.box_enabled != 0:
        for k in range(3):
            c = wp.min(c, x[k] - b.box_lo[k] - r)
            c = wp.min(c, b.box_hi[k] - x[k] - r)
    for k in range(b.num_planes):
        pl = b.planes[k]
        c = wp.min(c, wp.dot(wp.vec3(pl[0], pl[1], pl[2]), x) - pl[3] - r)
    return c


@wp.func
def wall_project(
    xd: wp.vec3d,
    a: int,
    x_prev: wp.array(dtype=wp.vec3),
    r32: wp.array(dtype=float),
    b: Boundaries,
    x_ref: wp.array(dtype=wp.vec3d),
    clear: wp.array(dtype=wp.float64),
    stats: wp.array(dtype=int),
):
    """(ball ``a`` at ``xd`` after the walls of ``b`` in float64, 1 if the walls moved it else 0).

    Skipped (0) while the ball is within its clearance ``clear[a]`` of ``x_ref[a]`` (no wall can
    reach it there); else :func:`collide_particle` sweeping from ``x_prev[a]``, in float32.
    """
    if wp.length(xd - x_ref[a]) < clear[a]:
        return xd, 0
    wp.atomic_add(stats, 0, 1)
    x32 = wp.vec3(xd)
    xn, vn = collide_particle(x32, wp.vec3(0.0), x_prev[a], r32[a], b)
    if xn == x32:
        return xd, 0
    return wp.vec3d(xn), 1


@wp.func
def index_pairs_by_ball(pairs: wp.array(dtype=wp.vec2i), n: int, adj_off: wp.array(dtype=int),
                        adj: wp.array(dtype=int)):
    """The pairs of each ball, as CSR by counting: ``adj[adj_off[a]:adj_off[a + 1]]`` are the
    indices of the pairs with ball ``a`` (ascending). ``adj_off`` (n + 1), ``adj`` (2 x pairs)."""
    f = pairs.shape[0]
    for a in range(n + 1):
        adj_off[a] = 0
    for k in range(f):
        adj_off[pairs[k][0] + 1] += 1
        adj_off[pairs[k][1] + 1] += 1
    for a in range(n):
        adj_off[a + 1] += adj_off[a]
    for k in range(f):
        for e in range(2):
            a = pairs[k][e]
            adj[adj_off[a]] = k
            adj_off[a] += 1
    for a in range(n, 0, -1):  # each offset now ends its ball's list: shift back to the starts
        adj_off[a] = adj_off[a - 1]
    adj_off[0] = 0


@wp.kernel
def separate_gauss_seidel(
    pairs: wp.array(dtype=wp.vec2i),
    r: wp.array(dtype=wp.float64),
    r32: wp.array(dtype=float),
    inv_mass: wp.array(dtype=wp.float64),
    x_prev: wp.array(dtype=wp.vec3),
    b: Boundaries,
    use_walls: int,
    tol: wp.float64,
    gap: wp.float64,
    omega: wp.float64,
    max_iter: int,
    shock_sweeps: int,
    up: wp.vec3d,
    reach: float,
    x: wp.array(dtype=wp.vec3d),
    pinned: wp.array(dtype=int),
    touched: wp.array(dtype=int),
    x_ref: wp.array(dtype=wp.vec3d),
    clear: wp.array(dtype=wp.float64),
    adj_off: wp.array(dtype=int),
    adj: wp.array(dtype=int),
    dirty: wp.array(dtype=int),
    result: wp.array(dtype=int),
):
    """Step 4b, launched with ``dim=1``: projected Gauss-Seidel push-apart over all ``pairs``.

    A sweep visits the pairs in order; a pair overlapping by more than ``tol`` at float32 positions
    is pushed to ``gap`` apart along its normal (times ``omega``), inverse-mass weighted; ``pinned``
    balls do not move unless both are pinned (then they split it). During the first
    ``shock_sweeps`` sweeps the lower ball of a pair (along ``up``) holds still and the upper one
    takes the whole push (shock propagation: a resting heap is lifted bottom-up in one sweep). With
    ``use_walls`` every ball is first put inside the walls, then every ball a push moves is put back
    inside them at once (:func:`collide_particle` sweeping from ``x_prev``, skipped while the ball is
    within the clearance ``wall_clearance`` measured at the sweep start); when the walls move one
    ball of the pair the other takes the rest of the push (up to 4 times). Sweeps repeat until one
    changes nothing (then every pair is certified at the final positions) or ``max_iter`` ran.
    A sweep tests only the pairs with a ball moved since their last test (``dirty``): a pair
    whose balls stayed put since it was found apart is apart still, so the result is that of
    testing every pair every sweep (the late sweeps of a settling heap move few balls).
    ``x_ref``, ``clear`` (n), ``adj_off`` (n + 1), ``adj`` (2 f) and ``dirty`` (f + ceil(f / 64):
    a flag per pair, then per block of 64 pairs) are scratch.

    ``result`` (4): wall evaluations, pushes, sweeps that moved a ball, 1 if converged.
    """
    n = x.shape[0]
    f = pairs.shape[0]
    zero = wp.float64(0.0)
    one = wp.float64(1.0)
    if use_walls != 0:
        for a in range(n):
            clear[a] = wp.float64(-1.0)
            xa, moved = wall_project(x[a], a, x_prev, r32, b, x_ref, clear, result)
            if moved != 0:
                x[a] = xa
            x_ref[a] = xa
            # 1% and an absolute 1e-9 m below the clearance: float32 rounding of the walls
            c = wp.float64(wall_clearance(wp.vec3(xa), r32[a], b, reach))
            clear[a] = c * wp.float64(0.99) - wp.float64(1.0e-9)
    index_pairs_by_ball(pairs, n, adj_off, adj)
    nblk = (f + 63) / 64
    for k in range(f + nblk):
        dirty[k] = 1  # every pair (and block) to test in the first sweep
    it = int(0)  # noqa: UP018 (a dynamic Warp variable)
    conv = int(0)  # noqa: UP018 (a dynamic Warp variable)
    while it < max_iter:
        nact = int(0)  # noqa: UP018 (a dynamic Warp variable)
        for blk in range(nblk):
            # blocks of 64 pairs with no pair to test are skipped whole
            if dirty[f + blk] == 0:
                continue
            dirty[f + blk] = 0
            for k in range(blk * 64, wp.min(f, blk * 64 + 64)):
                if dirty[k] == 0:
                    continue
                dirty[k] = 0
                i = pairs[k][0]
                j = pairs[k][1]
                xi = x[i]
                xj = x[j]
                rs = r[i] + r[j]
                if rs - wp.length(round32(xi) - round32(xj)) > tol:
                    nact += 1
                    result[1] += 1
                    touched[k] = 1
                    q = xi - xj
                    nrm = pair_normal(q)
                    depth = wp.max(rs - wp.length(q), zero) + gap
                    wi = inv_mass[i]
                    wj = inv_mass[j]
                    if pinned[i] != 0:
                        wi = zero
                    if pinned[j] != 0:
                        wj = zero
                    if wi + wj <= zero:
                        wi = one
                        wj = one
                    if it < shock_sweeps:
                        # shock propagation: the lower ball (along ``up``) holds, the upper one moves
                        hi = wp.dot(xi, up)
                        hj = wp.dot(xj, up)
                        if hi < hj and wj > zero:
                            wi = zero
                        elif hj < hi and wi > zero:
                            wj = zero
                    s = omega * depth / (wi + wj)
                    xi = xi + nrm * (s * wi)
                    xj = xj - nrm * (s * wj)
                    if use_walls != 0:
                        # a wall that pushes one ball back makes the other take the rest at once
                        for _try in range(4):
                            mi = int(0)  # noqa: UP018 (a dynamic Warp variable)
                            mj = int(0)  # noqa: UP018 (a dynamic Warp variable)
                            if wi > zero:
                                xi, mi = wall_project(xi, i, x_prev, r32, b, x_ref, clear, result)
                            if wj > zero:
                                xj, mj = wall_project(xj, j, x_prev, r32, b, x_ref, clear, result)
                            if mi + mj == 0:
                                break
                            q = xi - xj
                            left = rs - wp.length(q)
                            if left + gap <= zero:
                                break
                            nrm = pair_normal(q)
                            if mi != 0 and mj == 0:
                                wi = zero
                                wj = one
                            elif mj != 0 and mi == 0:
                                wi = one
                                wj = zero
                            s = (left + gap) / (wi + wj)
                            xi = xi + nrm * (s * wi)
                            xj = xj - nrm * (s * wj)
                    x[i] = xi
                    x[j] = xj
                    # every pair of the two balls is tested again (this one too; later ones this sweep)
                    for q in range(adj_off[i], adj_off[i + 1]):
                        dirty[adj[q]] = 1
                        dirty[f + adj[q] / 64] = 1
                    for q in range(adj_off[j], adj_off[j + 1]):
                        dirty[adj[q]] = 1
                        dirty[f + adj[q] / 64] = 1
        if nact == 0:
            conv = 1
            break
        it += 1
    result[2] = it
    result[3] = conv


@wp.func
def touches_wall(x: wp.vec3d, r: float, b: Boundaries, margin: float) -> int:
    """1 if a wall of ``b`` is within ``margin`` [m] of the surface of the ball at ``x``."""
    x32 = wp.vec3(x)
    xn, vn = collide_particle(x32, wp.vec3(0.0), x32, r + margin, b)
    if xn == x32:
        return 0
    return 1


@wp.func
def wall_contact_velocity(x: wp.vec3d, v: wp.vec3d, r: float, b: Boundaries, margin: float):
    """(``v`` after the walls within ``margin`` of the ball at ``x``, 1 if they changed it else 0).

    The walls' restitution, friction and resting threshold (:func:`kernels.collide.reflect_velocity`);
    the position is not changed.
    """
    x32 = wp.vec3(x)
    v32 = wp.vec3(v)
    xn, vn = collide_particle(x32, v32, x32, r + margin, b)
    if vn == v32:
        return v, 0
    return wp.vec3d(vn), 1


@wp.kernel
def contact_impulses_gauss_seidel(
    pairs: wp.array(dtype=wp.vec2i),
    x: wp.array(dtype=wp.vec3d),
    inv_mass: wp.array(dtype=wp.float64),
    restitution: wp.float64,
    friction: wp.float64,
    rest_speed: wp.array(dtype=wp.float64),
    passes: int,
    b: Boundaries,
    use_walls: int,
    r32: wp.array(dtype=float),
    margin: float,
    on_wall: wp.array(dtype=int),
    v: wp.array(dtype=wp.vec3d),
):
    """Step 4c, launched with ``dim=1``: sequential impulses over the contact ``pairs`` and the walls.

    Each approaching pair (relative normal velocity ``v_n < 0``) gets equal and opposite impulses
    that set ``v_n`` to ``-e v_n`` and reduce the tangential slip by at most ``mu`` times the normal
    impulse, never reversing it (Coulomb): momentum is conserved and no contact adds energy.
    A resting contact, ``|v_n|`` below the larger ``rest_speed`` (n) of its balls (the speed the
    step's forces gave them), gets ``e = 0``: it only stops the approach.
    With ``use_walls`` each sweep first reflects the velocity of every ball within ``margin`` of a
    wall (``on_wall``, scratch (n), found once) off that wall, so a pile standing on the floor is
    stopped by it at the velocity level too (else its balls keep the speed gravity gave them while
    the separation lifts them back: energy from nothing). Up to ``passes`` sweeps, until none approaches.
    """
    f = pairs.shape[0]
    n = v.shape[0]
    zero = wp.float64(0.0)
    if use_walls != 0:
        for a in range(n):
            on_wall[a] = touches_wall(x[a], r32[a], b, margin)
    for _pass in range(passes):
        napp = int(0)  # noqa: UP018 (a dynamic Warp variable)
        if use_walls != 0:
            for a in range(n):
                if on_wall[a] != 0:
                    ba = b
                    ba.rest_speed = float(rest_speed[a])
                    va, hit = wall_contact_velocity(x[a], v[a], r32[a], ba, margin)
                    if hit != 0:
                        napp += 1
                        v[a] = va
        for k in range(f):
            i = pairs[k][0]
            j = pairs[k][1]
            nrm = pair_normal(x[i] - x[j])
            vr = v[i] - v[j]
            vn = wp.dot(vr, nrm)
            if vn < zero:
                napp += 1
                ws = inv_mass[i] + inv_mass[j]
                e = restitution
                if -vn < wp.max(rest_speed[i], rest_speed[j]):
                    e = zero  # resting contact: no bounce
                jn = -(wp.float64(1.0) + e) * vn / ws
                vt = vr - nrm * vn
                vtl = wp.length(vt)
                imp = nrm * jn
                if vtl > zero:
                    jt = wp.min(friction * jn, vtl / ws)
                    imp = imp - vt * (jt / vtl)
                v[i] = v[i] + imp * inv_mass[i]
                v[j] = v[j] - imp * inv_mass[j]
        if napp == 0:
            break
