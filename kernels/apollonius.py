"""Tangent spheres of balls, trisector edges and edge tracing for the Voronoi diagram of balls.

Geometry (float64 throughout; d(p, ball m) = |p - c_m| - r_m):

A sphere of centre p and signed radius t is *tangent* to ball m when |p - c_m| = r_m + t.
For three balls a, b, c subtracting the tangency equations leaves two linear equations, so
the tangent centres are ``p = o + t*q1 + mu*nh`` where ``nh`` is the unit normal of the plane of
the three centres, ``o + t*q1`` is the in-plane part and ``mu`` the signed distance from that plane;
the first equation becomes ``g(t) = alpha*t^2 + 2*beta*t + gamma = mu^2``. This curve -- the
*trisector* of (a, b, c), a Voronoi edge where it is empty -- is a planar conic:

- ``alpha >= 0``: one open branch (hyperbola or parabola), parameterised monotonically by ``mu``;
  its radius t is smallest at mu = 0 and grows with |mu|.
- ``alpha < 0``: a closed ellipse, parameterised by the angle
  ``theta = atan2(mu / sqrt(gmax), (t - tc) / sqrt(gmax / -alpha))``.

A fourth ball e meets the trisector where a linear equation in (t, mu) holds, so a quadruple has
0, 1 or 2 tangent spheres (:func:`trisector_cut`). Tracing an edge from a vertex means sliding the
tangent sphere along the trisector until it first touches another ball: the smallest positive
parameter step over all candidates. The candidates are gathered from a grid of the ball
centres (:class:`BallGrid`) in a ball around c_a whose radius certifies the result: every sphere on
the traced arc is tangent to ball a and has radius at most ``tmax``, so any ball e that can enter
one satisfies ``|c_e - c_a| < r_a + r_e + 2*tmax``; the search radius grows until it covers that
bound for the arc actually found (see :func:`trace_edge`).
"""

from __future__ import annotations

import warp as wp

# forward-only kernels: no adjoint code (smaller, faster CPU builds)
wp.set_module_options({"enable_backward": False})

F64_INF = wp.constant(wp.float64(1.0e300))
TWO_PI = wp.constant(wp.float64(6.283185307179586))
#: empty spheres larger than FAR_FACTOR x the extent of the balls count as at infinity
FAR_FACTOR = wp.constant(wp.float64(1.0e4))
# growth of the next segment while climbing a big open arc with nothing met (towards infinity:
# an unbounded edge's segments below the tail; 4 instead of 2: -25% of their rounds, the solves
# are the same)
GROW_UP = wp.constant(wp.float64(4.0))

# kinds of a trisector
# a fixed direction, generic for axis-aligned input, that orders two roots of one radius
ROOT_AXIS = wp.constant(wp.vec3d(0.3129, 0.5063, 0.8036))
TRI_NONE = wp.constant(0)
TRI_OPEN = wp.constant(1)
TRI_ELLIPSE = wp.constant(2)


@wp.struct
class Trisector:
    """The curve of centres of spheres tangent to three balls (see module docstring)."""

    o: wp.vec3d  # centre of the in-plane family at t = 0 [length]
    q1: wp.vec3d  # derivative of the in-plane centre with respect to t [1]
    nh: wp.vec3d  # unit normal of the plane of the three centres
    alpha: wp.float64
    beta: wp.float64
    gamma: wp.float64
    tmin: wp.float64  # smallest admissible radius: -min(r_a, r_b, r_c)
    scale: wp.float64  # length scale of the triple (for relative tolerances)
    tc: wp.float64  # ellipse: centre value of t
    at: wp.float64  # ellipse: half range of t
    mu_ax: wp.float64  # ellipse: half range of mu
    kind: int
    pb: wp.vec3d  # centres and radii of the triple's second and third balls (the first is the
    pc: wp.vec3d  # caller's A): the base of a cut with a fourth ball (:func:`tangent_to_fourth`)
    rb: wp.float64
    rc: wp.float64


@wp.struct
class BallGrid:
    """Grid over the ball centres, cell lists in CSR form.

    Cells are ``h`` wide from ``lower`` when ``uniform`` is 1. Otherwise (``uniform`` 0: the
    centres leave gaps wider than a few cells along an axis, as two clusters far apart do) the
    cells along each axis are ``h`` wide inside the occupied stretches, and each gap between two
    stretches is one empty cell: ``bounds`` holds the cells' lower bounds relative to ``lower``
    and the last upper bound, for x (nx + 1 values), then y (ny + 1), then z (nz + 1)
    (:func:`cell_coord`, :func:`cell_bound`). The cells then stay about as wide as the ball
    spacing inside the clusters, so a query scans only the balls near it.

    ``cell_start`` has ``nx*ny*nz + 1`` entries; balls of cell c are
    ``cell_balls[cell_start[c]:cell_start[c+1]]``, and ``cell_spheres`` holds their (centre, radius)
    in the same slots (one contiguous load per ball in the hot loops). ``cell_lo/cell_hi[c]``: the bounding box of
    those balls (centres +- radii; lo > hi for an empty cell); ``block_lo/block_hi`` the same for
    the blocks of 4 x 4 x 4 cells (block (ib, jb, kb) at ``(kb * nby + jb) * nbx + ib``, nbx =
    ceil(nx / 4)), and ``sub_lo/sub_hi`` for the sub-blocks of 2 x 2 x 2 cells (indexed alike,
    nsx = ceil(nx / 2)). The distance from a point to a cell's ball box bounds the distance to each of
    its balls from below (|P - c_x| - r_x >= that distance), without the radius slack of the
    centre box: used where that slack is the whole signal (the walk at infinity under a flat bed).

    ``flat_lo[a]`` / ``flat_hi[a]``: where many balls touch one plane normal to axis a on the low
    (high) side of the set -- a bed resting on a floor or against a wall -- that plane's
    coordinate, else -inf (+inf). Only a cost hint for the tracing (an edge climbing past that
    plane with nothing met is tested for its tail to infinity at once, :func:`trace_edge`)."""

    lower: wp.vec3d
    h: wp.float64
    nx: int
    ny: int
    nz: int
    uniform: int
    bounds: wp.array(dtype=wp.float64)
    cell_start: wp.array(dtype=int)
    cell_balls: wp.array(dtype=int)
    cell_spheres: wp.array(dtype=wp.vec4d)
    cell_lo: wp.array(dtype=wp.vec3d)
    cell_hi: wp.array(dtype=wp.vec3d)
    block_lo: wp.array(dtype=wp.vec3d)
    block_hi: wp.array(dtype=wp.vec3d)
    sub_lo: wp.array(dtype=wp.vec3d)
    sub_hi: wp.array(dtype=wp.vec3d)
    flat_lo: wp.vec3d
    flat_hi: wp.vec3d


@wp.func
def make_trisector(
    A: wp.vec3d, ra: wp.float64, B: wp.vec3d, rb: wp.float64, C: wp.vec3d, rc: wp.float64
) -> Trisector:
    tri = Trisector()
    zero = wp.float64(0.0)
    half = wp.float64(0.5)
    one = wp.float64(1.0)
    tri.kind = TRI_NONE
    tri.tmin = -wp.min(ra, wp.min(rb, rc))
    Bp = B - A
    Cp = C - A
    n = wp.cross(Bp, Cp)
    nn = wp.dot(n, n)
    BB = wp.dot(Bp, Bp)
    CC = wp.dot(Cp, Cp)
    BC = wp.dot(Bp, Cp)
    tri.scale = wp.sqrt(wp.max(BB, CC)) + ra + rb + rc
    tri.pb = B
    tri.pc = C
    tri.rb = rb
    tri.rc = rc
    if nn <= wp.float64(1.0e-24) * BB * CC:
        return tri
    tri.nh = n / wp.sqrt(nn)
    # the in-plane solve from the corner of the largest angle: from a corner of a thin triangle
    # (B and C close together, A far away: two clusters of balls) the two sides are nearly
    # parallel and the solve loses ~(|AB| / |BC|)^2 in precision (a sphere of 1e4 tangent to
    # three balls 1e4 apart lost 5 digits and traces missed balls). The curve does not depend on
    # the corner (o, q1, nh are geometric; the cyclic order keeps the normal's sign)
    X = A
    rx = ra
    Y = B
    ry = rb
    Z = C
    rz = rc
    BCv = C - B
    DD = wp.dot(BCv, BCv)
    if wp.float64(16.0) * DD < wp.max(BB, CC):
        if BB >= CC:  # the angle at C is the largest: (C, A, B)
            X = C
            rx = rc
            Y = A
            ry = ra
            Z = B
            rz = rb
        else:  # at B: (B, C, A)
            X = B
            rx = rb
            Y = C
            ry = rc
            Z = A
            rz = ra
        Bp = Y - X
        Cp = Z - X
        nn = wp.dot(wp.cross(Bp, Cp), wp.cross(Bp, Cp))
        BB = wp.dot(Bp, Bp)
        CC = wp.dot(Cp, Cp)
        BC = wp.dot(Bp, Cp)
    hB = half * (BB - ry * ry + rx * rx)
    hC = half * (CC - rz * rz + rx * rx)
    dB = ry - rx
    dC = rz - rx
    x0 = (CC * hB - BC * hC) / nn
    y0 = (BB * hC - BC * hB) / nn
    x1 = -(CC * dB - BC * dC) / nn
    y1 = -(BB * dC - BC * dB) / nn
    q0 = x0 * Bp + y0 * Cp
    q1 = x1 * Bp + y1 * Cp
    tri.o = X + q0
    tri.q1 = q1
    alpha = one - wp.dot(q1, q1)
    beta = rx - wp.dot(q0, q1)
    gamma = rx * rx - wp.dot(q0, q0)
    tri.alpha = alpha
    tri.beta = beta
    tri.gamma = gamma
    if alpha >= zero:
        tri.kind = TRI_OPEN
    else:
        gmax = gamma - beta * beta / alpha
        if gmax <= zero:
            return tri
        tri.tc = -beta / alpha
        tri.at = wp.sqrt(gmax / (-alpha))
        tri.mu_ax = wp.sqrt(gmax)
        # the whole ellipse must have admissible radii (t >= -min r); otherwise no trisector
        if tri.tc - tri.at < tri.tmin - wp.float64(1.0e-12) * (tri.scale + wp.abs(tri.tmin)):
            return tri
        tri.kind = TRI_ELLIPSE
    return tri


@wp.func
def trisector_point(tri: Trisector, t: wp.float64, mu: wp.float64) -> wp.vec3d:
    return tri.o + t * tri.q1 + mu * tri.nh


@wp.func
def trisector_param(tri: Trisector, t: wp.float64, mu: wp.float64) -> wp.float64:
    """Curve parameter: mu on an open branch, the angle theta on an ellipse."""
    if tri.kind == TRI_ELLIPSE:
        return wp.atan2(mu / tri.mu_ax, (t - tri.tc) / tri.at)
    return mu


@wp.func
def trisector_t_at(tri: Trisector, s: wp.float64) -> wp.float64:
    """Radius t at curve parameter s."""
    if tri.kind == TRI_ELLIPSE:
        return tri.tc + tri.at * wp.cos(s)
    # larger root of alpha t^2 + 2 beta t + gamma - s^2 = 0
    d = wp.max(tri.beta * tri.beta - tri.alpha * (tri.gamma - s * s), wp.float64(0.0))
    sd = wp.sqrt(d)
    if tri.alpha > wp.float64(1.0e-3):
        return (-tri.beta + sd) / tri.alpha
    return (s * s - tri.gamma) / (tri.beta + sd)


@wp.func
def trisector_mu_at(tri: Trisector, s: wp.float64) -> wp.float64:
    if tri.kind == TRI_ELLIPSE:
        return tri.mu_ax * wp.sin(s)
    return s


@wp.func
def trisector_tangent(tri: Trisector, t: wp.float64, mu: wp.float64) -> wp.vec3d:
    """Direction of increasing curve parameter at (t, mu), up to a positive factor."""
    v = mu * tri.q1 + (tri.alpha * t + tri.beta) * tri.nh
    if tri.kind == TRI_ELLIPSE:
        return -v
    return v


@wp.func
def root_admissible(tri: Trisector, t: wp.float64, rmin4: wp.float64) -> bool:
    one = wp.float64(1.0)
    if t + rmin4 < -wp.float64(1.0e-12) * (tri.scale + wp.abs(t)):
        return False
    if tri.kind == TRI_OPEN:
        # the other branch of the squared equation has alpha t + beta < 0
        if tri.alpha * t + tri.beta < -wp.float64(1.0e-9) * (tri.scale + wp.abs(tri.beta)):
            return False
    return True


@wp.func
def polish_cut(
    tri: Trisector, m0: wp.float64, m1: wp.float64, k: wp.float64, t: wp.float64, mu: wp.float64
) -> wp.vec2d:
    """Newton steps (up to 8, while the residual falls) on ``mu^2 = alpha t^2 + 2 beta t + gamma``,
    ``m0 - t m1 - mu k = 0``.

    When the fourth centre is nearly in the plane of the three (small k), t is a near-double root
    of the quadratic (accurate to ~sqrt(eps)) and mu = (m0 - t m1) / k amplifies that error; the
    2 x 2 system itself is well conditioned there (its two roots lie far apart in mu), so Newton
    restores full precision. A step is taken only when it lowers the residual."""
    two = wp.float64(2.0)
    for _ in range(8):
        f1 = mu * mu - ((tri.alpha * t + two * tri.beta) * t + tri.gamma)
        f2 = m0 - t * m1 - mu * k
        det = two * ((tri.alpha * t + tri.beta) * k + mu * m1)
        if det == wp.float64(0.0):
            break
        tn = t + (k * f1 + two * mu * f2) / det
        mn = mu + (two * (tri.alpha * t + tri.beta) * f2 - m1 * f1) / det
        g1 = mn * mn - ((tri.alpha * tn + two * tri.beta) * tn + tri.gamma)
        g2 = m0 - tn * m1 - mn * k
        if not (wp.abs(g1) + wp.abs(g2) < wp.abs(f1) + wp.abs(f2)):
            break
        t = tn
        mu = mn
    return wp.vec2d(t, mu)


@wp.func
def trisector_cut(
    tri: Trisector, m0: wp.float64, m1: wp.float64, k: wp.float64, kscale: wp.float64
) -> wp.vec4d:
    """Points of the trisector where ``m0 - t*m1 - mu*k = 0``.

    Returns (t1, mu1, t2, mu2); a missing root has t = +inf. ``kscale`` is the length that makes
    k dimensionless (|k| below 1e-12*kscale is treated as exactly 0: two roots mirrored in the
    centres' plane).
    """
    inf = F64_INF
    zero = wp.float64(0.0)
    res = wp.vec4d(inf, zero, inf, zero)
    if wp.abs(k) <= wp.float64(1.0e-9) * kscale:
        # the cutting plane (nearly) perpendicular to the centres' plane: the mirrored pair (t0,
        # +-sqrt(g)) of the plane's t. Exactly (|k| <= 1e-12) it is the answer. Nearly (|k| <=
        # 1e-9) the quadratic's two roots are a near-double root in t and mu = (m0 - t m1) / k is
        # noise; a slide over the face of two floor balls past a third (k = 1.2e-12) lost the root
        # ahead (a packing of balls on a floor got a vertex that was a ball), so Newton starts from
        # the pair. (From 1e-6 it took the roots of a cubic lattice jittered by 1e-6 wrongly: the
        # quadratic and Newton are right there.)
        exact = wp.abs(k) <= wp.float64(1.0e-12) * kscale
        t0 = zero
        g = -wp.float64(1.0)
        if m1 != zero:
            t0 = m0 / m1
            g = tri.alpha * t0 * t0 + wp.float64(2.0) * tri.beta * t0 + tri.gamma
        if exact:
            if m1 == zero or g < zero:
                return res
            sg = wp.sqrt(g)
            return wp.vec4d(t0, sg, t0, -sg)
        if g > zero:
            sg = wp.sqrt(g)
            ra_ = polish_cut(tri, m0, m1, k, t0, sg)
            rb_ = polish_cut(tri, m0, m1, k, t0, -sg)
            return wp.vec4d(ra_[0], ra_[1], rb_[0], rb_[1])
    k2 = k * k
    a2 = m1 * m1 - k2 * tri.alpha
    a1 = -wp.float64(2.0) * (m0 * m1 + k2 * tri.beta)
    a0 = m0 * m0 - k2 * tri.gamma
    # the terms a2 t^2, a1 t, a0 compared at t ~ the triple's length scale (the coefficients alone
    # have different dimensions: comparing them made the linear case depend on the input's units,
    # and balls scaled by 1e5 lost roots)
    L = tri.scale
    a2L = wp.abs(a2) * L * L
    scale = wp.max(a2L, wp.max(wp.abs(a1) * L, wp.abs(a0)))
    if scale == zero:
        return res
    ta = inf
    tb = inf
    if a2L <= wp.float64(1.0e-14) * scale:
        if a1 != zero:
            ta = -a0 / a1
    else:
        disc = a1 * a1 - wp.float64(4.0) * a2 * a0
        if disc < zero:
            if disc < -wp.float64(1.0e-12) * a1 * a1:
                return res
            disc = zero
        sd = wp.sqrt(disc)
        qq = wp.float64(-0.5) * (a1 + wp.sign(a1) * sd)
        if a1 == zero:
            qq = wp.float64(-0.5) * sd
        if qq != zero:
            ta = qq / a2
            tb = a0 / qq
        else:
            ta = zero
            tb = zero
    mua = zero
    mub = zero
    if ta != inf:
        ra_ = polish_cut(tri, m0, m1, k, ta, (m0 - ta * m1) / k)
        ta = ra_[0]
        mua = ra_[1]
    if tb != inf:
        rb_ = polish_cut(tri, m0, m1, k, tb, (m0 - tb * m1) / k)
        tb = rb_[0]
        mub = rb_[1]
    return wp.vec4d(ta, mua, tb, mub)


@wp.func
def tangent_to_fourth(
    tri: Trisector, A: wp.vec3d, ra: wp.float64, E: wp.vec3d, re: wp.float64
) -> wp.vec4d:
    """Tangent spheres of the trisector's three balls and ball (E, re): (t1, mu1, t2, mu2).

    The cut is the difference of the tangency equations of E and one ball X of the three: A
    unless another one is much nearer to E (from a far X the equation is a small difference of
    large terms: two clusters of balls)."""
    X = A
    rx = ra
    Ep = E - A
    EE = wp.dot(Ep, Ep)
    Eb = E - tri.pb
    Ec = E - tri.pc
    Ebb = wp.dot(Eb, Eb)
    Ecc = wp.dot(Ec, Ec)
    if wp.float64(16.0) * wp.min(Ebb, Ecc) < EE:
        if Ebb <= Ecc:
            X = tri.pb
            rx = tri.rb
            Ep = Eb
            EE = Ebb
        else:
            X = tri.pc
            rx = tri.rc
            Ep = Ec
            EE = Ecc
    hE = wp.float64(0.5) * (EE - re * re + rx * rx)
    dE = re - rx
    q0 = tri.o - X
    m0 = hE - wp.dot(Ep, q0)
    m1 = dE + wp.dot(Ep, tri.q1)
    k = wp.dot(Ep, tri.nh)
    return trisector_cut(tri, m0, m1, k, wp.sqrt(EE) + wp.float64(1.0e-300))


