"""Brute-force oracle for the Voronoi vertices of balls (independent of the kernels).

Every quadruple of visible balls, every tangent sphere (linear system + quadratic in the radius,
solved with numpy.linalg), checked for emptiness against every ball. O(n^5): for n <= 40.
"""

from __future__ import annotations

import itertools

import numpy as np


def hidden_mask(c, r):
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    n = len(r)
    hid = np.zeros(n, dtype=bool)
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            if d[i, j] + r[i] <= r[j] + 1e-12 * (r[j] + d[i, j]):
                same = d[i, j] + r[j] <= r[i] + 1e-12 * (r[i] + d[i, j])
                if same and j > i:
                    continue
                hid[i] = True
    return hid


def tangent_spheres(c, r, q):
    """All tangent spheres of quadruples q (m, 4): (row (k,), centre (k, 3), radius (k,))."""
    ci = c[q[:, 0]]
    ri = r[q[:, 0]]
    A = 2.0 * (c[q[:, 1:]] - ci[:, None])  # (m, 3, 3)
    b = (np.sum(c[q[:, 1:]] ** 2, axis=2) - np.sum(ci**2, axis=1)[:, None]) - (r[q[:, 1:]] ** 2 - ri[:, None] ** 2)
    dv = 2.0 * (r[q[:, 1:]] - ri[:, None])
    det = np.linalg.det(A)
    scale = np.prod(np.linalg.norm(A, axis=2), axis=1)
    ok = np.abs(det) > 1e-10 * scale
    rows, P, T = [], [], []
    if not ok.any():
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0)
    idx = np.nonzero(ok)[0]
    u = np.linalg.solve(A[idx], b[idx][..., None])[..., 0]
    w = np.linalg.solve(A[idx], dv[idx][..., None])[..., 0]
    # p = u - t w ; |p - ci|^2 = (ri + t)^2
    x = u - ci[idx]
    a2 = np.sum(w * w, axis=1) - 1.0
    a1 = -2.0 * np.sum(x * w, axis=1) - 2.0 * ri[idx]
    a0 = np.sum(x * x, axis=1) - ri[idx] ** 2
    lin = np.abs(a2) <= 1e-14 * (np.abs(a1) + np.abs(a0) + 1e-300)
    disc = a1 * a1 - 4.0 * a2 * a0
    rmin = r[q[idx]].min(axis=1)
    # numerically stable roots: q = -(a1 + sign(a1) sqrt(disc)) / 2, roots q / a2 and a0 / q
    sq = np.sqrt(np.maximum(disc, 0.0))
    qq = -0.5 * (a1 + np.where(a1 >= 0, 1.0, -1.0) * sq)
    for sign in (-1.0, 1.0):
        with np.errstate(all="ignore"):
            t = np.where(lin, -a0 / a1, qq / a2 if sign < 0 else a0 / qq)
            # one Newton step on the quadratic polishes the root
            f = (a2 * t + a1) * t + a0
            df = 2.0 * a2 * t + a1
            t = np.where(np.abs(df) > 0, t - f / df, t)
        ok_t = np.isfinite(t) & (lin | (disc >= -1e-12 * a1 * a1)) & (t + rmin >= -1e-9)
        if sign > 0:
            ok_t &= ~lin & (disc > 0)  # a double root is reported once
        rows.append(idx[ok_t])
        P.append(u[ok_t] - t[ok_t, None] * w[ok_t])
        T.append(t[ok_t])
    return np.concatenate(rows), np.concatenate(P), np.concatenate(T)


#: the diagram's far rule: spheres larger than this factor times the extent are at infinity
FAR_FACTOR = 1.0e4


def brute_vertices(c, r, tol=1e-9, _scaled=False):
    """(quads (V, 4) sorted rows, centres (V, 3), radii (V,)) sorted by quadruple then radius.

    Spheres larger than FAR_FACTOR x (diagonal of the centres' box + 2 max radius) are dropped,
    the documented far rule of :mod:`vdswarp.voronoi`.
    """
    c = np.asarray(c, float)
    r = np.asarray(r, float)
    if len(r) and not _scaled:
        # work in units of the set's extent (the tolerances below are absolute)
        origin = c.mean(axis=0)
        L = max(float(np.ptp(c, axis=0).max()), float(r.max()), 1e-300)
        q, p, t = brute_vertices((c - origin) / L, r / L, tol, _scaled=True)
        return q, p * L + origin, t * L
    far = FAR_FACTOR * (np.linalg.norm(np.ptp(c, axis=0)) + 2.0 * r.max()) if len(r) else np.inf
    hid = hidden_mask(c, r)
    vis = np.nonzero(~hid)[0]
    if len(vis) < 4:
        return np.zeros((0, 4), int), np.zeros((0, 3)), np.zeros(0)
    q = np.array(list(itertools.combinations(vis, 4)))
    rows, P, T = tangent_spheres(c, r, q)
    keep = np.zeros(len(T), dtype=bool)
    for s in range(0, len(T), 4096):
        sl = slice(s, s + 4096)
        f = np.linalg.norm(c[vis][None] - P[sl, None], axis=2) - r[vis][None] - T[sl, None]
        empty = f.min(axis=1) >= -tol * (1.0 + 1e-2 * np.abs(T[sl]))
        g = np.abs(np.linalg.norm(c[q[rows[sl]]] - P[sl, None], axis=2) - r[q[rows[sl]]] - T[sl, None])
        keep[sl] = empty & (g.max(axis=1) < 1e-7 * (1 + np.abs(T[sl])))
    keep &= T <= far
    qq, pp, tt = q[rows[keep]], P[keep], T[keep]
    order = np.lexsort((tt, qq[:, 3], qq[:, 2], qq[:, 1], qq[:, 0]))
    return qq[order], pp[order], tt[order]


