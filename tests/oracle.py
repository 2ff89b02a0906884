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
    """All tangent spheres of quadruples q (m, 4): list of (row, p (3,), t)."""
    ci = c[q[:, 0]]
    ri = r[q[:, 0]]
    A = 2.0 * (c[q[:, 1:]] - ci[:, None])  # (m, 3, 3)
    b = (np.sum(c[q[:, 1:]] ** 2, axis=2) - np.sum(ci**2, axis=1)[:, None]) - (r[q[:, 1:]] ** 2 - ri[:, None] ** 2)
    dv = 2.0 * (r[q[:, 1:]] - ri[:, None])
    det = np.linalg.det(A)
    scale = np.prod(np.linalg.norm(A, axis=2), axis=1)
    ok = np.abs(det) > 1e-10 * scale
    out = []
    if not ok.any():
        return out
    idx = np.nonzero(ok)[0]
    u = np.linalg.solve(A[idx], b[idx][..., None])[..., 0]
    w = np.linalg.solve(A[idx], dv[idx][..., None])[..., 0]
    # p = u - t w ; |p - ci|^2 = (ri + t)^2
    x = u - ci[idx]
    a2 = np.sum(w * w, axis=1) - 1.0
    a1 = -2.0 * np.sum(x * w, axis=1) - 2.0 * ri[idx]
    a0 = np.sum(x * x, axis=1) - ri[idx] ** 2
    for k, row in enumerate(idx):
        roots = np.roots([a2[k], a1[k], a0[k]]) if abs(a2[k]) > 1e-14 else (
            [-a0[k] / a1[k]] if a1[k] != 0 else [])
        for t in np.atleast_1d(roots):
            if abs(np.imag(t)) > 1e-9 * (1 + abs(t)):
                continue
            t = float(np.real(t))
            if t + r[q[row]].min() < -1e-9:
                continue
            p = u[k] - t * w[k]
            out.append((row, p, t))
    return out


def brute_vertices(c, r, tol=1e-9):
    """(quads (V, 4) sorted rows, centres (V, 3), radii (V,)) sorted by quadruple then radius."""
    c = np.asarray(c, float)
    r = np.asarray(r, float)
    hid = hidden_mask(c, r)
    vis = np.nonzero(~hid)[0]
    if len(vis) < 4:
        return np.zeros((0, 4), int), np.zeros((0, 3)), np.zeros(0)
    q = np.array(list(itertools.combinations(vis, 4)))
    res = []
    for row, p, t in tangent_spheres(c, r, q):
        f = np.linalg.norm(c[vis] - p, axis=1) - r[vis] - t
        if f.min() >= -tol * (1.0 + abs(t)):
            # tangency check (guards against round-off in near-singular systems)
            g = np.abs(np.linalg.norm(c[q[row]] - p, axis=1) - r[q[row]] - t)
            if g.max() < 1e-7 * (1 + abs(t)):
                res.append((tuple(q[row]), p, t))
    if not res:
        return np.zeros((0, 4), int), np.zeros((0, 3)), np.zeros(0)
    res.sort(key=lambda x: (x[0], x[2]))
    return (np.array([x[0] for x in res]), np.array([x[1] for x in res]), np.array([x[2] for x in res]))