@wp.func
def axis_cells(g: BallGrid, axis: int) -> wp.vec2i:
    """(cells along ``axis``, offset of that axis's bounds in ``g.bounds``)."""
    if axis == 1:
        return wp.vec2i(g.ny, g.nx + 1)
    if axis == 2:
        return wp.vec2i(g.nz, g.nx + g.ny + 2)
    return wp.vec2i(g.nx, 0)


@wp.func
def cell_coord(g: BallGrid, x: wp.float64, axis: int) -> int:
    """The cell index along ``axis`` (0, 1, 2) of the coordinate x relative to ``g.lower``,
    clamped to the grid: floor(x / h) on a uniform grid, else the last cell whose lower bound
    (``g.bounds``) is <= x."""
    na = axis_cells(g, axis)
    n = na[0]
    off = na[1]
    if g.uniform != 0:
        c = int(wp.floor(x / g.h))
        return wp.clamp(c, 0, n - 1)
    lo = int(0)
    hi = n - 1
    while lo < hi:
        mid = (lo + hi + 1) / 2
        if g.bounds[off + mid] <= x:
            lo = mid
        else:
            hi = mid - 1
    return lo


@wp.func
def cells_of(g: BallGrid, x: wp.vec3d) -> wp.vec3i:
    """The cell coordinates (:func:`cell_coord`) of the point x relative to ``g.lower``."""
    return wp.vec3i(cell_coord(g, x[0], 0), cell_coord(g, x[1], 1), cell_coord(g, x[2], 2))


@wp.func
def cell_bound(g: BallGrid, i: int, axis: int) -> wp.float64:
    """Absolute coordinate of the lower bound of cell i along ``axis`` (i = n: the upper bound of
    the last cell)."""
    if g.uniform != 0:
        return g.lower[axis] + wp.float64(i) * g.h
    return g.lower[axis] + g.bounds[axis_cells(g, axis)[1] + i]


@wp.func
def box_dist2(lo: wp.vec3d, hi: wp.vec3d, p: wp.vec3d) -> wp.float64:
    """Squared distance from p to the box [lo, hi]."""
    zero = wp.float64(0.0)
    dx = wp.max(wp.max(lo[0] - p[0], p[0] - hi[0]), zero)
    dy = wp.max(wp.max(lo[1] - p[1], p[1] - hi[1]), zero)
    dz = wp.max(wp.max(lo[2] - p[2], p[2] - hi[2]), zero)
    return dx * dx + dy * dy + dz * dz


@wp.func
def ball_lo(S: wp.vec4d) -> wp.vec3d:
    return wp.vec3d(S[0] - S[3], S[1] - S[3], S[2] - S[3])


@wp.func
def ball_hi(S: wp.vec4d) -> wp.vec3d:
    return wp.vec3d(S[0] + S[3], S[1] + S[3], S[2] + S[3])


@wp.func
def cell_near(lo: wp.vec3d, hi: wp.vec3d, S: wp.vec4d, rmax: wp.float64) -> bool:
    l = S[3] + rmax
    return box_dist2(lo, hi, wp.vec3d(S[0], S[1], S[2])) <= l * l


@wp.func
def in_ball(S: wp.vec4d, E: wp.vec3d, re: wp.float64) -> bool:
    d = E - wp.vec3d(S[0], S[1], S[2])
    l = S[3] + re
    return wp.dot(d, d) < l * l


@wp.func
def union_bound(S0: wp.vec4d, S1: wp.vec4d, S2: wp.vec4d, S3: wp.vec4d) -> wp.vec4d:
    """A ball containing the balls S0..S3 (centre their mean, inflated by 1e-12 for round-off)."""
    c0 = wp.vec3d(S0[0], S0[1], S0[2])
    c1 = wp.vec3d(S1[0], S1[1], S1[2])
    c2 = wp.vec3d(S2[0], S2[1], S2[2])
    c3 = wp.vec3d(S3[0], S3[1], S3[2])
    c = wp.float64(0.25) * (c0 + c1 + c2 + c3)
    rr = wp.max(wp.max(wp.length(c0 - c) + S0[3], wp.length(c1 - c) + S1[3]),
                wp.max(wp.length(c2 - c) + S2[3], wp.length(c3 - c) + S3[3]))
    return wp.vec4d(c[0], c[1], c[2], rr * wp.float64(1.0 + 1.0e-12))


@wp.func
def inflate(P: wp.vec4d, rmax: wp.float64) -> wp.vec4d:
    return wp.vec4d(P[0], P[1], P[2], P[3] * wp.float64(1.0 + 1.0e-9) + wp.float64(1.0e-9) * rmax)


@wp.func
def covered(P: wp.vec4d, S0: wp.vec4d, S1: wp.vec4d, S2: wp.vec4d, S3: wp.vec4d) -> bool:
    """Ball P inside one of the balls S0..S3."""
    pc = wp.vec3d(P[0], P[1], P[2])
    if wp.length(pc - wp.vec3d(S0[0], S0[1], S0[2])) + P[3] <= S0[3]:
        return True
    if wp.length(pc - wp.vec3d(S1[0], S1[1], S1[2])) + P[3] <= S1[3]:
        return True
    if wp.length(pc - wp.vec3d(S2[0], S2[1], S2[2])) + P[3] <= S2[3]:
        return True
    if wp.length(pc - wp.vec3d(S3[0], S3[1], S3[2])) + P[3] <= S3[3]:
        return True
    return False


@wp.func
def piece_ranges(
    tri: Trisector, s0: wp.float64, dir: wp.float64, delta: wp.float64, k: int,
    t0: wp.float64, mu0: wp.float64, t1: wp.float64, mu1: wp.float64,
) -> wp.vec4d:
    """Ranges (t_lo, t_hi, mu_lo, mu_hi) on piece k of 4 of the arc from s0, delta along dir."""
    q = wp.float64(0.25)
    sa = s0 + dir * delta * q * wp.float64(k)
    sb = s0 + dir * delta * q * wp.float64(k + 1)
    ta = trisector_t_at(tri, sa)
    ma = trisector_mu_at(tri, sa)
    tb = trisector_t_at(tri, sb)
    mb = trisector_mu_at(tri, sb)
    # exact end values where known
    if k == 0:
        ta = t0
        ma = mu0
    if k == 3:
        tb = t1
        mb = mu1
    return range_on_arc(tri, sa, dir, delta * q, ta, tb, ma, mb)


@wp.func
def arc_tangent_tm(tri: Trisector, t: wp.float64, mu: wp.float64) -> wp.vec2d:
    """Tangent of the trisector in the (t, mu) plane, towards increasing curve parameter."""
    if tri.kind == TRI_ELLIPSE:
        # t = tc + at cos(s), mu = mu_ax sin(s)
        return wp.vec2d(-tri.at * mu / tri.mu_ax, tri.mu_ax * (t - tri.tc) / tri.at)
    # open branch, s = mu: dt/dmu = mu / (alpha t + beta), alpha t + beta >= 0
    return wp.vec2d(mu, tri.alpha * t + tri.beta)


@wp.func
def cross2(u: wp.vec2d, v: wp.vec2d) -> wp.float64:
    return u[0] * v[1] - u[1] * v[0]


@wp.func
def piece_hull(
    tri: Trisector, s0: wp.float64, dir: wp.float64, delta: wp.float64, k: int,
    t0: wp.float64, mu0: wp.float64, t1: wp.float64, mu1: wp.float64, R: wp.vec4d,
) -> wp.mat44d:
    """Four points (t, mu) in columns 0, 1 whose convex hull contains piece k of the arc.

    A conic arc that turns by less than pi lies in the triangle of its end points and the
    intersection X of its end tangents (convexity is affine-invariant, so this holds in the
    (t, mu) plane). Far along an open branch the arc is nearly straight and the triangle is far
    thinner than the (t, mu) rectangle ``R``, which is the fallback when the tangents are nearly
    parallel or do not meet ahead, and whenever X falls outside ``R`` (a piece through an extreme
    of t or mu); otherwise the triangle lies inside the rectangle. The triangle is inflated by 1e-9 of the chord (X by 1e-9 of the
    chord away from it) to absorb round-off; its fourth row repeats X.
    """
    q = wp.float64(0.25)
    zero = wp.float64(0.0)
    sa = s0 + dir * delta * q * wp.float64(k)
    sb = s0 + dir * delta * q * wp.float64(k + 1)
    ta = trisector_t_at(tri, sa)
    ma = trisector_mu_at(tri, sa)
    tb = trisector_t_at(tri, sb)
    mb = trisector_mu_at(tri, sb)
    if k == 0:
        ta = t0
        ma = mu0
    if k == 3:
        tb = t1
        mb = mu1
    m = wp.mat44d()
    m[0] = wp.vec4d(R[0], R[2], zero, zero)
    m[1] = wp.vec4d(R[1], R[2], zero, zero)
    m[2] = wp.vec4d(R[0], R[3], zero, zero)
    m[3] = wp.vec4d(R[1], R[3], zero, zero)
    Ta = arc_tangent_tm(tri, ta, ma) * dir
    Tb = arc_tangent_tm(tri, tb, mb) * dir
    ch = wp.vec2d(tb - ta, mb - ma)
    L = wp.length(ch)
    if L <= zero:
        return m
    u = ch / L
    ca = wp.dot(u, Ta)
    cb = wp.dot(u, Tb)
    sa_ = cross2(u, Ta)
    sb_ = cross2(u, Tb)
    # a convex piece turning by less than pi: the end tangents lie on opposite sides of the chord
    if sa_ * sb_ > zero:
        return m
    tiny = wp.float64(1.0e-12)
    x = wp.float64(0.5) * L
    h = zero
    if ca > zero and cb > zero:
        # both tangents lean forward: X from the base angles (well conditioned when nearly straight)
        tan_a = wp.abs(sa_) / ca
        tan_b = wp.abs(sb_) / cb
        if tan_a > tiny and tan_b > tiny:
            x = L * tan_b / (tan_a + tan_b)
            h = x * tan_a
        elif tan_a > tiny or tan_b > tiny:
            return m
    else:
        # an obtuse base angle: intersect the tangent lines (the turn is far from 0 here)
        det = cross2(Ta, Tb)
        if wp.abs(det) <= wp.float64(1.0e-6) * wp.length(Ta) * wp.length(Tb):
            return m
        lam = cross2(ch, Tb) / det
        nu = cross2(ch, Ta) / det
        if lam < zero or nu > zero:
            return m
        Xv = lam * Ta
        x = wp.dot(Xv, u)
        h = wp.abs(cross2(u, Xv))
    if wp.float64(0.5) * L * h >= (R[1] - R[0]) * (R[3] - R[2]):
        return m  # through an extreme of t or mu: the rectangle is the smaller hull
    nrm = wp.vec2d(-u[1], u[0])
    if sa_ < zero:
        nrm = -nrm
    eps = wp.float64(1.0e-9) * L + wp.float64(1.0e-13) * (wp.abs(ta) + wp.abs(ma) + wp.abs(tb) + wp.abs(mb))
    Pa = wp.vec2d(ta, ma) - eps * (u + nrm)
    Pb = wp.vec2d(tb, mb) + eps * (u - nrm)
    X = wp.vec2d(ta, ma) + x * u + (h + eps) * nrm
    m[0] = wp.vec4d(Pa[0], Pa[1], zero, zero)
    m[1] = wp.vec4d(Pb[0], Pb[1], zero, zero)
    m[2] = wp.vec4d(X[0], X[1], zero, zero)
    m[3] = wp.vec4d(X[0], X[1], zero, zero)
    return m


@wp.func
def grid_box_lo(g: BallGrid, i: int, j: int, k: int, ball_lo: wp.array(dtype=wp.vec3d), idx: int) -> wp.vec3d:
    """Lower corner of a box holding every centre of the cells from (i, j, k) on: theirs, extended
    on the grid's boundary to ``ball_lo[idx]``, the lower corner of their balls' box (the grid may
    leave stray balls outside its box, :func:`vdswarp.voronoi._dense_box`; they sit in the boundary
    cells). +inf there (no balls) leaves the cells' corner."""
    x = cell_bound(g, i, 0)
    y = cell_bound(g, j, 1)
    z = cell_bound(g, k, 2)
    if i == 0 or j == 0 or k == 0:
        b = ball_lo[idx]
        if i == 0:
            x = wp.min(x, b[0])
        if j == 0:
            y = wp.min(y, b[1])
        if k == 0:
            z = wp.min(z, b[2])
    return wp.vec3d(x, y, z)


@wp.func
def grid_box_hi(g: BallGrid, i: int, j: int, k: int, ball_hi: wp.array(dtype=wp.vec3d), idx: int) -> wp.vec3d:
    """Upper corner of the box of :func:`grid_box_lo` for the cells up to (i, j, k)."""
    x = cell_bound(g, i + 1, 0)
    y = cell_bound(g, j + 1, 1)
    z = cell_bound(g, k + 1, 2)
    if i == g.nx - 1 or j == g.ny - 1 or k == g.nz - 1:
        b = ball_hi[idx]
        if i == g.nx - 1:
            x = wp.max(x, b[0])
        if j == g.ny - 1:
            y = wp.max(y, b[1])
        if k == g.nz - 1:
            z = wp.max(z, b[2])
    return wp.vec3d(x, y, z)


@wp.func
def cell_box_lo(g: BallGrid, ii: int, jj: int, kk: int) -> wp.vec3d:
    """Lower corner of a box holding every centre of cell (ii, jj, kk) (:func:`grid_box_lo`)."""
    return grid_box_lo(g, ii, jj, kk, g.cell_lo, (kk * g.ny + jj) * g.nx + ii)


@wp.func
def cell_box_hi(g: BallGrid, ii: int, jj: int, kk: int) -> wp.vec3d:
    return grid_box_hi(g, ii, jj, kk, g.cell_hi, (kk * g.ny + jj) * g.nx + ii)


@wp.struct
class TraceResult:
    nsolve: int  # tangent-sphere solves done (work counter)
    niter: int  # search rounds
    e: int  # ball met (-1: none)
    t: wp.float64
    mu: wp.float64
    delta: wp.float64  # parameter step from the start
    degenerate: int  # 1 when another ball is tangent at (numerically) the same point
    far: int  # 1 when an ellipse arc reached the far radius with no ball met (an unbounded end)
    verified: int  # verifying an expected end: 1 confirmed, 2 not (trace again without skipping)


@wp.func
def range_on_arc(
    tri: Trisector, s0: wp.float64, dir: wp.float64, delta: wp.float64, t0: wp.float64, t1: wp.float64,
    mu0: wp.float64, mu1: wp.float64,
) -> wp.vec4d:
    """(t_lo, t_hi, mu_lo, mu_hi): the ranges of radius and mu over the arc from s0, ``delta``
    along ``dir`` (the arc lies in the parallelogram o + [t range] q1 + [mu range] nh)."""
    tlo = wp.min(t0, t1)
    thi = wp.max(t0, t1)
    mlo = wp.min(mu0, mu1)
    mhi = wp.max(mu0, mu1)
    if tri.kind == TRI_ELLIPSE:
        for k in range(4):
            ang = wp.float64(k) * wp.float64(1.5707963267948966)
            u = dir * (ang - s0)
            u = u - TWO_PI * wp.floor(u / TWO_PI)
            if u <= delta:
                tt = tri.tc + tri.at * wp.cos(ang)
                mm = tri.mu_ax * wp.sin(ang)
                tlo = wp.min(tlo, tt)
                thi = wp.max(thi, tt)
                mlo = wp.min(mlo, mm)
                mhi = wp.max(mhi, mm)
    else:
        if mlo <= wp.float64(0.0) and mhi >= wp.float64(0.0):
            tlo = wp.min(tlo, trisector_t_at(tri, wp.float64(0.0)))
    return wp.vec4d(tlo, thi, mlo, mhi)


@wp.func
def arc_bound(tri: Trisector, rg: wp.vec4d) -> wp.vec4d:
    """Ball (centre xyz, radius) containing every tangent sphere of the arc with ranges ``rg``."""
    half = wp.float64(0.5)
    tm = half * (rg[0] + rg[1])
    mm = half * (rg[2] + rg[3])
    dt = half * (rg[1] - rg[0])
    dm = half * (rg[3] - rg[2])
    pc = tri.o + tm * tri.q1 + mm * tri.nh
    rc = wp.max(wp.length(dt * tri.q1 + dm * tri.nh), wp.length(dt * tri.q1 - dm * tri.nh))
    return wp.vec4d(pc[0], pc[1], pc[2], rc + rg[1])


@wp.func
def corner_table(tri: Trisector, A: wp.vec3d, ra: wp.float64, H: wp.mat44d) -> wp.mat44d:
    """Rows (x, y, z, t) of the corners (t, mu) of a piece's hull (see :func:`piece_hull`)."""
    m = wp.mat44d()
    for k in range(4):
        tc = H[k][0]
        mc = H[k][1]
        pc = trisector_point(tri, tc, mc)
        m[k] = wp.vec4d(pc[0], pc[1], pc[2], tc)
    return m


@wp.func
def corner_excess(A: wp.vec3d, ra: wp.float64, m: wp.mat44d) -> wp.vec4d:
    """|p_c - A|^2 - (ra + t_c)^2 of each corner (zero on the trisector itself)."""
    v = wp.vec4d()
    for k in range(4):
        pc = wp.vec3d(m[k][0], m[k][1], m[k][2])
        tc = m[k][3]
        dA = pc - A
        v[k] = wp.dot(dA, dA) - (ra + tc) * (ra + tc)
    return v


@wp.func
def corner_in(m: wp.mat44d, dl: wp.vec4d, E: wp.vec3d, re: wp.float64) -> bool:
    """True if ball (E, re) passes the corner test of a (t, mu) rectangle: the linear form
    L_E(t, mu) = |E - p|^2 - (re + t)^2 - (|p - A|^2 - (ra + t)^2), which equals the intrusion
    test |E - p|^2 - (re + t)^2 on the trisector, is negative at a corner (corners in ``m``,
    excesses in ``dl``, see :func:`corner_table`)."""
    for k in range(4):
        tc = m[k][3]
        dE = E - wp.vec3d(m[k][0], m[k][1], m[k][2])
        if wp.dot(dE, dE) < (re + tc) * (re + tc) + dl[k]:
            return True
    return False


@wp.func
def corner_cell(m: wp.mat44d, dl: wp.vec4d, lo: wp.vec3d, hi: wp.vec3d, rmax: wp.float64) -> bool:
    """Cell version of :func:`corner_in` for any ball radius in [0, rmax] and centre in [lo, hi]."""
    for k in range(4):
        tc = m[k][3]
        rr = wp.max(tc * tc, (rmax + tc) * (rmax + tc)) + dl[k]
        if rr > wp.float64(0.0) and box_dist2(lo, hi, wp.vec3d(m[k][0], m[k][1], m[k][2])) < rr:
            return True
    return False