def closed_edges_by_sampling(c, r, samples=256, tol=1e-9):
    """Triples whose whole trisector ellipse is an edge with no vertex: every sampled sphere of the
    ellipse is empty and no vertex has the triple (given the vertex quadruples from
    :func:`brute_vertices`). Sorted list of tuples."""
    c = np.asarray(c, float)
    r = np.asarray(r, float)
    vis = np.nonzero(~hidden_mask(c, r))[0]
    q, _, _ = brute_vertices(c, r)
    with_vertex = {t for row in q for t in itertools.combinations(sorted(row.tolist()), 3)}
    th = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    out = []
    for T in itertools.combinations(vis.tolist(), 3):
        A, B, C = c[list(T)]
        ra, rb, rc = r[list(T)]
        Bp, Cp = B - A, C - A
        nrm = np.cross(Bp, Cp)
        nn = nrm @ nrm
        BB, CC, BC = Bp @ Bp, Cp @ Cp, Bp @ Cp
        if nn <= 1e-20 * BB * CC:
            continue
        hB, hC = 0.5 * (BB - rb**2 + ra**2), 0.5 * (CC - rc**2 + ra**2)
        dB, dC = rb - ra, rc - ra
        q0 = ((CC * hB - BC * hC) * Bp + (BB * hC - BC * hB) * Cp) / nn
        q1 = (-(CC * dB - BC * dC) * Bp - (BB * dC - BC * dB) * Cp) / nn
        al, be, ga = 1.0 - q1 @ q1, ra - q0 @ q1, ra**2 - q0 @ q0
        if al >= 0.0 or ga - be * be / al <= 0.0:
            continue  # an open branch (or no curve)
        gmax = ga - be * be / al
        tc, at = -be / al, np.sqrt(gmax / -al)
        if tc - at < -min(ra, rb, rc):
            continue
        t = tc + at * np.cos(th)
        P = A + q0 + t[:, None] * q1 + (np.sqrt(gmax) * np.sin(th))[:, None] * (nrm / np.sqrt(nn))
        oth = np.array([i for i in vis if i not in T], dtype=int)
        if T in with_vertex:
            continue
        if len(oth) == 0:  # three visible balls: the whole ellipse is the edge
            out.append(tuple(T))
            continue
        g = np.linalg.norm(c[oth][None] - P[:, None], axis=2) - r[oth][None] - t[:, None]
        if g.min() > tol:
            out.append(tuple(T))
    return sorted(out)


def faces_by_sampling(c, r, nrho=120, nphi=72, tol=1e-9):
    """Pairs (i < j) of visible balls whose bisector sheet holds a sampled point nearer to i and j
    than to every other ball: faces of the diagram (a face too small for the samples is missed,
    so a complete diagram has at least these). The sheet |p - c_i| - r_i = |p - c_j| - r_j is a
    hyperboloid of revolution about the line of the centres, sampled at ``nrho`` distances from
    the axis (log-spaced, 1e-4 to 1e3 x the extent) and ``nphi`` angles around it."""
    c = np.asarray(c, float)
    r = np.asarray(r, float)
    vis = np.nonzero(~hidden_mask(c, r))[0]
    ext = np.ptp(c, axis=0).max() + 2 * r.max()
    rho = np.concatenate([[0.0], np.logspace(-4, 3, nrho) * ext])
    R, P = np.meshgrid(rho, np.linspace(0, 2 * np.pi, nphi, endpoint=False), indexing="ij")
    R, P = R.ravel(), P.ravel()
    out = []
    for i, j in itertools.combinations(vis.tolist(), 2):
        D = np.linalg.norm(c[j] - c[i])
        a = 0.5 * (r[i] - r[j])  # the sheet: |p - c_i| - |p - c_j| = 2a, foci D apart
        if D <= 2 * abs(a):
            continue
        u = (c[j] - c[i]) / D
        w1 = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.6 else [0.0, 1.0, 0.0])
        w1 /= np.linalg.norm(w1)
        w2 = np.cross(u, w1)
        b2 = 0.25 * D * D - a * a
        x = 0.5 * D + a * np.sqrt(1.0 + R * R / b2)  # distance along the axis from c_i
        pts = c[i] + x[:, None] * u + (R * np.cos(P))[:, None] * w1 + (R * np.sin(P))[:, None] * w2
        di = np.linalg.norm(pts - c[i], axis=1) - r[i]
        oth = np.array([k for k in vis if k != i and k != j], dtype=int)
        if len(oth) == 0:
            out.append((i, j))
            continue
        dk = (np.linalg.norm(pts[:, None] - c[oth][None], axis=2) - r[oth][None]).min(axis=1)
        if (di < dk - tol * (1 + np.abs(di))).any():
            out.append((i, j))
    return sorted(out)