@wp.func
def far_form_in(m: wp.mat44d, E: wp.vec3d, re: wp.float64, A: wp.vec3d, ra: wp.float64) -> bool:
    """:func:`corner_in` for corners of huge radius (the tail of an unbounded edge up to the far
    radius): the linear form written as (E - A).(E + A - 2p) - (re - ra)(re + ra + 2t), which
    keeps its digits where |E - p|^2 and (re + t)^2 cancel; a ball within 1e-12 (relative) of
    the boundary passes."""
    for k in range(4):
        pc = wp.vec3d(m[k][0], m[k][1], m[k][2])
        tc = m[k][3]
        u = E - A
        v = E + A - wp.float64(2.0) * pc
        w = re + ra + wp.float64(2.0) * tc
        L = wp.dot(u, v) - (re - ra) * w
        tol = wp.float64(1.0e-12) * (wp.length(u) + wp.abs(re - ra)) * (wp.length(v) + wp.abs(w))
        if L < tol:
            return True
    return False


@wp.func
def far_form_cell(m: wp.mat44d, lo: wp.vec3d, hi: wp.vec3d, A: wp.vec3d, ra: wp.float64, rmax: wp.float64) -> bool:
    """Cell version of :func:`far_form_in` (centre in [lo, hi], radius in [0, rmax], corner radii
    t > 0): the form is |E - p|^2 - |A - p|^2 - (re - ra)(re + ra + 2t), smallest at the box point
    nearest p and at re = rmax; a margin of 1e-12 of the squares covers their cancellation."""
    for k in range(4):
        pc = wp.vec3d(m[k][0], m[k][1], m[k][2])
        tc = m[k][3]
        dA = A - pc
        da2 = wp.dot(dA, dA)
        L = box_dist2(lo, hi, pc) - da2 - (rmax - ra) * (rmax + ra + wp.float64(2.0) * tc)
        tol = wp.float64(1.0e-12) * (da2 + (rmax + ra + tc) * (rmax + ra + tc))
        if L < tol:
            return True
    return False


@wp.func
def corner_ballbox(m: wp.mat44d, A: wp.vec3d, ra: wp.float64, blo: wp.vec3d, bhi: wp.vec3d, rmax: wp.float64) -> bool:
    """:func:`corner_cell` for the balls of a cell given their bounding box [blo, bhi] (centres
    +- radii, :class:`BallGrid`): with d the distance from a corner p to that box, each ball has
    |E - p| >= d + re, so the linear form is at least d^2 - t^2 - dl + 2 re (d - t) (re = 0 or
    rmax, whichever is smaller; p outside the box, so outside each ball). Unlike the centre box
    it has no slack of rmax in the normal direction: a cell of balls resting on a plane is cut by
    a huge sphere below it (a margin of 1e-12 of the squares covers their cancellation)."""
    for k in range(4):
        pc = wp.vec3d(m[k][0], m[k][1], m[k][2])
        tc = m[k][3]
        dA = pc - A
        da2 = wp.dot(dA, dA)
        d2 = box_dist2(blo, bhi, pc)
        if d2 <= wp.float64(0.0):
            return True  # p may lie inside a ball: |E - p| >= d + re need not hold
        d = wp.sqrt(d2)
        L = d2 - da2 + ra * ra + wp.float64(2.0) * ra * tc
        if d < tc:
            L = L + wp.float64(2.0) * rmax * (d - tc)
        if L < wp.float64(1.0e-12) * (da2 + d2 + (wp.abs(ra) + wp.abs(tc)) * (wp.abs(ra) + wp.abs(tc))):
            return True
    return False


@wp.func
def near_ballbox(blo: wp.vec3d, bhi: wp.vec3d, S: wp.vec4d) -> bool:
    """Can a ball with bounding box in [blo, bhi] meet the ball S? (its distance from S's centre
    is at least the box's)"""
    return box_dist2(blo, bhi, wp.vec3d(S[0], S[1], S[2])) <= S[3] * S[3]


@wp.func
def piece_cell(lo: wp.vec3d, hi: wp.vec3d, S: wp.vec4d, big: bool, M: wp.mat44d, Dl: wp.vec4d, rmax: wp.float64) -> bool:
    """One piece's cell test of :func:`region_bits`: near its bounding ball, and for a big piece
    the corner test."""
    if not cell_near(lo, hi, S, rmax):
        return False
    if not big:
        return True
    return corner_cell(M, Dl, lo, hi, rmax)


@wp.func
def region_bits(
    lo: wp.vec3d, hi: wp.vec3d, A: wp.vec3d, B: wp.vec3d, C: wp.vec3d,
    RA2: wp.float64, RB2: wp.float64, RC2: wp.float64,
    S0: wp.vec4d, S1: wp.vec4d, S2: wp.vec4d, S3: wp.vec4d,
    big0: bool, big1: bool, big2: bool, big3: bool,
    M0: wp.mat44d, M1: wp.mat44d, M2: wp.mat44d, M3: wp.mat44d,
    D0: wp.vec4d, D1: wp.vec4d, D2: wp.vec4d, D3: wp.vec4d,
    rmax: wp.float64, tail: bool, apex: wp.vec4d,
    n1: wp.vec3d, h1: wp.float64, k1s: wp.float64, n2: wp.vec3d, h2: wp.float64, k2s: wp.float64, ra: wp.float64,
) -> int:
    """Which search regions may hold a candidate centre in the box [lo, hi]: bit 1 the arc's
    pieces, bit 2 the tail wedge (see :func:`trace_edge`)."""
    zero = wp.float64(0.0)
    bits = int(0)
    # nested ifs, not and/or: Warp evaluates every operand of a boolean expression
    if box_dist2(lo, hi, A) <= RA2:
        if box_dist2(lo, hi, B) <= RB2:
            if box_dist2(lo, hi, C) <= RC2:
                if piece_cell(lo, hi, S0, big0, M0, D0, rmax):
                    bits = 1
                elif piece_cell(lo, hi, S1, big1, M1, D1, rmax):
                    bits = 1
                elif piece_cell(lo, hi, S2, big2, M2, D2, rmax):
                    bits = 1
                elif piece_cell(lo, hi, S3, big3, M3, D3, rmax):
                    bits = 1
    if tail:
        if cell_near(lo, hi, apex, rmax):
            bits = bits | 2
        elif box_max_dot(lo, hi, n1) - h1 > k1s * ra - wp.max(k1s, zero) * rmax:
            bits = bits | 2
        elif box_max_dot(lo, hi, n2) - h2 > k2s * ra - wp.max(k2s, zero) * rmax:
            bits = bits | 2
    return bits


@wp.func
def piece_boxes(
    lo: wp.vec3d, hi: wp.vec3d, blo: wp.vec3d, bhi: wp.vec3d, S: wp.vec4d, big: bool, M: wp.mat44d, Dl: wp.vec4d,
    A: wp.vec3d, ra: wp.float64, rmax: wp.float64,
) -> bool:
    """One piece's test of :func:`region_bits` on the centre box [lo, hi] (:func:`piece_cell`)
    and, for a big piece, also on the ball box [blo, bhi]."""
    if not piece_cell(lo, hi, S, big, M, Dl, rmax):
        return False
    if not big:
        return True
    if not near_ballbox(blo, bhi, S):
        return False
    return corner_ballbox(M, A, ra, blo, bhi, rmax)


@wp.func
def refine_bits(
    bits: int, lo: wp.vec3d, hi: wp.vec3d, blo: wp.vec3d, bhi: wp.vec3d, A: wp.vec3d, B: wp.vec3d, C: wp.vec3d,
    RAb2: wp.float64, RBb2: wp.float64, RCb2: wp.float64,
    S0: wp.vec4d, S1: wp.vec4d, S2: wp.vec4d, S3: wp.vec4d,
    big0: bool, big1: bool, big2: bool, big3: bool,
    M0: wp.mat44d, M1: wp.mat44d, M2: wp.mat44d, M3: wp.mat44d, D0: wp.vec4d, D1: wp.vec4d, D2: wp.vec4d,
    D3: wp.vec4d, rmax: wp.float64, ra: wp.float64, MT: wp.mat44d, far_hull: bool,
) -> int:
    """:func:`region_bits` cut further by the box of the cell's balls [blo, bhi] (centres +- radii),
    for segments with a big piece or a tail: with huge spheres the radius slack rmax of the centre
    box is the whole signal (a bed of balls resting on a plane, the spheres below it). Each test
    is a necessary condition, so a bit survives only if both boxes pass."""
    if blo[0] > bhi[0]:
        return 0  # no balls
    out = int(0)
    if (bits & 1) != 0:
        near = box_dist2(blo, bhi, A) <= RAb2
        if near:
            near = box_dist2(blo, bhi, B) <= RBb2
        if near:
            near = box_dist2(blo, bhi, C) <= RCb2
        if near:
            if piece_boxes(lo, hi, blo, bhi, S0, big0, M0, D0, A, ra, rmax):
                out = 1
            elif piece_boxes(lo, hi, blo, bhi, S1, big1, M1, D1, A, ra, rmax):
                out = 1
            elif piece_boxes(lo, hi, blo, bhi, S2, big2, M2, D2, A, ra, rmax):
                out = 1
            elif piece_boxes(lo, hi, blo, bhi, S3, big3, M3, D3, A, ra, rmax):
                out = 1
    if (bits & 2) != 0:
        if not far_hull:
            out = out | 2
        elif far_form_cell(MT, lo, hi, A, ra, rmax):
            if corner_ballbox(MT, A, ra, blo, bhi, rmax):
                out = out | 2
    return out


@wp.func
def box_max_dot(lo: wp.vec3d, hi: wp.vec3d, n: wp.vec3d) -> wp.float64:
    """max over the box of n . x"""
    return (wp.max(n[0] * lo[0], n[0] * hi[0]) + wp.max(n[1] * lo[1], n[1] * hi[1])
            + wp.max(n[2] * lo[2], n[2] * hi[2]))


@wp.func
def descent_cap(
    tri: Trisector, s0: wp.float64, dir: wp.float64, D_lo: wp.float64, t_lo: wp.float64, D: wp.float64,
    big_r: wp.float64,
) -> wp.float64:
    """Limit the next segment end D of an open arc descending from a big sphere: it ends at the
    bottom of the branch (mu = 0) or where the radius has halved, whichever comes first, so the
    pieces of every segment stay monotone and thin."""
    zero = wp.float64(0.0)
    bottom = -dir * s0
    if tri.kind != TRI_OPEN or bottom <= D_lo * (wp.float64(1.0) + wp.float64(1.0e-9)):
        return D
    Dc = wp.min(D, bottom)
    if t_lo > big_r:
        th = wp.float64(0.5) * t_lo
        gh = (tri.alpha * th + wp.float64(2.0) * tri.beta) * th + tri.gamma
        if gh > zero and tri.alpha * th + tri.beta > zero:
            # the point of radius th on the descending side: dir * s < 0 there
            dh = dir * (-dir * wp.sqrt(gh) - s0)
            if dh > D_lo * (wp.float64(1.0) + wp.float64(1.0e-9)):
                Dc = wp.min(Dc, dh)
    return Dc


@wp.struct
class RootSearch:
    """The first root found so far along a traced arc (parameter distance best from the start)."""

    best: wp.float64
    second: wp.float64
    e: int
    t: wp.float64
    mu: wp.float64
    nsolve: int


@wp.func
def piece_ball(S: wp.vec4d, big: bool, M: wp.mat44d, Dl: wp.vec4d, E: wp.vec3d, re: wp.float64) -> bool:
    """One piece's ball test of :func:`arc_candidate`."""
    if not in_ball(S, E, re):
        return False
    if not big:
        return True
    return corner_in(M, Dl, E, re)


@wp.func
def arc_candidate(
    E: wp.vec3d, re: wp.float64, A: wp.vec3d, B: wp.vec3d, C: wp.vec3d, ra: wp.float64, rb: wp.float64,
    rc: wp.float64, tcap: wp.float64, S0: wp.vec4d, S1: wp.vec4d, S2: wp.vec4d, S3: wp.vec4d,
    big0: bool, big1: bool, big2: bool, big3: bool, M0: wp.mat44d, M1: wp.mat44d, M2: wp.mat44d,
    M3: wp.mat44d, D0: wp.vec4d, D1: wp.vec4d, D2: wp.vec4d, D3: wp.vec4d, kmax: int,
) -> bool:
    """Can ball (E, re) enter a sphere of the segment's pieces 0..kmax? (see :func:`trace_edge`)"""
    two = wp.float64(2.0)
    # nested ifs: Warp evaluates every operand of and/or
    dA = E - A
    lA = ra + re + two * tcap
    if wp.dot(dA, dA) >= lA * lA:
        return False
    dB = E - B
    lB = rb + re + two * tcap
    if wp.dot(dB, dB) >= lB * lB:
        return False
    dC = E - C
    lC = rc + re + two * tcap
    if wp.dot(dC, dC) >= lC * lC:
        return False
    if piece_ball(S0, big0, M0, D0, E, re):
        return True
    if kmax < 1:
        return False
    if piece_ball(S1, big1, M1, D1, E, re):
        return True
    if kmax < 2:
        return False
    if piece_ball(S2, big2, M2, D2, E, re):
        return True
    if kmax < 3:
        return False
    return piece_ball(S3, big3, M3, D3, E, re)


@wp.func
def pieces_before(best: wp.float64, margin: wp.float64, D: wp.float64, D_lo: wp.float64, sgl: wp.float64) -> int:
    """The last piece (0..3) of the segment [D_lo, D] (pieces of sgl / 4) that holds ``best +
    margin``; 4 when that lies past D (no root in the segment yet)."""
    early_end = best + margin
    if early_end < D:
        return wp.clamp(int(wp.floor((early_end - D_lo) / (wp.float64(0.25) * sgl))), 0, 3)
    return 4


@wp.func
def offer_roots(
    rs: RootSearch, tri: Trisector, A: wp.vec3d, ra: wp.float64, E: wp.vec3d, re: wp.float64, e: int,
    rmin3: wp.float64, excl: int, s0: wp.float64, dir: wp.float64, sc: wp.float64, eps_s: wp.float64,
    t_far: wp.float64,
) -> RootSearch:
    """Solve ball e against the trisector and keep its first admissible root ahead of the start."""
    zero = wp.float64(0.0)
    full = TWO_PI
    out = rs
    roots = tangent_to_fourth(tri, A, ra, E, re)
    out.nsolve = out.nsolve + 1
    rmin4 = wp.min(rmin3, re)
    # the left-out ball's own tangency at the start (the start is a vertex with it): the one of
    # its roots nearest the start (its other root, however near, is a vertex of its own). No
    # window: with balls of very different sizes (1000 against 0.005) the start, solved in
    # another system, can be 1e-6..1e-4 off this system's root, which a window of 1e-7 let
    # through as the arc's end (an edge from a vertex back to itself)
    skip_w = int(-1)
    if e == excl:
        near = F64_INF
        for w in range(2):
            # only an admissible root can be the start (equal radii: the other root is the same
            # point with t = -(|p - c| + r), and the nearest-root tie picked it, so the start's
            # own root, 2e-3 off a sphere of 1.4e5 tangent to four nearly collinear balls, was
            # taken as the arc's end: an edge from a vertex back to itself)
            if roots[2 * w] == F64_INF or not root_admissible(tri, roots[2 * w], rmin4):
                continue
            dw = dir * (trisector_param(tri, roots[2 * w], roots[2 * w + 1]) - s0)
            if tri.kind == TRI_ELLIPSE:
                dw = dw - full * wp.floor(dw / full + wp.float64(0.5))
            if wp.abs(dw) < near:
                near = wp.abs(dw)
                skip_w = w
    for w in range(2):
        tr = roots[2 * w]
        if tr == F64_INF:
            continue
        if not root_admissible(tri, tr, rmin4):
            continue
        mr = roots[2 * w + 1]
        # drop roots that round-off made meaningless (near-singular systems)
        pr = trisector_point(tri, tr, mr)
        tol_r = wp.float64(1.0e-7) * (tri.scale + wp.abs(tr))
        if wp.abs(wp.length(pr - E) - re - tr) > tol_r or wp.abs(wp.length(pr - A) - ra - tr) > tol_r:
            continue
        # and on the trisector: tangent to the other two balls as well (a near-singular cut of a
        # lattice jittered by 1e-6 gave a point tangent to A and E but 1e-4 off B and C)
        if wp.abs(wp.length(pr - tri.pb) - tri.rb - tr) > tol_r or wp.abs(wp.length(pr - tri.pc) - tri.rc - tr) > tol_r:
            continue
        s = trisector_param(tri, tr, mr)
        dl = dir * (s - s0)
        if tri.kind == TRI_ELLIPSE:
            dl = dl - full * wp.floor(dl / full)
            if dl > full - eps_s * sc:
                dl = dl - full
        if w == skip_w:
            if tri.kind == TRI_ELLIPSE:
                dl = full
            else:
                continue
        if dl < -eps_s * sc:
            continue
        if dl <= eps_s * sc:
            # tangent at the start too (degenerate): counts only if it enters. Where its rate
            # along the arc is zero to round-off (a double root: four coplanar centres whose
            # sphere lies in their plane; three collinear centres, a small ball between two
            # equal ones), and for the left-out ball's second root at the start, the sign of its
            # gap a little ahead decides (both roots are at the start: it does not change further
            # on). Five coplanar balls, and overlapping balls on a lattice, got vertices that a
            # ball entered by 0.3-0.9 with the rate's sign alone
            ue = wp.normalize(pr - E)
            ua = wp.normalize(pr - A)
            tg = trisector_tangent(tri, tr, mr) * dir
            rate = wp.dot(ue - ua, tg)
            if e == excl or wp.abs(rate) <= wp.float64(1.0e-6) * wp.length(tg):
                h = wp.float64(1.0e-4)
                if tri.kind == TRI_OPEN:
                    h = h * sc
                s1 = s0 + dir * h
                t1 = trisector_t_at(tri, s1)
                p1 = trisector_point(tri, t1, trisector_mu_at(tri, s1))
                if wp.length(p1 - E) - re - t1 >= zero:
                    continue
            elif rate >= zero:
                continue
            # entering: ordered by its own parameter, never behind the start (several balls of
            # a nearly degenerate sphere enter within the window: the first of them is the
            # vertex, not the first offered)
            dl = wp.max(dl, zero)
        if tr > t_far:
            continue  # beyond the far radius: at infinity
        if dl < out.best:
            out.second = out.best
            out.best = dl
            out.e = e
            out.t = tr
            out.mu = mr
        elif dl < out.second:
            out.second = dl
    return out


_SOLVED_N = 16
SOLVED_KEEP = wp.constant(_SOLVED_N)  # balls a trace remembers as solved (:func:`trace_edge`)
VecSolved = wp.types.vector(length=_SOLVED_N, dtype=wp.int32)


@wp.func
def was_solved(solved: VecSolved, count: int, e: int, best_e: int) -> bool:
    """Has a trace solved ball e in an earlier segment: the ball of its best root so far
    (``best_e``), or one of the first ``count`` entries of ``solved``? Its roots are kept already
    (re-offering changes nothing, except that the best ball's root became its own second best
    at distance 0 and flagged the vertex degenerate -- 10 % of a 3dlb build's vertices, each then
    checked for merges and for a hull of tangent balls)."""
    if e == best_e:
        return True
    for k in range(count):
        if solved[k] == e:
            return True
    return False


@wp.func
def other_ball(e: int, a: int, b: int, c: int, verify: bool, excl: int, skip_end: int,
               active: wp.array(dtype=int)) -> bool:
    """Ball e is a candidate of the trace of (a, b, c): none of them, active, and (verifying an
    expected end) neither the start's left-out ball nor the end's."""
    if e == a or e == b or e == c:
        return False
    if verify:
        if e == excl or e == skip_end:
            return False
    return active[e] != 0


@wp.func
def flat_side(g: BallGrid, p: wp.vec3d, t: wp.float64) -> int:
    """1 if p lies beyond a flat face of the set (``BallGrid.flat_lo/flat_hi``) by more than t / 2."""
    h = wp.float64(0.5) * t
    for ax in range(3):
        if p[ax] < g.flat_lo[ax] - h or p[ax] > g.flat_hi[ax] + h:
            return 1
    return 0


@wp.func
def trace_edge(
    g: BallGrid,
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    active: wp.array(dtype=int),
    rmax: wp.float64,
    a: int,
    b: int,
    c: int,
    tri: Trisector,
    s0: wp.float64,
    t0: wp.float64,
    mu0: wp.float64,
    dir: wp.float64,
    excl: int,
    r_all: wp.float64,
    r_guess: wp.float64,
    D_hint: wp.float64,
    skip_end: int,
    early_tail: int,
) -> TraceResult:
    """Slide the empty sphere tangent to a, b, c from parameter s0 along ``dir`` to the first ball.

    ``excl`` is the ball whose tangency at s0 starts the arc (the one of its roots nearest s0 is
    skipped: computed from another system, it carries that system's round-off; on an ellipse it
    counts as met after a full turn; its other root is an ordinary root). Roots of other balls within 1e-8 of the start
    are at the start (a degenerate vertex, the same resolution as the ``degenerate`` flag): they
    count only if the ball enters there. (A window of 1e-7 took distinct vertices 1e-7..1e-6
    apart, as in a lattice perturbed by 1e-6, for copies of the start; one of 1e-10 lost more
    neighbour pairs in lattices perturbed by 1e-8: benchmarks/stress_voronoi.py.)

    Certificate: the search covers the arc in segments [D_lo, D] (D_lo = 0 first), each cut into
    four pieces; a piece lies inside the triangle of its end points and end tangents in (t, mu)
    (:func:`piece_hull`; the (t, mu) rectangle where that is smaller). A ball can enter a sphere
    of a piece only if (1) it is in the piece's bounding ball (:func:`arc_bound`) and within
    r_m + r_e + 2 t_hi of each of the three centres, and (2) for a big piece, the linear form of
    :func:`corner_in` is negative at a corner of the hull. Every ball passing these filters is
    solved; the best root over all segments so far is kept, so the first root at delta <= D is
    exact. Otherwise the next segment ends at that root or doubles the certified length, but
    never crosses the bottom of an open branch, an extreme of a big ellipse, or (descending from a
    big sphere) the point where the radius halves: pieces stay monotone and their hulls thin.
    Far radius (``t_far``): an open arc reaching it is unbounded; an ellipse arc is searched up to
    it and then ends there too (flag ``far``). Past 2 x the extent an open arc's tail to infinity
    is covered by a wedge in (t, mu) whose linear-form test is a sphere at the apex and two
    half-spaces, so "no ball met" on an unbounded edge is certified without scanning all balls;
    up to t_far (roots past it are dropped) the tail is also one convex piece, whose hull cuts the
    balls the wedge lets through: under a bed of balls resting on a plane every ball is nearly
    tangent to the limiting half-space, and only the hull's far corner tells them apart
    (:func:`far_form_in`). Segments with a big piece or a tail test each block of 4^3 cells,
    sub-block of 2^3 and cell that holds balls, with their ball boxes too (:func:`refine_bits`);
    the others scan rows of cells against SU.

    Verifying (``skip_end`` >= 0, a diagram update): the arc is expected to end at the sphere at
    D_hint, tangent to ball ``skip_end``, which enters there in the direction of travel (checked
    by the caller), and both end spheres are known to be empty. Then neither ``excl`` nor
    ``skip_end`` can enter a sphere strictly between the ends (each has two tangencies at most on
    the trisector; one is at its end, and it is outside at both ends and just inside the arc), so
    they are not solved; if no other ball has a root up to the expected end (one segment), the
    end is confirmed (``verified`` 1), else ``verified`` is 2 and nothing else is reported.
    """
    t_far = FAR_FACTOR * r_all
    res = TraceResult()
    res.e = -1
    res.degenerate = 0
    res.far = 0
    res.verified = 0
    A = centers[a]
    B = centers[b]
    C = centers[c]
    ra = radii[a]
    rb = radii[b]
    rc = radii[c]
    rmin3 = wp.min(ra, wp.min(rb, rc))
    zero = wp.float64(0.0)
    one = wp.float64(1.0)
    two = wp.float64(2.0)
    full = TWO_PI
    # roots within eps_s * sc of the start are at the start (a degenerate vertex's other tangent
    # balls): they count only if they enter, never as behind the start
    eps_s = wp.float64(1.0e-8)
    sc = wp.float64(1.0)
    if tri.kind == TRI_OPEN:
        sc = tri.scale + wp.abs(s0)
    # initial arc length guess in parameter units: short, since segments never search an arc part
    # twice (a long first guess solves ~2x more candidates than the arc needs)
    D = wp.float64(0.5) * (r_guess + rmax) + wp.float64(0.25) * wp.max(t0, zero)
    if tri.kind == TRI_ELLIPSE:
        D = wp.min(full, D / wp.max(tri.at, tri.mu_ax))
    if D_hint > zero:
        D = D_hint  # the expected end (a diagram update): one segment covers the whole arc
        if tri.kind == TRI_ELLIPSE:
            D = wp.min(full, D)
    big_r = wp.float64(4.0) * (r_guess + rmax)
    if t0 > big_r:
        D = descent_cap(tri, s0, dir, zero, t0, D, big_r)  # a big sphere descending: see below
    verify = skip_end >= 0 and D_hint > zero and D == D_hint
    t_tail = wp.float64(2.0) * r_all
    tail = bool(False)
    far_stop = bool(False)
    # an open arc descending from beyond 2 x the extent (a far crossing traced inwards): its part
    # down to t_tail lies in the tail of the point of radius t_tail (climbing the other way), so
    # one first segment covers it with the tail's wedge and far hull alone (``rtail``). Pieces of
    # huge spheres cut nothing when every ball is nearly tangent to one plane (a flat bed): that
    # part cost O(n) per segment, O(n) segments per bed (2D grids of balls were quadratic)
    rtail = bool(False)
    if tri.kind == TRI_OPEN:
        if D_hint <= zero:
            if t0 > wp.float64(2.0) * t_tail:
                if dir * mu0 < zero:
                    if tri.alpha > wp.float64(1.0e-6):
                        g1 = (tri.alpha * t_tail + two * tri.beta) * t_tail + tri.gamma
                        if g1 > zero:
                            D_r = dir * (wp.sign(mu0) * wp.sqrt(g1) - s0)
                            if D_r > zero:
                                D = D_r
                                rtail = True
    # the search covers the arc in segments [D_lo, D]: the part before D_lo is certified, and the
    # best root found so far (possibly beyond D) is kept across segments
    D_lo = zero
    t_lo = t0
    mu_lo = mu0
    rs = RootSearch()
    rs.best = F64_INF
    rs.second = F64_INF
    rs.e = -1
    rs.t = zero
    rs.mu = zero
    rs.nsolve = 0
    # the balls solved so far (the first SOLVED_KEEP): a later segment's scan meets them again
    # and their roots are kept already (16 % of a 3dlb build's traces take two segments)
    solved = VecSolved()
    nsolved = int(0)
    for _it in range(80):
        res.niter = res.niter + 1
        send = s0 + dir * D
        t_end = trisector_t_at(tri, send)
        mu_end = trisector_mu_at(tri, send)
        sg0 = s0 + dir * D_lo
        sgl = D - D_lo
        R0 = piece_ranges(tri, sg0, dir, sgl, 0, t_lo, mu_lo, t_end, mu_end)
        R1 = piece_ranges(tri, sg0, dir, sgl, 1, t_lo, mu_lo, t_end, mu_end)
        R2 = piece_ranges(tri, sg0, dir, sgl, 2, t_lo, mu_lo, t_end, mu_end)
        R3 = piece_ranges(tri, sg0, dir, sgl, 3, t_lo, mu_lo, t_end, mu_end)
        S0 = inflate(arc_bound(tri, R0), rmax)
        S1 = inflate(arc_bound(tri, R1), rmax)
        S2 = inflate(arc_bound(tri, R2), rmax)
        S3 = inflate(arc_bound(tri, R3), rmax)
        big0 = S0[3] > big_r
        big1 = S1[3] > big_r
        big2 = S2[3] > big_r
        big3 = S3[3] > big_r
        if rtail:  # no piece tests in that segment (the wedge covers it)
            big0 = False
            big1 = False
            big2 = False
            big3 = False
        # corner tables only for big pieces (the only ones tested at their corners)
        M0 = wp.mat44d()
        M1 = wp.mat44d()
        M2 = wp.mat44d()
        M3 = wp.mat44d()
        if big0:
            M0 = corner_table(tri, A, ra, piece_hull(tri, sg0, dir, sgl, 0, t_lo, mu_lo, t_end, mu_end, R0))
        if big1:
            M1 = corner_table(tri, A, ra, piece_hull(tri, sg0, dir, sgl, 1, t_lo, mu_lo, t_end, mu_end, R1))
        if big2:
            M2 = corner_table(tri, A, ra, piece_hull(tri, sg0, dir, sgl, 2, t_lo, mu_lo, t_end, mu_end, R2))
        if big3:
            M3 = corner_table(tri, A, ra, piece_hull(tri, sg0, dir, sgl, 3, t_lo, mu_lo, t_end, mu_end, R3))
        D0 = corner_excess(A, ra, M0)
        D1 = corner_excess(A, ra, M1)
        D2 = corner_excess(A, ra, M2)
        D3 = corner_excess(A, ra, M3)
        tcap = wp.max(wp.max(R0[1], R1[1]), wp.max(R2[1], R3[1]))
        SU = union_bound(S0, S1, S2, S3)  # one ball around the four: a cheap first test per ball
        # tail wedge from the end of the arc to infinity (open branch only)
        n1 = wp.vec3d()
        n2 = wp.vec3d()
        h1 = zero
        h2 = zero
        k1s = zero
        k2s = zero
        Papex = trisector_point(tri, t_end, mu_end)
        MT = wp.mat44d()
        far_hull = bool(False)
        wedge = tail or rtail
        if wedge:
            tdir = dir  # the direction of the wedge: climbing from the apex
            if rtail:
                tdir = -dir
            k1s = mu_end / (tri.alpha * t_end + tri.beta) * tdir
            k2s = one / wp.sqrt(tri.alpha)
            n1 = tdir * tri.nh + k1s * tri.q1
            n2 = tdir * tri.nh + k2s * tri.q1
            h1 = wp.dot(n1, A)
            h2 = wp.dot(n2, A)
            # the tail up to the far radius (roots past it are dropped) also lies in the hull of
            # that one convex piece: a ball must pass both tests (the wedge alone lets through
            # every ball nearly tangent to the limiting half-space: a flat bed of balls)
            gF = (tri.alpha * t_far + two * tri.beta) * t_far + tri.gamma
            sF = tdir * wp.sqrt(wp.max(gF, zero))
            DT = tdir * (sF - send)
            if DT > zero:
                RT = range_on_arc(tri, send, tdir, DT, t_end, t_far, mu_end, sF)
                MT = corner_table(tri, A, ra, piece_hull(tri, send, tdir, wp.float64(4.0) * DT, 0,
                                                         t_end, mu_end, t_far, sF, RT))
                far_hull = True
        RA = ra + rmax + two * tcap
        RB = rb + rmax + two * tcap
        RC = rc + rmax + two * tcap
        slo = wp.min(wp.min(ball_lo(S0), ball_lo(S1)), wp.min(ball_lo(S2), ball_lo(S3))) - wp.vec3d(rmax, rmax, rmax)
        shi = wp.max(wp.max(ball_hi(S0), ball_hi(S1)), wp.max(ball_hi(S2), ball_hi(S3))) + wp.vec3d(rmax, rmax, rmax)
        lo = wp.max(wp.max(A - wp.vec3d(RA, RA, RA), B - wp.vec3d(RB, RB, RB)), C - wp.vec3d(RC, RC, RC))
        lo = wp.max(lo, slo) - g.lower
        hi = wp.min(wp.min(A + wp.vec3d(RA, RA, RA), B + wp.vec3d(RB, RB, RB)), C + wp.vec3d(RC, RC, RC))
        hi = wp.min(hi, shi) - g.lower
        c0 = cells_of(g, lo)
        c1 = cells_of(g, hi)
        i0 = c0[0]
        j0 = c0[1]
        k0 = c0[2]
        i1 = c1[0]
        j1 = c1[1]
        k1 = c1[2]
        if lo[0] > hi[0] or lo[1] > hi[1] or lo[2] > hi[2]:
            i1 = i0 - 1
        if wedge:
            i0 = 0
            j0 = 0
            k0 = 0
            i1 = g.nx - 1
            j1 = g.ny - 1
            k1 = g.nz - 1
        RA2 = RA * RA
        RB2 = RB * RB
        RC2 = RC * RC
        use_bb = big0 or big1 or big2 or big3 or wedge  # region_bits tests the ball boxes too
        RAb2 = (ra + two * tcap) * (ra + two * tcap)
        RBb2 = (rb + two * tcap) * (rb + two * tcap)
        RCb2 = (rc + two * tcap) * (rc + two * tcap)
        if rtail:  # no bit 1 (pieces): box distances are never below a negative bound
            RA2 = -one
            RAb2 = -one
        bi0 = i0 / 4
        bj0 = j0 / 4
        bk0 = k0 / 4
        bi1 = i1 / 4
        bj1 = j1 / 4
        bk1 = k1 / 4
        if i1 < i0:
            bi1 = bi0 - 1
        apex = wp.vec4d(Papex[0], Papex[1], Papex[2], t_end)
        # a root found in this segment, in piece kmax: a ball that enters no piece up to kmax (a
        # margin past the root) cannot come first, nor be a second root within the degenerate
        # window, nor enter the tail first (past D, except for rtail) -- it is not solved
        margin = wp.float64(4.0) * eps_s * sc
        kmax = pieces_before(rs.best, margin, D, D_lo, sgl)
        if not use_bb:
            # no ball-box tests: the balls of a row of cells (along x) are contiguous, so each row
            # is one loop over the balls of its cells that the union ball SU (+ rmax) can reach.
            # The per-cell loop below cost ~50 ns a cell, as much as ~15 ball tests (3dlb: trace
            # 10% faster). A row's y and z range is open on the grid's boundary (stray balls
            # beyond its box sit in the boundary cells); every ball still gets the in_ball test
            RU = SU[3] + rmax
            RU2 = RU * RU
            for kk in range(k0, k1 + 1):
                dz = zero
                if kk > 0:
                    dz = wp.max(dz, cell_bound(g, kk, 2) - SU[2])
                if kk < g.nz - 1:
                    dz = wp.max(dz, SU[2] - cell_bound(g, kk + 1, 2))
                for jj in range(j0, j1 + 1):
                    dy = zero
                    if jj > 0:
                        dy = wp.max(dy, cell_bound(g, jj, 1) - SU[1])
                    if jj < g.ny - 1:
                        dy = wp.max(dy, SU[1] - cell_bound(g, jj + 1, 1))
                    rest = RU2 - dy * dy - dz * dz
                    if rest < zero:
                        continue
                    dx = wp.sqrt(rest)
                    ii0 = wp.max(i0, cell_coord(g, SU[0] - dx - g.lower[0], 0))
                    ii1 = wp.min(i1, cell_coord(g, SU[0] + dx - g.lower[0], 0))
                    if ii1 < ii0:
                        continue
                    row = (kk * g.ny + jj) * g.nx
                    for q in range(g.cell_start[row + ii0], g.cell_start[row + ii1 + 1]):
                        sph = g.cell_spheres[q]
                        E = wp.vec3d(sph[0], sph[1], sph[2])
                        re = sph[3]
                        if not in_ball(SU, E, re):
                            continue
                        e = g.cell_balls[q]
                        if not other_ball(e, a, b, c, verify, excl, skip_end, active):
                            continue
                        if not arc_candidate(E, re, A, B, C, ra, rb, rc, tcap, S0, S1, S2, S3,
                                             big0, big1, big2, big3, M0, M1, M2, M3, D0, D1, D2, D3,
                                             wp.min(kmax, 3)):
                            continue
                        if _it > 0:  # (a scan meets each ball once: in the first segment none is solved)
                            if was_solved(solved, nsolved, e, rs.e):
                                continue
                        rs = offer_roots(rs, tri, A, ra, E, re, e, rmin3, excl, s0, dir, sc, eps_s, t_far)
                        if nsolved < SOLVED_KEEP:
                            solved[nsolved] = e
                            nsolved = nsolved + 1
                        kmax = pieces_before(rs.best, margin, D, D_lo, sgl)
            bk1 = bk0 - 1  # (the block and cell loops below: with ball-box tests only)
        for kb in range(bk0, bk1 + 1):
          for jb in range(bj0, bj1 + 1):
            for ib in range(bi0, bi1 + 1):
              ci0 = wp.max(i0, ib * 4)
              ci1 = wp.min(i1, ib * 4 + 3)
              cj0 = wp.max(j0, jb * 4)
              cj1 = wp.min(j1, jb * 4 + 3)
              ck0 = wp.max(k0, kb * 4)
              ck1 = wp.min(k1, kb * 4 + 3)
              bid = (kb * ((g.ny + 3) / 4) + jb) * ((g.nx + 3) / 4) + ib
              if g.block_lo[bid][0] > g.block_hi[bid][0]:
                  continue  # no balls (inside a big empty sphere most blocks and cells are empty)
              blo = grid_box_lo(g, ci0, cj0, ck0, g.block_lo, bid)
              bhi = grid_box_hi(g, ci1, cj1, ck1, g.block_hi, bid)
              if not wedge:  # (nested: Warp would evaluate cell_near in "not wedge and ...")
                  if not cell_near(blo, bhi, SU, rmax):
                      continue  # every piece ball lies in SU: no bit 1 here, and no tail
              bb = region_bits(blo, bhi, A, B, C, RA2, RB2, RC2, S0, S1, S2, S3, big0, big1, big2, big3,
                               M0, M1, M2, M3, D0, D1, D2, D3, rmax, wedge, apex, n1, h1, k1s, n2, h2, k2s, ra)
              if bb != 0:
                  bb = refine_bits(bb, blo, bhi, g.block_lo[bid], g.block_hi[bid], A, B, C, RAb2, RBb2, RCb2,
                                   S0, S1, S2, S3, big0, big1, big2, big3, M0, M1, M2, M3, D0, D1, D2, D3,
                                   rmax, ra, MT, far_hull)
              if bb == 0:
                  continue
              # sub-blocks of 2 x 2 x 2 cells, then their cells: of a passing block's 64 cells
              # only ~1 in 10 passes (a landing bed's unbounded edges: ~300 cell tests a trace).
              # The three levels' tests are written out: one wp.func for them, taking the region
              # arguments by value, made the landing bed's trace 27 % slower
              for ks in range(ck0 / 2, ck1 / 2 + 1):
               for js in range(cj0 / 2, cj1 / 2 + 1):
                for isb in range(ci0 / 2, ci1 / 2 + 1):
                 si0 = wp.max(ci0, isb * 2)
                 si1 = wp.min(ci1, isb * 2 + 1)
                 sj0 = wp.max(cj0, js * 2)
                 sj1 = wp.min(cj1, js * 2 + 1)
                 sk0 = wp.max(ck0, ks * 2)
                 sk1 = wp.min(ck1, ks * 2 + 1)
                 sid = (ks * ((g.ny + 1) / 2) + js) * ((g.nx + 1) / 2) + isb
                 if g.sub_lo[sid][0] > g.sub_hi[sid][0]:
                     continue  # no balls
                 slo = grid_box_lo(g, si0, sj0, sk0, g.sub_lo, sid)
                 shi = grid_box_hi(g, si1, sj1, sk1, g.sub_hi, sid)
                 if not wedge:
                     if not cell_near(slo, shi, SU, rmax):
                         continue
                 sbits = region_bits(slo, shi, A, B, C, RA2, RB2, RC2, S0, S1, S2, S3, big0, big1, big2,
                                     big3, M0, M1, M2, M3, D0, D1, D2, D3, rmax, wedge, apex, n1, h1, k1s, n2,
                                     h2, k2s, ra)
                 if sbits != 0:
                     sbits = refine_bits(sbits, slo, shi, g.sub_lo[sid], g.sub_hi[sid], A, B, C, RAb2, RBb2,
                                         RCb2, S0, S1, S2, S3, big0, big1, big2, big3, M0, M1, M2, M3, D0, D1,
                                         D2, D3, rmax, ra, MT, far_hull)
                 if sbits == 0:
                     continue
                 for kk in range(sk0, sk1 + 1):
                  for jj in range(sj0, sj1 + 1):
                   for ii in range(si0, si1 + 1):
                    cell = (kk * g.ny + jj) * g.nx + ii
                    if g.cell_start[cell] == g.cell_start[cell + 1]:
                        continue  # no balls
                    clo = cell_box_lo(g, ii, jj, kk)
                    chi = cell_box_hi(g, ii, jj, kk)
                    if not wedge:
                        if not cell_near(clo, chi, SU, rmax):
                            continue
                    bits = region_bits(clo, chi, A, B, C, RA2, RB2, RC2, S0, S1, S2, S3, big0, big1, big2, big3,
                                       M0, M1, M2, M3, D0, D1, D2, D3, rmax, wedge, apex, n1, h1, k1s, n2, h2, k2s, ra)
                    if bits != 0:
                        bits = refine_bits(bits, clo, chi, g.cell_lo[cell], g.cell_hi[cell], A, B, C, RAb2, RBb2,
                                           RCb2, S0, S1, S2, S3, big0, big1, big2, big3, M0, M1, M2, M3, D0, D1,
                                           D2, D3, rmax, ra, MT, far_hull)
                    if bits == 0:
                        continue
                    in_arc = (bits & 1) != 0
                    in_tail = (bits & 2) != 0
                    for q in range(g.cell_start[cell], g.cell_start[cell + 1]):
                        # the ball's sphere first (one contiguous load): most balls of a cell are
                        # out of the union ball SU, and only those in it need their index
                        sph = g.cell_spheres[q]
                        E = wp.vec3d(sph[0], sph[1], sph[2])
                        re = sph[3]
                        if not in_tail:
                            if not in_ball(SU, E, re):
                                continue
                        e = g.cell_balls[q]
                        if not other_ball(e, a, b, c, verify, excl, skip_end, active):
                            continue
                        cand = False
                        if in_arc and in_ball(SU, E, re):
                            cand = arc_candidate(E, re, A, B, C, ra, rb, rc, tcap, S0, S1, S2, S3,
                                                 big0, big1, big2, big3, M0, M1, M2, M3, D0, D1, D2, D3,
                                                 wp.min(kmax, 3))
                        if kmax < 4:
                            if not rtail:
                                in_tail = False  # the tail lies past D (rtail: its wedge covers [0, D])
                        if not cand and in_tail:
                            dP = E - Papex
                            cand = (wp.dot(dP, dP) < (re + t_end) * (re + t_end)
                                    or wp.dot(n1, E) - h1 > k1s * (ra - re)
                                    or wp.dot(n2, E) - h2 > k2s * (ra - re))
                            if cand and far_hull:
                                cand = far_form_in(MT, E, re, A, ra)
                        if not cand:
                            continue
                        if _it > 0:  # (a scan meets each ball once: in the first segment none is solved)
                            if was_solved(solved, nsolved, e, rs.e):
                                continue
                        rs = offer_roots(rs, tri, A, ra, E, re, e, rmin3, excl, s0, dir, sc, eps_s, t_far)
                        if nsolved < SOLVED_KEEP:
                            solved[nsolved] = e
                            nsolved = nsolved + 1
                        kmax = pieces_before(rs.best, margin, D, D_lo, sgl)
        res.nsolve = rs.nsolve
        if verify:
            # no other ball up to (a little past) the expected end, and the arc stays below the
            # far radius: confirmed
            if tcap > t_far:
                res.verified = 2
            elif rs.e < 0 or rs.best > D * (one + wp.float64(1.0e-6)) + wp.float64(1.0e-7) * sc:
                res.e = skip_end
                res.verified = 1
            else:
                res.verified = 2
            return res
        if rs.e >= 0 and (rs.best <= D * (one + wp.float64(1.0e-12)) or tail):
            res.e = rs.e
            res.t = rs.t
            res.mu = rs.mu
            res.delta = rs.best
            if rs.second - rs.best <= wp.float64(1.0e-8) * sc:
                res.degenerate = 1
            return res
        if tail:
            return res  # certified: nothing on the arc nor on its tail
        if far_stop:
            # the arc reached the far radius: at infinity (an ellipse arc is flagged as such)
            if tri.kind == TRI_ELLIPSE:
                res.far = 1
            return res
        D_lo = D
        t_lo = t_end
        mu_lo = mu_end
        rtail = False
        if rs.e >= 0:
            # towards a root known beyond D, but at most doubling the certified length: a far
            # root of one ball must not make one huge segment (fat pieces) when a nearer root of
            # a ball not yet searched is likely
            D_grow = D * two + r_guess
            if tri.kind == TRI_ELLIPSE:
                D_grow = wp.min(full, D * two)
            D = wp.min(rs.best * (one + wp.float64(1.0e-12)), D_grow)
            # segments never cross the bottom of a branch: their pieces stay monotone, hulls thin
            D = descent_cap(tri, s0, dir, D_lo, t_lo, D, big_r)
        elif tri.kind == TRI_ELLIPSE:
            if D >= full:
                return res  # a full turn met nothing: closed edge
            D = wp.min(full, D * two)
        else:
            # with nothing met, the certified length grows by 1.75 + r_guess (2.0: 2-4 % more
            # instructions on the protein, random and bed sets; benchmarks/instructions.py)
            grow = wp.float64(1.75)
            if t_lo > big_r and dir * mu_lo > zero:
                grow = GROW_UP  # climbing a big open arc with nothing met
            D = descent_cap(tri, s0, dir, D_lo, t_lo, D * grow + r_guess, big_r)
            s_next = s0 + dir * D
            t_next = trisector_t_at(tri, s_next)
            mu_next = trisector_mu_at(tri, s_next)
            up = dir * mu_next > zero
            if t_next > big_r and up and early_tail == 0:
                # a big sphere past a flat face of the set (a bed on a floor, against a wall), by
                # half its radius, with nothing met: the edge goes to infinity under the bed
                # (2715 of a landing bed's 3824 unbounded edges start from small vertices and
                # took ~6 segments each): the tail test at once. The same test on every big
                # sphere past the box of the set cost random and protein sets +6-11 % instructions
                early_tail = flat_side(g, trisector_point(tri, t_next, mu_next), t_next)
            if (t_next > t_tail or early_tail != 0) and up and tri.alpha > wp.float64(1.0e-6):
                tail = True  # the wedge covers the rest of the arc (roots past t_far are dropped)
            elif t_next > t_far and up:
                # search up to the point of radius t_far (mu^2 = g(t_far) there), then the edge is
                # unbounded: the segment must not stop short of it, a root may lie just before it
                gf = (tri.alpha * t_far + two * tri.beta) * t_far + tri.gamma
                Df = wp.sqrt(wp.max(gf, zero)) - dir * s0
                if Df <= D_lo:
                    return res
                D = wp.min(D, Df * (one + wp.float64(1.0e-12)))
                far_stop = True
        if tri.kind == TRI_ELLIPSE and tri.tc + tri.at > big_r:
            # on a big ellipse segments end at the extremes of t and mu (monotone pieces, thin hulls)
            qa = wp.float64(1.5707963267948966)
            s_lo = s0 + dir * D_lo
            s_x = qa * wp.floor(s_lo / qa + wp.float64(1.0))
            if dir < zero:
                s_x = qa * wp.ceil(s_lo / qa - wp.float64(1.0))
            ext = dir * (s_x - s0)
            if ext > D_lo and D > ext:
                D = ext
        if tri.kind == TRI_ELLIPSE and tri.tc + tri.at > t_far and trisector_t_at(tri, s0 + dir * D) > t_far:
            # the far rule on an ellipse (segments are monotone here): search up to where the
            # radius reaches t_far, and end the edge there if no ball is met
            cf = wp.clamp((t_far - tri.tc) / tri.at, -one, one)
            ac = wp.acos(cf)
            s_lo = s0 + dir * D_lo
            u1 = dir * (ac - s_lo)
            u1 = u1 - full * wp.floor(u1 / full)
            u2 = dir * (-ac - s_lo)
            u2 = u2 - full * wp.floor(u2 / full)
            Dc = D_lo + wp.min(u1, u2)
            if Dc < D:
                D = Dc
            far_stop = True
    return res


# ----------------------------------------------------------------------------------------------
# kernels


@wp.kernel
def mark_hidden(
    g: BallGrid,
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    rmax: wp.float64,
    rank: wp.array(dtype=int),
    hidden_by: wp.array(dtype=int),
):
    """hidden_by[i] = the ball j of lowest ``rank`` containing ball i (|c_i - c_j| + r_i <= r_j),
    else -1. Of two identical balls the one of higher rank is hidden. ``rank``: the caller's index
    of each ball (the kernels may see the balls permuted; the result must not depend on that).
    """
    i = wp.tid()
    P = centers[i]
    ri = radii[i]
    R = wp.max(rmax - ri, wp.float64(0.0)) * wp.float64(1.000001) + wp.float64(1.0e-12)
    lo = P - wp.vec3d(R, R, R) - g.lower
    hi = P + wp.vec3d(R, R, R) - g.lower
    found = int(-1)
    c0 = cells_of(g, lo)
    c1 = cells_of(g, hi)
    for kk in range(c0[2], c1[2] + 1):
        for jj in range(c0[1], c1[1] + 1):
            for ii in range(c0[0], c1[0] + 1):
                cell = (kk * g.ny + jj) * g.nx + ii
                for q in range(g.cell_start[cell], g.cell_start[cell + 1]):
                    j = g.cell_balls[q]
                    if j == i:
                        continue
                    rj = radii[j]
                    d = wp.length(centers[j] - P)
                    tol = wp.float64(1.0e-12) * (rj + d)
                    if d + ri <= rj + tol:
                        # j contains i; if i also contains j they are identical: hide the later one
                        if d + rj <= ri + tol and rank[j] > rank[i]:
                            continue
                        if found < 0:
                            found = j
                        elif rank[j] < rank[found]:
                            found = j
    hidden_by[i] = found


@wp.func
def nearest_gap(
    g: BallGrid,
    active: wp.array(dtype=int),
    rmax: wp.float64,
    r_all: wp.float64,
    i: int,
    P: wp.vec3d,
    ri: wp.float64,
    u: wp.vec3d,
    one_side: int,
) -> wp.vec2d:
    """(j, gap) of the active ball j != i of smallest gap |c_i - c_j| - r_i - r_j, among those with
    (c_j - c_i) . u > 0 when ``one_side`` != 0; j = -1 when there is none. The search box starts
    at about the mean centre spacing and grows until it holds every ball of a smaller gap."""
    R = ri + rmax + wp.float64(0.5) * g.h
    best = F64_INF
    bj = int(-1)
    for _it in range(64):
        lo = P - wp.vec3d(R, R, R) - g.lower
        hi = P + wp.vec3d(R, R, R) - g.lower
        c0 = cells_of(g, lo)
        c1 = cells_of(g, hi)
        for kk in range(c0[2], c1[2] + 1):
            for jj in range(c0[1], c1[1] + 1):
                for ii in range(c0[0], c1[0] + 1):
                    cell = (kk * g.ny + jj) * g.nx + ii
                    for q in range(g.cell_start[cell], g.cell_start[cell + 1]):
                        sj = g.cell_spheres[q]
                        E = wp.vec3d(sj[0], sj[1], sj[2])
                        gp = wp.length(E - P) - ri - sj[3]
                        if gp < best:
                            side = True
                            if one_side != 0:
                                side = wp.dot(E - P, u) > wp.float64(0.0)
                            if side:
                                j = g.cell_balls[q]
                                if j != i and active[j] != 0:
                                    best = gp
                                    bj = j
        if bj >= 0 and best + ri + rmax <= R:
            break
        if R >= r_all:
            break
        if bj >= 0:
            R = wp.min(wp.max(best + ri + rmax, R * wp.float64(1.25)), r_all)
        else:
            R = wp.min(R * wp.float64(2.0), r_all)
    return wp.vec2d(wp.float64(bj), best)


@wp.kernel
def find_nearest(
    g: BallGrid,
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    active: wp.array(dtype=int),
    rmax: wp.float64,
    r_all: wp.float64,
    ids: wp.array(dtype=int),
    nearest: wp.array(dtype=int),
    gap: wp.array(dtype=wp.float64),
):
    """For each active ball ``ids[tid]`` the active ball of smallest gap |c_i - c_j| - r_i - r_j."""
    i = ids[wp.tid()]
    nearest[i] = -1
    if active[i] == 0:
        return
    res = nearest_gap(g, active, rmax, r_all, i, centers[i], radii[i], wp.vec3d(), 0)
    nearest[i] = int(res[0])
    gap[i] = res[1]


@wp.kernel
def find_nearest_beyond(
    g: BallGrid,
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    active: wp.array(dtype=int),
    rmax: wp.float64,
    r_all: wp.float64,
    ids: wp.array(dtype=int),
    away: wp.array(dtype=wp.vec3d),
    nearest: wp.array(dtype=int),
):
    """For ball i = ids[tid]: the active ball j of smallest gap among those with
    (c_j - c_i) . away[tid] > 0 (the other side of i), -1 if there is none (nearest[tid])."""
    k = wp.tid()
    i = ids[k]
    res = nearest_gap(g, active, rmax, r_all, i, centers[i], radii[i], away[k], 1)
    nearest[k] = int(res[0])


@wp.func
def collinear_cut(
    A: wp.vec3d, ra: wp.float64, B: wp.vec3d, rb: wp.float64, C: wp.vec3d, rc: wp.float64, u: wp.vec3d,
) -> wp.vec3d:
    """Balls with collinear centres (axis u through A): the spheres tangent to all three form a
    circle about the axis (or none). Returns (x, t, rho): its centre at A + x u, the radius t of the
    tangent spheres and the circle's radius rho (rho < 0: no such sphere).

    With x the axial coordinate of the sphere's centre and rho its distance from the axis,
    (x - x_k)^2 + rho^2 = (r_k + t)^2 for k = A, B, C; differences of pairs are linear in (x, t)."""
    xb = wp.dot(B - A, u)
    xc = wp.dot(C - A, u)
    # -2 x x_k + x_k^2 = (r_k^2 - ra^2) + 2 t (r_k - ra)
    a11 = wp.float64(-2.0) * xb
    a12 = wp.float64(-2.0) * (rb - ra)
    b1 = rb * rb - ra * ra - xb * xb
    a21 = wp.float64(-2.0) * xc
    a22 = wp.float64(-2.0) * (rc - ra)
    b2 = rc * rc - ra * ra - xc * xc
    det = a11 * a22 - a12 * a21
    if wp.abs(det) <= wp.float64(1.0e-12) * (wp.abs(a11 * a22) + wp.abs(a12 * a21)):
        return wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(-1.0))
    x = (b1 * a22 - a12 * b2) / det
    t = (a11 * b2 - b1 * a21) / det
    rho2 = (ra + t) * (ra + t) - x * x
    if rho2 < wp.float64(0.0) or ra + t < wp.float64(0.0):
        return wp.vec3d(x, t, wp.float64(-1.0))
    return wp.vec3d(x, t, wp.sqrt(rho2))


@wp.func
def slide_face(
    g: BallGrid,
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    active: wp.array(dtype=int),
    rmax: wp.float64,
    r_all: wp.float64,
    i: int,
    j: int,
    p0: wp.vec3d,
    t0: wp.float64,
    w: wp.vec3d,
    r_cap: wp.float64,
) -> wp.vec4d:
    """Slide the empty sphere tangent to i and j from p0 along the face, in the plane through
    c_i, c_j and direction w, to the first third ball. Returns (c, t, mu, y) with c = -1
    when no third ball is met within the search radius ``r_cap``, or when certifying the first
    one would need a search beyond ``r_cap`` (a big sphere; the seed then tries another
    direction, the last passes uncapped; only a certified first contact is ever returned)."""
    A = centers[i]
    B = centers[j]
    ra = radii[i]
    rb = radii[j]
    u = wp.normalize(B - A)
    v = wp.normalize(wp.cross(u, w))
    one = wp.float64(1.0)
    two = wp.float64(2.0)
    R = ra + rmax + two * wp.max(t0, wp.float64(0.0)) + wp.float64(0.5) * rmax
    for _it in range(64):
        best = F64_INF
        bc = int(-1)
        bt = wp.float64(0.0)
        bmu = wp.float64(0.0)
        tcap = (R - ra - rmax) * wp.float64(0.5)
        lo = A - wp.vec3d(R, R, R) - g.lower
        hi = A + wp.vec3d(R, R, R) - g.lower
        c0 = cells_of(g, lo)
        c1 = cells_of(g, hi)
        for kk in range(c0[2], c1[2] + 1):
            for jj in range(c0[1], c1[1] + 1):
                for ii in range(c0[0], c1[0] + 1):
                    cell = (kk * g.ny + jj) * g.nx + ii
                    for q in range(g.cell_start[cell], g.cell_start[cell + 1]):
                        sc4 = g.cell_spheres[q]
                        C = wp.vec3d(sc4[0], sc4[1], sc4[2])
                        rc = sc4[3]
                        dCA = wp.length(C - A)
                        if dCA >= ra + rc + two * tcap:
                            continue
                        # a sphere of the slide (centre in the plane, radius <= tcap, centre ahead
                        # of p0 along w: the radius grows along the slide) touches the ball only
                        # within rc + tcap of the plane and not behind p0 by more: exact filters
                        # before the trisector is built (seed_edges -35% on 3dlb); the margin
                        # covers the round-off of the dot products (|C - A| may be ~ra >> rc)
                        reach = (rc + tcap) * (one + wp.float64(1.0e-9))
                        reach = reach + wp.float64(1.0e-12) * (dCA + ra + wp.abs(t0))
                        yc = wp.dot(C - p0, w)
                        if wp.abs(wp.dot(C - A, v)) > reach or yc < -reach:
                            continue
                        # the radius grows along the slide, so a contact before the best one so
                        # far (at y < best, radius <= bt) has yc <= y + rc + bt (seed_edges -5 to
                        # -9 % on 3dlb and random sets; the margin is far above round-off)
                        if yc - rc - bt > best + wp.float64(1.0e-6) * (rc + bt + best + tcap):
                            continue
                        c = g.cell_balls[q]
                        if c == i or c == j or active[c] == 0:
                            continue
                        if wp.length(C - B) >= rb + rc + two * tcap:
                            continue
                        tri = make_trisector(A, ra, B, rb, C, rc)
                        if tri.kind == TRI_NONE:
                            # centres on one line (the slide plane holds it): the tangent spheres
                            # are a circle about the axis, met in the plane at +-rho along w
                            Cp = C - A
                            off = Cp - wp.dot(Cp, u) * u
                            if wp.dot(off, off) > wp.float64(1.0e-24) * wp.dot(Cp, Cp):
                                continue  # not collinear: no trisector at all
                            xr = collinear_cut(A, ra, B, rb, C, rc, u)
                            if xr[2] < wp.float64(0.0) or xr[1] < -wp.min(ra, wp.min(rb, rc)):
                                continue
                            if xr[1] > FAR_FACTOR * r_all:
                                continue
                            for s in range(2):
                                sg = wp.float64(1.0)
                                if s == 1:
                                    sg = wp.float64(-1.0)
                                p = A + xr[0] * u + sg * xr[2] * w
                                y = wp.dot(p - p0, w)
                                if y <= wp.float64(1.0e-12) * (ra + rb + wp.length(B - A) + wp.abs(t0)):
                                    continue
                                if y < best:
                                    best = y
                                    bc = c
                                    bt = xr[1]
                            continue
                        # plane (p - A).v = 0 with p = o + t q1 + mu nh
                        m0 = -wp.dot(tri.o - A, v)
                        m1 = wp.dot(tri.q1, v)
                        kq = wp.dot(tri.nh, v)
                        roots = trisector_cut(tri, m0, m1, kq, one)
                        rmin3 = wp.min(ra, wp.min(rb, rc))
                        for s in range(2):
                            tr = roots[2 * s]
                            if tr == F64_INF:
                                continue
                            if not root_admissible(tri, tr, rmin3):
                                continue
                            if tr > FAR_FACTOR * r_all:
                                continue  # beyond the far radius: at infinity
                            p = trisector_point(tri, tr, roots[2 * s + 1])
                            # drop roots that round-off made meaningless (a near-singular cut: the
                            # slide plane nearly perpendicular to the centres' plane, as in a
                            # lattice jittered by 1e-6; such a "root" was a radius off its balls),
                            # as offer_roots does
                            tol_r = wp.float64(1.0e-7) * (tri.scale + wp.abs(tr))
                            if wp.abs(wp.length(p - C) - rc - tr) > tol_r or wp.abs(wp.length(p - A) - ra - tr) > tol_r:
                                continue
                            y = wp.dot(p - p0, w)
                            if y <= wp.float64(1.0e-12) * (ra + rb + wp.length(B - A) + wp.abs(t0)):
                                continue
                            if y < best:
                                best = y
                                bc = c
                                bt = tr
                                bmu = roots[2 * s + 1]
        if bc >= 0:
            need = ra + rmax + two * wp.max(bt, t0)
            if need <= R * (one + wp.float64(1.0e-12)) or R >= r_all:
                return wp.vec4d(wp.float64(bc), bt, bmu, best)
            if need > r_cap:
                # the first contact is a big sphere: leave it to the uncapped pass (which grows
                # to r_all, where every ball is searched; a sphere tangent to two balls of a
                # nearly collinear set can meet its third ball only at t >> r_all)
                if r_cap < r_all:
                    break
            R = wp.min(wp.max(need * (one + wp.float64(1.0e-9)), R * wp.float64(1.25)), r_all)
        else:
            if R >= r_cap:
                break
            R = wp.min(R * two, r_cap)
    return wp.vec4d(wp.float64(-1.0), wp.float64(0.0), wp.float64(0.0), wp.float64(0.0))


@wp.kernel
def seed_edges(
    g: BallGrid,
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    active: wp.array(dtype=int),
    rmax: wp.float64,
    r_all: wp.float64,
    ids: wp.array(dtype=int),
    nearest: wp.array(dtype=int),
    gap: wp.array(dtype=wp.float64),
    out_c: wp.array(dtype=int),
    out_p: wp.array(dtype=wp.vec3d),
    out_t: wp.array(dtype=wp.float64),
):
    """For ball i = ids[tid] and its nearest ball j: an empty sphere tangent to i, j and a third
    ball c (outputs indexed by i)."""
    i = ids[wp.tid()]
    out_c[i] = -1
    j = nearest[i]
    if j < 0:
        return
    A = centers[i]
    B = centers[j]
    u = wp.normalize(B - A)
    t0 = gap[i] * wp.float64(0.5)
    p0 = A + (radii[i] + t0) * u
    # a direction perpendicular to u
    ax = wp.vec3d(wp.float64(1.0), wp.float64(0.0), wp.float64(0.0))
    if wp.abs(u[0]) > wp.float64(0.6):
        ax = wp.vec3d(wp.float64(0.0), wp.float64(1.0), wp.float64(0.0))
    w1 = wp.normalize(wp.cross(u, ax))
    w2 = wp.cross(u, w1)
    for k in range(8):
        w = w1
        if k % 4 == 1:
            w = -w1
        elif k % 4 == 2:
            w = w2
        elif k % 4 == 3:
            w = -w2
        # a seed may come from any direction: look near in all four first, then everywhere
        r_cap = r_all
        if k < 4:
            r_cap = wp.min(r_all, wp.float64(4.0) * (radii[i] + rmax + wp.max(t0, wp.float64(0.0))) + wp.float64(4.0) * g.h)
        r = slide_face(g, centers, radii, active, rmax, r_all, i, j, p0, t0, w, r_cap)
        c = int(r[0])
        if c >= 0:
            tri = make_trisector(A, radii[i], B, radii[j], centers[c], radii[c])
            if tri.kind == TRI_NONE:
                continue  # first contact on the line of i and j (a circle edge): another direction
            # the slide's own root (t, mu) on this trisector: re-solving the cut here and picking
            # a root by its slide coordinate took the wrong one where both lie at one coordinate
            # (nearly coplanar sets, a lattice jittered by 1e-6: a seed a radius off its balls, and
            # traces from it met spheres that balls entered by half their radius)
            out_c[i] = c
            out_t[i] = r[1]
            out_p[i] = trisector_point(tri, r[1], r[2])
            return


@wp.func
def hull_clear(
    g: BallGrid,
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    active: wp.array(dtype=int),
    rmax: wp.float64,
    a: int,
    b: int,
    c: int,
    skip0: int,
    skip1: int,
    tri: Trisector,
    s0: wp.float64,
    dir: wp.float64,
    D: wp.float64,
    t0: wp.float64,
    mu0: wp.float64,
    t_cap: wp.float64,
    reach_cap: wp.float64,
) -> bool:
    """True if no ball but a, b, c, ``skip0``, ``skip1`` can enter a sphere of the arc from s0,
    D along dir: the cheap certificate of a verified edge (a diagram update, see trace_from).

    The arc is one piece: in the (t, mu) plane it lies in the triangle of its ends and end
    tangents, or in its (t, mu) rectangle (:func:`piece_hull`); a ball can enter one of its
    spheres only where the linear form of :func:`corner_in` is negative at a corner. Every ball
    the four corner spheres can reach is tested; False (unknown: trace in full) at the first
    that passes, or where the arc is not a short convex piece (an ellipse arc over pi / 2, a
    radius above ``t_cap``, a corner reach above ``reach_cap``)."""
    zero = wp.float64(0.0)
    if tri.kind == TRI_ELLIPSE and D > wp.float64(1.5707963267948966):
        return False
    send = s0 + dir * D
    t1 = trisector_t_at(tri, send)
    mu1 = trisector_mu_at(tri, send)
    R = range_on_arc(tri, s0, dir, D, t0, t1, mu0, mu1)
    if R[1] > t_cap:
        return False
    A = centers[a]
    ra = radii[a]
    M = corner_table(tri, A, ra, piece_hull(tri, s0, dir, wp.float64(4.0) * D, 0, t0, mu0, t1, mu1, R))
    Dl = corner_excess(A, ra, M)
    lo = wp.vec3d(F64_INF, F64_INF, F64_INF)
    hi = -lo
    for k in range(4):
        tc = M[k][3]
        rr = wp.max(tc * tc, (rmax + tc) * (rmax + tc)) + Dl[k]
        if rr > zero:
            reach = wp.sqrt(rr)
            if reach > reach_cap:
                return False
            pc = wp.vec3d(M[k][0], M[k][1], M[k][2])
            lo = wp.min(lo, pc - wp.vec3d(reach, reach, reach))
            hi = wp.max(hi, pc + wp.vec3d(reach, reach, reach))
    if lo[0] > hi[0]:
        return True
    c0 = cells_of(g, lo - g.lower)
    c1 = cells_of(g, hi - g.lower)
    for kk in range(c0[2], c1[2] + 1):
        for jj in range(c0[1], c1[1] + 1):
            for ii in range(c0[0], c1[0] + 1):
                cell = (kk * g.ny + jj) * g.nx + ii
                if g.cell_start[cell] == g.cell_start[cell + 1]:
                    continue  # no balls
                if not corner_cell(M, Dl, cell_box_lo(g, ii, jj, kk), cell_box_hi(g, ii, jj, kk), rmax):
                    continue
                for q in range(g.cell_start[cell], g.cell_start[cell + 1]):
                    se = g.cell_spheres[q]
                    if corner_in(M, Dl, wp.vec3d(se[0], se[1], se[2]), se[3]):
                        e = g.cell_balls[q]
                        if e != a and e != b and e != c and e != skip0 and e != skip1 and active[e] != 0:
                            return False
    return True


@wp.kernel
def trace_from(
    g: BallGrid,
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    active: wp.array(dtype=int),
    rmax: wp.float64,
    r_all: wp.float64,
    triples: wp.array(dtype=wp.vec3i),
    excl: wp.array(dtype=int),
    start_p: wp.array(dtype=wp.vec3d),
    start_t: wp.array(dtype=wp.float64),
    dir_in: wp.array(dtype=wp.float64),
    r_guess: wp.float64,
    hint_p: wp.array(dtype=wp.vec3d),
    hint_t: wp.array(dtype=wp.float64),
    verify_end: wp.array(dtype=int),
    out_e: wp.array(dtype=int),
    out_p: wp.array(dtype=wp.vec3d),
    out_t: wp.array(dtype=wp.float64),
    out_flags: wp.array(dtype=int),
    out_work: wp.array(dtype=wp.vec2i),
    base: int,
):
    """Trace the edge ``triples[i]`` (i = ``base`` + the thread id: a part of the items, launched
    without array views) from the tangent sphere (start_p, start_t) to the next vertex.

    Direction: away from ball ``excl[i]`` (the fourth ball of the start vertex) when it is >= 0,
    else ``dir_in[i]`` (+1 or -1 along the curve parameter). ``hint_p/hint_t[i]``: the sphere
    where the arc is expected to end (``hint_t = F64_INF``: none); it only sets the first segment,
    the search stays certified. ``verify_end[i]`` >= 0 (with a hint, a diagram update): the ball
    of the expected end vertex, which is known to be empty, as the start is; the end is confirmed
    cheaply if it can be (:func:`trace_edge`), else the edge is traced as usual.
    out_flags bits: 1 degenerate (another ball tangent at the found point), 2 open trisector,
    4 ellipse trisector, 8 no trisector, 16 traced towards decreasing parameter, 32 an ellipse
    arc that reached the far radius (an unbounded end, as on an open branch), 64 the expected end
    confirmed (out_p, out_t are the hint's).
    """
    i = wp.tid() + base
    tr3 = triples[i]
    a = tr3[0]
    b = tr3[1]
    c = tr3[2]
    A = centers[a]
    ra = radii[a]
    tri = make_trisector(A, ra, centers[b], radii[b], centers[c], radii[c])
    out_e[i] = -1
    if tri.kind == TRI_NONE:
        out_flags[i] = 8
        return
    p = start_p[i]
    t0 = start_t[i]
    mu0 = wp.dot(p - tri.o, tri.nh)
    s0 = trisector_param(tri, t0, mu0)
    d = excl[i]
    dir = dir_in[i]
    if d >= 0:
        ud = wp.normalize(p - centers[d])
        ua = wp.normalize(p - A)
        tg = trisector_tangent(tri, t0, mu0)
        if wp.dot(ud - ua, tg) >= wp.float64(0.0):
            dir = wp.float64(1.0)
        else:
            dir = wp.float64(-1.0)
    # an expected end point (hint_t < inf): its curve parameter bounds the first segment
    D_hint = wp.float64(-1.0)
    early = int(0)
    if hint_t[i] <= -F64_INF:
        early = 1  # expected to be unbounded: the tail test from the first climbing segment on
    elif hint_t[i] < F64_INF:
        th = hint_t[i]
        sh = trisector_param(tri, th, wp.dot(hint_p[i] - tri.o, tri.nh))
        dh = dir * (sh - s0)
        if tri.kind == TRI_ELLIPSE:
            dh = dh - TWO_PI * wp.floor(dh / TWO_PI)
        sc = wp.float64(1.0)
        if tri.kind == TRI_OPEN:
            sc = tri.scale + wp.abs(s0)
        if dh > wp.float64(1.0e-7) * sc:
            D_hint = dh * wp.float64(1.0 + 1.0e-6) + wp.float64(1.0e-9) * sc
    skip_end = int(-1)
    vb = verify_end[i]
    if D_hint > wp.float64(0.0) and vb >= 0 and d >= 0:
        # the expected end ball must enter there in the direction of travel, clearly (a rate of
        # 1e-6 per unit length: under a base plane two spheres of ~4e4 on one open branch, 2e3
        # apart, got rates of round-off size, and an arc that is no edge was confirmed)
        pw = hint_p[i]
        tgw = wp.normalize(trisector_tangent(tri, hint_t[i], wp.dot(pw - tri.o, tri.nh)))
        if wp.dot(wp.normalize(pw - centers[vb]) - wp.normalize(pw - A), tgw) * dir < -wp.float64(1.0e-6):
            skip_end = vb
    res = TraceResult()
    res.e = -1
    clear = bool(False)
    if skip_end >= 0:  # (a nested if: Warp would evaluate hull_clear in "skip_end >= 0 and ...")
        clear = hull_clear(g, centers, radii, active, rmax, a, b, c, d, skip_end, tri, s0, dir, D_hint, t0,
                           mu0, FAR_FACTOR * r_all, wp.float64(4.0) * (r_guess + rmax))
    if clear:
        res.verified = 1  # the one-piece certificate: no solve needed
    else:
        res = trace_edge(g, centers, radii, active, rmax, a, b, c, tri, s0, t0, mu0, dir, d, r_all, r_guess,
                         D_hint, skip_end, early)
    work = wp.vec2i(res.nsolve, res.niter)
    if res.verified == 2:
        res = trace_edge(g, centers, radii, active, rmax, a, b, c, tri, s0, t0, mu0, dir, d, r_all, r_guess,
                         D_hint, -1, early)
        work = work + wp.vec2i(res.nsolve, res.niter)
    out_work[i] = work
    flags = int(2)
    if tri.kind == TRI_ELLIPSE:
        flags = 4
    if dir < wp.float64(0.0):
        flags = flags | 16
    if res.far != 0:
        flags = flags | 32
    if res.verified == 1:
        out_e[i] = vb
        out_t[i] = hint_t[i]
        out_p[i] = hint_p[i]
        flags = flags | 64
    elif res.e >= 0:
        out_e[i] = res.e
        out_t[i] = res.t
        out_p[i] = trisector_point(tri, res.t, res.mu)
        flags = flags | res.degenerate
    out_flags[i] = flags


@wp.func
def sort4(q: wp.vec4i) -> wp.vec4i:
    a = q[0]
    b = q[1]
    c = q[2]
    d = q[3]
    if a > b:
        x = a
        a = b
        b = x
    if c > d:
        x = c
        c = d
        d = x
    if a > c:
        x = a
        a = c
        c = x
    if b > d:
        x = b
        b = d
        d = x
    if b > c:
        x = b
        b = c
        c = x
    return wp.vec4i(a, b, c, d)


@wp.func
def tangency_residual(centers: wp.array(dtype=wp.vec3d), radii: wp.array(dtype=wp.float64), q: wp.vec4i,
                      p: wp.vec3d, t: wp.float64) -> wp.float64:
    """Largest |d(p, ball) - t| over the four balls of q."""
    res = wp.float64(0.0)
    for k in range(4):
        res = wp.max(res, wp.abs(wp.length(p - centers[q[k]]) - radii[q[k]] - t))
    return res


@wp.func
def polish_vertex(centers: wp.array(dtype=wp.vec3d), radii: wp.array(dtype=wp.float64), q: wp.vec4i,
                  p: wp.vec3d, t: wp.float64, reach: wp.float64) -> wp.vec4d:
    """Newton steps on the four tangency equations ``|p - c_k| - r_k - t = 0`` of quadruple q
    from the sphere (p, t); returns the iterate (p, t) of smallest largest residual among 8
    steps, within ``reach`` (|dp| + |dt|) of the start.

    A trisector solve can lose digits that the problem itself does not: a sphere ~1e5 x the size
    of three close balls, tangent to a fourth one far away (two clusters 1e4 apart), came out with
    residuals 2e-4 and 36 off in t, where the equations fix it to ~1e-6 (traced from there, edges
    missed balls and a whole cluster got spheres that were not empty). The equations in (p, t)
    are evaluated to round-off whatever the system. The residual is not monotone on the way (the
    system is ill-conditioned there: the first step raised it 0.0002 -> 0.003 and the second
    brought it to 2e-10), so the best iterate is kept, not the last."""
    c0 = centers[q[0]]
    c1 = centers[q[1]]
    c2 = centers[q[2]]
    c3 = centers[q[3]]
    r0 = radii[q[0]]
    r1 = radii[q[1]]
    r2 = radii[q[2]]
    r3 = radii[q[3]]
    zero = wp.float64(0.0)
    best = tangency_residual(centers, radii, q, p, t)
    bp = p
    bt = t
    x = p
    y = t
    for _ in range(8):
        d0 = wp.length(x - c0)
        d1 = wp.length(x - c1)
        d2 = wp.length(x - c2)
        d3 = wp.length(x - c3)
        if d0 == zero or d1 == zero or d2 == zero or d3 == zero:
            break
        u0 = (x - c0) / d0
        f0 = d0 - r0 - y
        # F_k + u_k . dx - dy = 0: dy = F_0 + u_0 . dx, (u_0 - u_k) . dx = F_k - F_0
        m = wp.matrix_from_rows(u0 - (x - c1) / d1, u0 - (x - c2) / d2, u0 - (x - c3) / d3)
        if wp.determinant(m) == zero:
            break
        dx = wp.inverse(m) * wp.vec3d((d1 - r1 - y) - f0, (d2 - r2 - y) - f0, (d3 - r3 - y) - f0)
        x = x + dx
        y = y + f0 + wp.dot(u0, dx)
        if not (wp.length(x - p) + wp.abs(y - t) <= reach):
            break  # (also NaN)
        res = tangency_residual(centers, radii, q, x, y)
        if res < best:
            best = res
            bp = x
            bt = y
    return wp.vec4d(bp[0], bp[1], bp[2], bt)


@wp.kernel
def ellipse_points(
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    triples: wp.array(dtype=wp.vec3i),
    out_p: wp.array2d(dtype=wp.vec3d),
    out_t: wp.array2d(dtype=wp.float64),
):
    """Points of the trisector of ``triples[i]`` where it is an ellipse: ``out_p[i, k]``, ``out_t[i,
    k]`` for the k = 0..K-1 angles pi + 2 pi k / K (k = 0: the smallest sphere); ``out_t`` = F64_INF
    where the trisector is not an ellipse. Trace starts for a search of vertex-less closed edges
    (any empty sphere of such an edge is one)."""
    i = wp.tid()
    tr3 = triples[i]
    A = centers[tr3[0]]
    tri = make_trisector(A, radii[tr3[0]], centers[tr3[1]], radii[tr3[1]], centers[tr3[2]], radii[tr3[2]])
    K = out_t.shape[1]
    for k in range(K):
        out_t[i, k] = F64_INF
        if tri.kind == TRI_ELLIPSE:
            s = wp.float64(0.5) * TWO_PI + TWO_PI * wp.float64(k) / wp.float64(K)
            t = trisector_t_at(tri, s)
            out_t[i, k] = t
            out_p[i, k] = trisector_point(tri, t, trisector_mu_at(tri, s))


@wp.kernel
def canonicalize_vertices(
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    quads: wp.array(dtype=wp.vec4i),
    p_in: wp.array(dtype=wp.vec3d),
    t_in: wp.array(dtype=wp.float64),
    jump_tol: wp.float64,
    quads_out: wp.array(dtype=wp.vec4i),
    root_out: wp.array(dtype=int),
    p_out: wp.array(dtype=wp.vec3d),
    t_out: wp.array(dtype=wp.float64),
    base: int,
):
    """Sort each quadruple (i = ``base`` + the thread id) and recompute its tangent sphere from
    one canonical system, so that a vertex found along different edges has bitwise-identical
    coordinates; root_out is 0 for the root of smaller t (equal t to 1e-9: lower along ROOT_AXIS)
    of the canonical system, else 1 (-1: none). The root nearest the given sphere is taken, and only within ``jump_tol`` x (scale + |t|) of it: a polish
    (1e-6) for traced vertices, a re-solve (larger) for the vertices of moved balls."""
    i = wp.tid() + base
    q = sort4(quads[i])
    quads_out[i] = q
    p = p_in[i]
    t = t_in[i]
    root_out[i] = -1
    p_out[i] = p
    t_out[i] = t
    best_res = F64_INF
    for perm in range(4):
        # the triple leaves out q[3 - perm]
        ia = q[0]
        ib = q[1]
        ic = q[2]
        ie = q[3]
        if perm == 1:
            ic = q[3]
            ie = q[2]
        elif perm == 2:
            ib = q[2]
            ic = q[3]
            ie = q[1]
        elif perm == 3:
            ia = q[1]
            ib = q[2]
            ic = q[3]
            ie = q[0]
        A = centers[ia]
        tri = make_trisector(A, radii[ia], centers[ib], radii[ib], centers[ic], radii[ic])
        if tri.kind == TRI_NONE:
            continue
        roots = tangent_to_fourth(tri, A, radii[ia], centers[ie], radii[ie])
        if roots[0] == F64_INF and roots[2] == F64_INF:
            continue
        # order the two roots canonically: by radius, and two roots of one radius (to 1e-9: the
        # mirror pair of four coplanar centres) along a fixed generic direction. The trisector
        # parameter mu is not a tie-break: it depends on which of the four systems is solved, and
        # round-off orders equal radii either way, so a mirror pair could get one key (merged)
        t1 = roots[0]
        m1 = roots[1]
        t2 = roots[2]
        m2 = roots[3]
        p1 = trisector_point(tri, t1, m1)
        p2 = p1
        if t2 != F64_INF:
            p2 = trisector_point(tri, t2, m2)
            swap = t2 < t1
            if wp.abs(t2 - t1) <= wp.float64(1.0e-9) * (tri.scale + wp.abs(t1) + wp.abs(t2)):
                swap = wp.dot(p2 - p1, ROOT_AXIS) < wp.float64(0.0)
            if swap:
                t1 = roots[2]
                m1 = roots[3]
                t2 = roots[0]
                m2 = roots[1]
                pt = p1
                p1 = p2
                p2 = pt
        d1 = wp.length(p1 - p) + wp.abs(t1 - t)
        d2 = F64_INF
        if t2 != F64_INF:
            d2 = wp.length(p2 - p) + wp.abs(t2 - t)
        tt = t1
        pq = p1
        rt = 0
        if d1 > d2:
            tt = t2
            pq = p2
            rt = 1
        # the root must be admissible and tangent to all four balls
        rmin4 = wp.min(wp.min(radii[q[0]], radii[q[1]]), wp.min(radii[q[2]], radii[q[3]]))
        if not root_admissible(tri, tt, rmin4):
            continue
        res = tangency_residual(centers, radii, q, pq, tt)
        if res > wp.float64(1.0e-7) * (tri.scale + wp.abs(tt)):
            continue
        # keep the first system whose tangency residual is at round-off (1e-12), else the
        # best-conditioned of the four (smallest residual); the choice depends only on the sorted
        # quadruple, so it is canonical
        # a polish, never a jump: in degenerate (cospherical) input a singular system's "root" can
        # be another sphere of a one-parameter family
        if wp.length(pq - p) + wp.abs(tt - t) > jump_tol * (tri.scale + wp.abs(t)):
            continue
        if res < best_res:
            best_res = res
            p_out[i] = pq
            t_out[i] = tt
            root_out[i] = rt
        if best_res <= wp.float64(1.0e-12) * (tri.scale + wp.abs(tt)):
            break  # a residual at round-off already (most vertices): this system is kept
    tb = t_out[i]
    if best_res > wp.float64(1.0e-12) * wp.abs(tb):  # (cheap first test: most vertices stop here)
        qs = wp.float64(0.0)  # the quadruple's size
        for k in range(4):
            qs = wp.max(qs, wp.length(centers[q[k]] - centers[q[0]]) + radii[q[k]])
        if best_res > wp.float64(1.0e-12) * (qs + wp.abs(tb)):
            # no system reached round-off (or none was accepted: the traced sphere is kept):
            # polish on the tangency equations themselves
            pv = polish_vertex(centers, radii, q, p_out[i], tb, wp.float64(1.0e-3) * (qs + wp.abs(tb)))
            p_out[i] = wp.vec3d(pv[0], pv[1], pv[2])
            t_out[i] = pv[3]


# ----------------------------------------------------------------------------------------------
# edge geometry


@wp.func
def edge_arc(
    tri: Trisector,
    pv0: wp.vec3d,
    tv0: wp.float64,
    has0: int,
    pv1: wp.vec3d,
    tv1: wp.float64,
    has1: int,
    dir: wp.float64,
    t_far: wp.float64,
) -> wp.vec3d:
    """(s_start, delta, dir) of an edge's arc in the trisector parameter; an open end with no
    vertex is cut where the sphere radius reaches ``t_far``; a vertex-less ellipse is a full turn."""
    zero = wp.float64(0.0)
    if tri.kind == TRI_ELLIPSE:
        if has0 == 0:
            return wp.vec3d(zero, TWO_PI, wp.float64(1.0))
        s0 = trisector_param(tri, tv0, wp.dot(pv0 - tri.o, tri.nh))
        if has1 == 0:
            return wp.vec3d(s0, TWO_PI, dir)
        s1 = trisector_param(tri, tv1, wp.dot(pv1 - tri.o, tri.nh))
        dl = dir * (s1 - s0)
        dl = dl - TWO_PI * wp.floor(dl / TWO_PI)
        if dl <= wp.float64(1.0e-12):
            dl = TWO_PI
        return wp.vec3d(s0, dl, dir)
    # open branch: |mu| where t = t_far
    gf = tri.alpha * t_far * t_far + wp.float64(2.0) * tri.beta * t_far + tri.gamma
    mfar = wp.sqrt(wp.max(gf, zero))
    if has0 == 0:
        return wp.vec3d(-mfar, wp.float64(2.0) * mfar, wp.float64(1.0))
    s0 = wp.dot(pv0 - tri.o, tri.nh)
    s1 = dir * wp.max(mfar, wp.abs(s0))
    if has1 != 0:
        s1 = wp.dot(pv1 - tri.o, tri.nh)
    return wp.vec3d(s0, wp.max(dir * (s1 - s0), zero), dir)


@wp.struct
class EdgeArc:
    tri: Trisector
    arc: wp.vec3d  # (s_start, delta, dir), see :func:`edge_arc`


@wp.func
def edge_geometry(
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    triples: wp.array(dtype=wp.vec3i),
    ev: wp.array(dtype=wp.vec2i),
    edirs: wp.array(dtype=wp.float64),
    vp: wp.array(dtype=wp.vec3d),
    vt: wp.array(dtype=wp.float64),
    i: int,
    t_far: wp.float64,
) -> EdgeArc:
    """Trisector and arc of edge i (end vertices ev[i], -1 for none)."""
    tr3 = triples[i]
    out = EdgeArc()
    out.tri = make_trisector(centers[tr3[0]], radii[tr3[0]], centers[tr3[1]], radii[tr3[1]], centers[tr3[2]], radii[tr3[2]])
    if out.tri.kind == TRI_NONE:
        return out
    v = ev[i]
    has0 = int(0)
    has1 = int(0)
    p0 = wp.vec3d()
    p1 = wp.vec3d()
    t0 = wp.float64(0.0)
    t1 = wp.float64(0.0)
    if v[0] >= 0:
        has0 = 1
        p0 = vp[v[0]]
        t0 = vt[v[0]]
    if v[1] >= 0:
        has1 = 1
        p1 = vp[v[1]]
        t1 = vt[v[1]]
    out.arc = edge_arc(out.tri, p0, t0, has0, p1, t1, has1, edirs[i], t_far)
    return out


@wp.kernel
def edge_points_at_radius(
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    triples: wp.array(dtype=wp.vec3i),
    ev: wp.array(dtype=wp.vec2i),
    edirs: wp.array(dtype=wp.float64),
    vp: wp.array(dtype=wp.vec3d),
    vt: wp.array(dtype=wp.float64),
    radius: wp.float64,
    t_far: wp.float64,
    out_p: wp.array2d(dtype=wp.vec3d),
    out_n: wp.array(dtype=int),
):
    """Points of edge i whose tangent sphere has radius ``radius`` (0, 1 or 2 of them)."""
    i = wp.tid()
    out_n[i] = 0
    ea = edge_geometry(centers, radii, triples, ev, edirs, vp, vt, i, wp.max(t_far, radius * wp.float64(2.0)))
    tri = ea.tri
    if tri.kind == TRI_NONE:
        return
    arc = ea.arc
    if tri.kind == TRI_OPEN and ev[i][1] < 0:
        arc[1] = F64_INF
    cnt = int(0)
    for k in range(2):
        s = wp.float64(0.0)
        ok = False
        if tri.kind == TRI_ELLIPSE:
            cth = (radius - tri.tc) / tri.at
            if cth >= wp.float64(-1.0) and cth <= wp.float64(1.0):
                th = wp.acos(cth)
                s = th
                if k == 1:
                    s = -th
                ok = True
                if k == 1 and th == wp.float64(0.0):
                    ok = False
        else:
            g = tri.alpha * radius * radius + wp.float64(2.0) * tri.beta * radius + tri.gamma
            if g >= wp.float64(0.0) and tri.alpha * radius + tri.beta >= wp.float64(0.0):
                s = wp.sqrt(g)
                if k == 1:
                    s = -s
                ok = True
                if k == 1 and g == wp.float64(0.0):
                    ok = False
        if not ok:
            continue
        u = arc[2] * (s - arc[0])
        if tri.kind == TRI_ELLIPSE:
            u = u - TWO_PI * wp.floor(u / TWO_PI)
        if u >= wp.float64(0.0) and u <= arc[1]:
            out_p[i, cnt] = trisector_point(tri, radius, trisector_mu_at(tri, s))
            cnt += 1
    out_n[i] = cnt


@wp.kernel
def edge_bezier_pieces(
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    triples: wp.array(dtype=wp.vec3i),
    ev: wp.array(dtype=wp.vec2i),
    edirs: wp.array(dtype=wp.float64),
    vp: wp.array(dtype=wp.vec3d),
    vt: wp.array(dtype=wp.float64),
    t_far: wp.float64,
    pieces: int,
    out_p: wp.array2d(dtype=wp.vec3d),
    out_w: wp.array(dtype=wp.float64),
):
    """Rational quadratic Bézier piece j of edge i (tid = i * pieces + j): P0, P1, P2, weight."""
    tid = wp.tid()
    i = tid / pieces
    j = tid - i * pieces
    out_w[tid] = wp.float64(-1.0)
    ea = edge_geometry(centers, radii, triples, ev, edirs, vp, vt, i, t_far)
    tri = ea.tri
    if tri.kind == TRI_NONE:
        return
    arc = ea.arc
    dir = arc[2]
    sa = arc[0] + dir * arc[1] * wp.float64(j) / wp.float64(pieces)
    sb = arc[0] + dir * arc[1] * wp.float64(j + 1) / wp.float64(pieces)
    sm = wp.float64(0.5) * (sa + sb)
    ta = trisector_t_at(tri, sa)
    tb = trisector_t_at(tri, sb)
    tm = trisector_t_at(tri, sm)
    P0 = trisector_point(tri, ta, trisector_mu_at(tri, sa))
    P2 = trisector_point(tri, tb, trisector_mu_at(tri, sb))
    M = trisector_point(tri, tm, trisector_mu_at(tri, sm))
    T0 = trisector_tangent(tri, ta, trisector_mu_at(tri, sa)) * dir
    T2 = trisector_tangent(tri, tb, trisector_mu_at(tri, sb)) * dir
    # P1 = P0 + x T0 = P2 - y T2 (least squares in the plane of the arc)
    a11 = wp.dot(T0, T0)
    a12 = wp.dot(T0, T2)
    a22 = wp.dot(T2, T2)
    dP = P2 - P0
    b1 = wp.dot(T0, dP)
    b2 = wp.dot(T2, dP)
    det = a11 * a22 - a12 * a12
    P1 = wp.float64(0.5) * (P0 + P2)
    w = wp.float64(1.0)
    if wp.abs(det) > wp.float64(1.0e-14) * a11 * a22:
        x = (b1 * a22 - b2 * a12) / det
        P1 = P0 + x * T0
        # barycentric coordinates of M in (P0, P1, P2): M - P1 = u (P0 - P1) + v (P2 - P1)
        e0 = P0 - P1
        e2 = P2 - P1
        dm = M - P1
        c11 = wp.dot(e0, e0)
        c12 = wp.dot(e0, e2)
        c22 = wp.dot(e2, e2)
        d1 = wp.dot(e0, dm)
        d2 = wp.dot(e2, dm)
        dd = c11 * c22 - c12 * c12
        if dd > wp.float64(0.0):
            uu = (d1 * c22 - d2 * c12) / dd
            vv = (d2 * c11 - d1 * c12) / dd
            t1b = wp.float64(1.0) - uu - vv
            if uu > wp.float64(0.0) and vv > wp.float64(0.0):
                w = t1b / (wp.float64(2.0) * wp.sqrt(uu * vv))
    out_p[tid, 0] = P0
    out_p[tid, 1] = P1
    out_p[tid, 2] = P2
    out_w[tid] = w


@wp.kernel
def vertices_entered(
    g: BallGrid,
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    active: wp.array(dtype=int),
    rmax: wp.float64,
    first_new: int,
    vp: wp.array(dtype=wp.vec3d),
    vt: wp.array(dtype=wp.float64),
    tol: wp.float64,
    entered: wp.array(dtype=int),
):
    """entered[v] = 1 when an active ball of index >= first_new enters the empty sphere of v by
    more than tol x (rmax + |t|) (tangent balls, its generators, do not count)."""
    v = wp.tid()
    P = vp[v]
    t = vt[v]
    R = t + rmax
    entered[v] = 0
    if R <= wp.float64(0.0):
        return
    lo = P - wp.vec3d(R, R, R) - g.lower
    hi = P + wp.vec3d(R, R, R) - g.lower
    # no ball of a cell can enter where P lies outside the box of its balls and at least max(t, 0)
    # from it (|c_x - P| - r_x >= that distance; an empty cell's box is empty)
    tp = wp.max(t, wp.float64(0.0))
    t2 = tp * tp * wp.float64(1.0 + 1.0e-12)
    c0 = cells_of(g, lo)
    c1 = cells_of(g, hi)
    for kk in range(c0[2], c1[2] + 1):
        for jj in range(c0[1], c1[1] + 1):
            for ii in range(c0[0], c1[0] + 1):
                cell = (kk * g.ny + jj) * g.nx + ii
                dbox = box_dist2(g.cell_lo[cell], g.cell_hi[cell], P)
                if dbox > wp.float64(0.0) and dbox >= t2:
                    continue
                for q in range(g.cell_start[cell], g.cell_start[cell + 1]):
                    se = g.cell_spheres[q]
                    if wp.length(wp.vec3d(se[0], se[1], se[2]) - P) - se[3] < t - tol * (rmax + wp.abs(t)):
                        e = g.cell_balls[q]
                        if e >= first_new and active[e] != 0:
                            entered[v] = 1
                            return


@wp.kernel
def list_tangent_balls(
    g: BallGrid,
    active: wp.array(dtype=int),
    rmax: wp.float64,
    vp: wp.array(dtype=wp.vec3d),
    vt: wp.array(dtype=wp.float64),
    tol: wp.float64,
    out_balls: wp.array2d(dtype=int),
    out_count: wp.array(dtype=int),
):
    """The active balls tangent to the sphere of v to tol x (rmax + |t|) (|gap| within it):
    out_count[v] of them, the first out_balls.shape[1] in out_balls[v] (in grid order)."""
    v = wp.tid()
    P = vp[v]
    t = vt[v]
    tl = tol * (rmax + wp.abs(t))
    R = t + rmax + tl
    kmax = out_balls.shape[1]
    k = int(0)
    if R > wp.float64(0.0):
        lo = P - wp.vec3d(R, R, R) - g.lower
        hi = P + wp.vec3d(R, R, R) - g.lower
        c0 = cells_of(g, lo)
        c1 = cells_of(g, hi)
        for kk in range(c0[2], c1[2] + 1):
            for jj in range(c0[1], c1[1] + 1):
                for ii in range(c0[0], c1[0] + 1):
                    cell = (kk * g.ny + jj) * g.nx + ii
                    for q in range(g.cell_start[cell], g.cell_start[cell + 1]):
                        se = g.cell_spheres[q]
                        gap = wp.length(wp.vec3d(se[0], se[1], se[2]) - P) - se[3] - t
                        if wp.abs(gap) <= tl:
                            e = g.cell_balls[q]
                            if active[e] != 0:
                                if k < kmax:
                                    out_balls[v, k] = e
                                k = k + 1
    out_count[v] = k


# ----------------------------------------------------------------------------------------------
# the walk at infinity: the far sphere (radius T = FAR_FACTOR x extent) tangent to three balls
#
# Edges that reach the far radius cross the boundary of the union of the balls inflated by T. That
# boundary is connected (every inflated ball contains the centre of the set, so the union is
# star-shaped); its graph -- crossings (spheres of radius T tangent to three balls) joined by arcs
# (tangent to two balls: circles) -- need not be: small balls on a big one whose cells meet only
# far out make a part of it of their own, inside the big ball's patch. Walking it from the known
# crossings finds every edge of their parts that reaches infinity, including those of vertices
# that no finite edge connects to the rest (the huge spheres above and below a nearly flat set of
# balls); the other parts are started from crossings of balls with no edge (``_loop_pass``).


@wp.func
def far_mu(tri: Trisector, T: wp.float64) -> wp.float64:
    """|mu| of the trisector's points at radius T (-1 when it has none)."""
    g = (tri.alpha * T + wp.float64(2.0) * tri.beta) * T + tri.gamma
    if tri.kind == TRI_NONE or g < wp.float64(0.0):
        return wp.float64(-1.0)
    return wp.sqrt(g)


@wp.func
def far_slack(
    g: BallGrid, centers: wp.array(dtype=wp.vec3d), radii: wp.array(dtype=wp.float64),
    active: wp.array(dtype=int), rmax: wp.float64, P: wp.vec3d, T: wp.float64, a: int, b: int, c: int,
) -> wp.float64:
    """min(0, min over active balls other than a, b, c of |P - x| - r_x - T): 0 when the sphere
    (P, T) is empty. Only blocks of the grid the sphere reaches are visited."""
    best = wp.float64(0.0)
    nbx = (g.nx + 3) / 4
    nby = (g.ny + 3) / 4
    nbz = (g.nz + 3) / 4
    reach = T + rmax
    for kb in range(nbz):
        for jb in range(nby):
            for ib in range(nbx):
                bid = (kb * nby + jb) * nbx + ib
                blo = grid_box_lo(g, ib * 4, jb * 4, kb * 4, g.block_lo, bid)
                bhi = grid_box_hi(g, wp.min(ib * 4 + 3, g.nx - 1), wp.min(jb * 4 + 3, g.ny - 1),
                                  wp.min(kb * 4 + 3, g.nz - 1), g.block_hi, bid)
                if box_dist2(blo, bhi, P) >= reach * reach:
                    continue
                for kk in range(kb * 4, wp.min(kb * 4 + 4, g.nz)):
                    for jj in range(jb * 4, wp.min(jb * 4 + 4, g.ny)):
                        for ii in range(ib * 4, wp.min(ib * 4 + 4, g.nx)):
                            if box_dist2(cell_box_lo(g, ii, jj, kk), cell_box_hi(g, ii, jj, kk), P) >= reach * reach:
                                continue
                            cell = (kk * g.ny + jj) * g.nx + ii
                            for q in range(g.cell_start[cell], g.cell_start[cell + 1]):
                                e = g.cell_balls[q]
                                if e == a or e == b or e == c or active[e] == 0:
                                    continue
                                best = wp.min(best, wp.length(P - centers[e]) - radii[e] - T)
    return best


@wp.kernel
def locate_far_crossings(
    g: BallGrid,
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    active: wp.array(dtype=int),
    rmax: wp.float64,
    triples: wp.array(dtype=wp.vec3i),
    T: wp.float64,
    tol: wp.float64,
    out_p: wp.array(dtype=wp.vec3d),
    out_ok: wp.array(dtype=int),
    out_dir: wp.array(dtype=wp.float64),
    out_kind: wp.array(dtype=int),
):
    """The two points of radius T on the trisector of (sorted) ``triples[i]``: out index 2i + side
    (side 1: mu > 0); ok = 1 where the sphere there is empty (not checked when tol < 0); dir = the
    inward direction of the curve parameter (towards smaller radii); kind = the trisector's kind."""
    tid = wp.tid()
    i = tid / 2
    side = tid - 2 * i
    out_ok[tid] = 0
    tr3 = triples[i]
    tri = make_trisector(centers[tr3[0]], radii[tr3[0]], centers[tr3[1]], radii[tr3[1]],
                         centers[tr3[2]], radii[tr3[2]])
    out_kind[tid] = tri.kind
    mu = far_mu(tri, T)
    if mu < wp.float64(0.0):
        return
    if side == 0:
        mu = -mu
    P = trisector_point(tri, T, mu)
    out_p[tid] = P
    # open branch: the radius grows with |mu|; ellipse: t = tc + at cos(s), mu = mu_ax sin(s)
    d = -wp.sign(mu)
    if tri.kind == TRI_ELLIPSE:
        d = wp.sign(mu)
    if d == wp.float64(0.0):
        d = wp.float64(1.0)
    out_dir[tid] = d
    if tol < wp.float64(0.0):
        out_ok[tid] = 1
    elif far_slack(g, centers, radii, active, rmax, P, T, tr3[0], tr3[1], tr3[2]) >= -tol:
        out_ok[tid] = 1


@wp.func
def far_hit(
    X: wp.vec3d, rx: wp.float64, A: wp.vec3d, ra: wp.float64, m: wp.vec3d, e1: wp.vec3d, e2: wp.vec3d,
    rho: wp.float64, T: wp.float64, dir: wp.float64,
) -> wp.float64:
    """Angle (along dir, in [0, 2 pi)) at which ball (X, rx) enters the sphere of radius T that
    rolls on the far circle (m, rho, e1, e2) of ball A and another; F64_INF if it never does.
    Inside at phi iff Ax cos(phi) + Bx sin(phi) < Cx; the coefficients avoid the cancellation of
    the squares of T."""
    two = wp.float64(2.0)
    Ax = two * rho * wp.dot(m - X, e1)
    Bx = two * rho * wp.dot(m - X, e2)
    Cx = (rx - ra) * (rx + ra + two * T) - wp.dot(A - X, two * m - A - X)
    R = wp.sqrt(Ax * Ax + Bx * Bx)
    if R == wp.float64(0.0):
        return F64_INF
    q = Cx / R
    if q <= -wp.float64(1.0) or q >= wp.float64(1.0):
        return F64_INF  # never inside (or inside everywhere: not a ball an empty start allows)
    dl = dir * (wp.atan2(Bx, Ax) + dir * wp.acos(q))
    return dl - TWO_PI * wp.floor(dl / TWO_PI)


@wp.func
def far_before(
    X: wp.vec3d, rx: wp.float64, A: wp.vec3d, ra: wp.float64, m: wp.vec3d, e1: wp.vec3d, e2: wp.vec3d,
    rho: wp.float64, T: wp.float64, dir: wp.float64, cb: wp.float64, sb: wp.float64,
) -> bool:
    """Can ball (X, rx) enter the rolling sphere of :func:`far_hit` at an angle (along dir) in
    [0, beta], cos(beta) = cb, sin(beta) = sb? Conservative (round-off says yes), and cheap: no
    trigonometry. In the rolled angle phi the ball is inside iff f(phi) = Ax cos(phi) + dir Bx
    sin(phi) < Cx; the minimum of f over [0, beta] is at an end or, where the sector holds the
    direction -(Ax, dir Bx), -R. Unlike the slack-rate bound it stays tight when beta is large
    (an arc turning round the rim of a flat bed, where that bound let every ball through)."""
    two = wp.float64(2.0)
    Ax = two * rho * wp.dot(m - X, e1)
    Bx = dir * two * rho * wp.dot(m - X, e2)
    Cx = (rx - ra) * (rx + ra + two * T) - wp.dot(A - X, two * m - A - X)
    R = wp.sqrt(Ax * Ax + Bx * Bx)
    tol = wp.float64(1.0e-9) * (wp.abs(Cx) + R + wp.abs(rx - ra) * (rx + ra + two * T))
    lim = Cx + tol
    f_end = Ax * cb + Bx * sb
    if Ax < lim or f_end < lim:
        return True
    if -R >= lim:
        return False
    # is the minimum's direction v = -(Ax, Bx) / R within the sector [0, beta] (generously)?
    vx = -Ax
    vy = -Bx
    eps = wp.float64(1.0e-9) * R
    cr = vx * sb - vy * cb  # >= 0: the end of the sector is counter-clockwise of v
    if sb >= wp.float64(0.0):  # beta <= pi
        return vy >= -eps and cr >= -eps
    return not (cr < -eps and vy < -eps)  # beta > pi: not inside the open sector (beta, 2 pi)


@wp.func
def box_far_before(
    lo: wp.vec3d, hi: wp.vec3d, best: wp.float64, A: wp.vec3d, ra: wp.float64, m: wp.vec3d, e1: wp.vec3d,
    e2: wp.vec3d, rho: wp.float64, T: wp.float64, dir: wp.float64, cb: wp.float64, sb: wp.float64,
) -> bool:
    """Can a ball inside the box [lo, hi] (a block's or cell's ball box) be met before angle
    ``best`` (cos, sin = cb, sb; any ball when best is infinite)? The box as one ball round its
    centre (:func:`far_before`)."""
    if best >= F64_INF:
        return True
    c = wp.float64(0.5) * (lo + hi)
    return far_before(c, wp.float64(0.5) * wp.length(hi - lo), A, ra, m, e1, e2, rho, T, dir, cb, sb)


@wp.func
def far_rate_w(lo: wp.vec3d, hi: wp.vec3d, A: wp.vec3d, u: wp.vec3d) -> wp.float64:
    """An upper bound of the distance from the axis (A, unit u) over the box [lo, hi]."""
    dc = wp.float64(0.5) * (lo + hi) - A
    return wp.length(dc - wp.dot(dc, u) * u) + wp.float64(0.5) * wp.length(hi - lo)


@wp.kernel
def walk_far_arcs(
    g: BallGrid,
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    active: wp.array(dtype=int),
    rmax: wp.float64,
    triples: wp.array(dtype=wp.vec3i),
    start_p: wp.array(dtype=wp.vec3d),
    T: wp.float64,
    cand_off: wp.array(dtype=int),
    cand_idx: wp.array(dtype=int),
    out_x: wp.array(dtype=int),
    out_p: wp.array(dtype=wp.vec3d),
):
    """From the crossing (triples[i], start_p[i]) along the arc of ridge k = tid % 3 (the far
    circle |P - A| = ra + T, |P - B| = rb + T of two of its balls, leaving the third) to the first
    ball met: out_x (-1: none) and the crossing point there. ``cand_idx[cand_off[tid]:
    cand_off[tid + 1]]`` are balls likely met (known crossings on the same circle): tried first,
    they make the bound below cut almost every block.

    Certificate: while a ball is outside the rolling sphere its slack changes at most at the rate
    w (1 + ra / T) per radian, w = the ball's distance from the a-b axis, so a block of the grid
    whose slack at the start exceeds best x that rate cannot hold the first ball. Blocks near the
    start sphere go first (a good best early), then all blocks under that bound. That bound is
    weak for large angles (an arc turning round the rim of a flat bed), so blocks, cells and balls
    also pass :func:`far_before` (exact up to a generous round-off margin, no trigonometry) before
    a ball's angle is solved: a bed of 10k balls on a plane solved ~195 angles per arc, now ~1."""
    tid = wp.tid()
    i = tid / 3
    k = tid - 3 * i
    out_x[tid] = -1
    tr3 = triples[i]
    a = tr3[0]
    b = tr3[1]
    c = tr3[2]
    if k == 1:
        b = tr3[2]
        c = tr3[1]
    elif k == 2:
        a = tr3[1]
        b = tr3[2]
        c = tr3[0]
    A = centers[a]
    ra = radii[a]
    rb = radii[b]
    u = centers[b] - A
    dab = wp.length(u)
    if dab == wp.float64(0.0):
        return
    u = u / dab
    two = wp.float64(2.0)
    s = (dab * dab + (ra - rb) * (ra + rb + two * T)) / (two * dab)
    m = A + s * u
    rho2 = (ra + T - s) * (ra + T + s)
    if rho2 <= wp.float64(0.0):
        return
    rho = wp.sqrt(rho2)
    P0 = start_p[i]
    w = P0 - m
    w = w - wp.dot(w, u) * u
    if wp.length(w) == wp.float64(0.0):
        return
    e1 = wp.normalize(w)
    e2 = wp.cross(u, e1)
    # direction: into the outside arc of c, which has phi = 0 at one of its ends
    Xc = centers[c]
    psi_c = wp.atan2(wp.dot(m - Xc, e2), wp.dot(m - Xc, e1))
    dir = wp.float64(1.0)
    if psi_c < wp.float64(0.0):
        dir = wp.float64(-1.0)
    best = far_hit(Xc, radii[c], A, ra, m, e1, e2, rho, T, dir)
    best_x = c
    if best == F64_INF:
        best_x = -1
    for q in range(cand_off[tid], cand_off[tid + 1]):
        x = cand_idx[q]
        if x == a or x == b or x == c or active[x] == 0:
            continue
        dl = far_hit(centers[x], radii[x], A, ra, m, e1, e2, rho, T, dir)
        if dl < best:
            best = dl
            best_x = x
    rate_f = wp.float64(1.0) + ra / T
    near = wp.float64(4.0) * (rmax + g.h)
    cb = wp.float64(1.0)
    sb = wp.float64(0.0)
    if best < F64_INF:
        cb = wp.cos(best)
        sb = wp.sin(best)
    nbx = (g.nx + 3) / 4
    nby = (g.ny + 3) / 4
    nbz = (g.nz + 3) / 4
    for ps in range(2):
        for kb in range(nbz):
            for jb in range(nby):
                for ib in range(nbx):
                    bid = (kb * nby + jb) * nbx + ib
                    blo = g.block_lo[bid]
                    bhi = g.block_hi[bid]
                    if blo[0] > bhi[0]:
                        continue  # no balls
                    # lower bound of the slack at the start of any ball of the block (its ball box)
                    slack = wp.sqrt(box_dist2(blo, bhi, P0)) - T
                    if ps == 0 and slack > near:
                        continue
                    if ps == 1 and slack <= near:
                        continue
                    if slack > best * far_rate_w(blo, bhi, A, u) * rate_f:
                        continue
                    if not box_far_before(blo, bhi, best, A, ra, m, e1, e2, rho, T, dir, cb, sb):
                        continue
                    for kk in range(kb * 4, wp.min(kb * 4 + 4, g.nz)):
                        for jj in range(jb * 4, wp.min(jb * 4 + 4, g.ny)):
                            for ii in range(ib * 4, wp.min(ib * 4 + 4, g.nx)):
                                cell = (kk * g.ny + jj) * g.nx + ii
                                clo = g.cell_lo[cell]
                                chi = g.cell_hi[cell]
                                if clo[0] > chi[0]:
                                    continue
                                cs = wp.sqrt(box_dist2(clo, chi, P0)) - T
                                if cs > best * far_rate_w(clo, chi, A, u) * rate_f:
                                    continue
                                if not box_far_before(clo, chi, best, A, ra, m, e1, e2, rho, T, dir, cb, sb):
                                    continue
                                for q in range(g.cell_start[cell], g.cell_start[cell + 1]):
                                    x = g.cell_balls[q]
                                    if x == a or x == b or x == c or active[x] == 0:
                                        continue
                                    X = centers[x]
                                    rx = radii[x]
                                    if best < F64_INF:
                                        if not far_before(X, rx, A, ra, m, e1, e2, rho, T, dir, cb, sb):
                                            continue  # cannot be met before the best so far
                                    dl = far_hit(X, rx, A, ra, m, e1, e2, rho, T, dir)
                                    if dl < best:
                                        best = dl
                                        best_x = x
                                        cb = wp.cos(best)
                                        sb = wp.sin(best)
    if best_x < 0:
        return
    ph = dir * best
    out_x[tid] = best_x
    out_p[tid] = m + rho * (wp.cos(ph) * e1 + wp.sin(ph) * e2)


@wp.kernel
def classify_far_side(
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    triples: wp.array(dtype=wp.vec3i),
    pts: wp.array(dtype=wp.vec3d),
    out_side: wp.array(dtype=int),
):
    """Side (1: mu > 0) of point pts[i] on the trisector of the sorted triple triples[i]."""
    i = wp.tid()
    tr3 = triples[i]
    tri = make_trisector(centers[tr3[0]], radii[tr3[0]], centers[tr3[1]], radii[tr3[1]],
                         centers[tr3[2]], radii[tr3[2]])
    out_side[i] = 0
    if wp.dot(pts[i] - tri.o, tri.nh) > wp.float64(0.0):
        out_side[i] = 1
