"""Stress sweep of the Voronoi diagram against the brute-force oracle (not a test: minutes).

Random small sets (6-31 balls) in many regimes; each diagram is compared with
``tests/oracle.py:brute_vertices``. A set counts as failed when the oracle has a vertex we lack
(outside a reported degenerate vertex), when we report a vertex that is not independently tangent
and empty (1e-7 relative; the oracle itself misses some near-singular vertices, so an extra vertex
alone is no failure), when the hidden balls differ, or when a non-degenerate vertex does not end
exactly four edges. Separately: sets where a neighbour pair of an oracle vertex is not a face.

    python benchmarks/stress_voronoi.py --sets 50 --seed 1
    python benchmarks/stress_voronoi.py --sets 40 --seed 1 --oracle-tol 1e-12   # strict oracle

``--update A1,A2,...``: instead, ``Diagram.update`` against ``build`` of the moved set (moves of
A x the median radius per ball, every third set also translated by about one radius): a set
fails when vertices, edges, closed edges, faces or hidden balls differ.

    python benchmarks/stress_voronoi.py --sets 25 --seed 7 --update 0,0.01,0.05

``--insert``: ``Diagram.insert`` of the last m balls (1 <= m <= n/3, random order) into the
diagram of the others, against ``build`` of all (the same comparison).

    python benchmarks/stress_voronoi.py --sets 10 --seed 71 --insert
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from oracle import brute_vertices, hidden_mask  # noqa: E402

from vdswarp import voronoi  # noqa: E402


def lattice(rng, n, jitter, fcc=False):
    m = 2 if fcc else 3
    g = np.stack(np.meshgrid(*[np.arange(m)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    if fcc:
        g = np.concatenate([g, g + [0.5, 0.5, 0], g + [0.5, 0, 0.5], g + [0, 0.5, 0.5]])
    g = g[:n]
    r0 = 0.5 if fcc else 0.7
    return 2.0 * g + rng.normal(scale=jitter, size=g.shape), r0 + rng.normal(scale=jitter / 10, size=len(g))


def make(regime, rng, n):
    side = (n / 0.125) ** (1 / 3)
    if regime == "cluster":
        k = rng.integers(1, 4)
        cen = rng.uniform(0, 10, (k, 3))
        return cen[rng.integers(0, k, n)] + rng.normal(size=(n, 3)), rng.uniform(0.3, 1.2, n)
    if regime == "ratio50":
        s = (n / 0.03) ** (1 / 3)
        return rng.uniform(0, s, (n, 3)), np.exp(rng.uniform(np.log(0.05), np.log(2.5), n))
    if regime.startswith("lattice"):
        return lattice(rng, n, float(regime.split("_")[1]))
    if regime == "fcc_1e-6":
        return lattice(rng, n, 1e-6, fcc=True)
    if regime == "scale_small":
        return rng.uniform(0, side, (n, 3)) * 1e-4 + 5.0, rng.uniform(0.5, 1.5, n) * 1e-4
    if regime == "scale_big":
        return rng.uniform(0, side, (n, 3)) * 1e4 - 3e5, rng.uniform(0.5, 1.5, n) * 1e4
    if regime == "offset":
        return rng.uniform(0, side, (n, 3)) + 1e6, rng.uniform(0.5, 1.5, n)
    if regime == "near_dup":
        c, r = rng.uniform(0, side, (n, 3)), rng.uniform(0.5, 1.5, n)
        j = rng.integers(0, n, n // 4)
        h = len(j) // 2
        c[j[:h]] = c[j[h:2 * h]] + rng.normal(scale=1e-5, size=(h, 3))
        return c, r
    if regime == "line":
        t = rng.uniform(0, 3 * n, n)
        return np.column_stack([t, rng.normal(scale=0.5, size=(n, 2))]), rng.uniform(0.5, 1.5, n)
    if regime == "two_scales":
        r = np.where(rng.uniform(size=n) < 0.3, 3.0, 0.3) * rng.uniform(0.8, 1.2, n)
        return rng.uniform(0, side, (n, 3)), r
    if regime == "on_plane":
        r = rng.uniform(0.5, 1.5, n)
        s = (n / 0.05) ** 0.5
        z = r + rng.choice([0, 0, 3.0], n) * rng.uniform(0, 1, n)
        return np.column_stack([rng.uniform(0, s, (n, 2)), z]), r
    if regime == "bed":
        # separate balls exactly tangent to z = 0 (a jittered square grid, gaps >= 0), a few loose
        # balls above: the huge spheres under the bed sit at the far radius
        k = max(int(np.sqrt(n * 0.8)), 2)
        g = np.stack(np.meshgrid(np.arange(k), np.arange(k)), -1).reshape(-1, 2) * 2.2
        rb = rng.uniform(0.5, 1.0, len(g))
        bed = np.column_stack([g + rng.uniform(-0.1, 0.1, g.shape), rb])
        m = max(n - len(g), 0)
        top = np.column_stack([rng.uniform(0, 2.2 * k, (m, 2)), rng.uniform(3.0, 3.0 + m / k, m)])
        return np.vstack([bed, top]), np.r_[rb, rng.uniform(0.5, 1.0, m)]
    if regime == "far_clusters":
        # two dense clumps 1e3..1e5 x their ball size apart: the spheres spanning them are
        # 1e4..1e6 and nearly flat against a clump (thin triangles of centres)
        k = max(n * 3 // 5, 1)
        d = rng.normal(size=3)
        d *= 10.0 ** rng.uniform(3, 5) / np.linalg.norm(d)
        c = np.vstack([rng.uniform(0, (k / 1.1) ** (1 / 3), (k, 3)),
                       rng.uniform(0, ((n - k) / 1.1) ** (1 / 3), (n - k, 3)) + d])
        return c, rng.uniform(0.5, 1.5, n)
    if regime == "int_lattice":
        # overlapping balls of two radii on a random part of an integer lattice: exact collinear
        # and coplanar quadruples, double roots at vertices
        side = max(int(round((3.0 * n) ** (1 / 3))), 2)
        g = np.unique(rng.integers(0, side, (n, 3)).astype(float), axis=0)
        return g, rng.choice([0.5, 1.0], len(g))
    if regime == "two_radius_lattice":
        # overlapping balls of two radii on a full 3 x 3 x 3 cubic lattice, moved by 1e-6: many
        # balls within 1e-6 of one sphere (between the merged degenerate vertex and the generic case)
        g = np.stack(np.meshgrid(*[np.arange(3.0)] * 3, indexing="ij"), -1).reshape(-1, 3)  # all 27 sites
        return g + rng.normal(scale=1e-6, size=g.shape), rng.choice([0.5, 1.0], len(g))
    if regime == "touching":
        c, r = [np.zeros(3)], [1.0]
        while len(c) < n:
            j = rng.integers(len(c))
            u = rng.normal(size=3)
            u /= np.linalg.norm(u)
            rr = rng.uniform(0.4, 1.4)
            p = c[j] + u * (r[j] + rr)
            if all(np.linalg.norm(p - q) >= rr + s_ - 1e-12 for q, s_ in zip(c, r, strict=True)):
                c.append(p)
                r.append(rr)
        return np.array(c), np.array(r)
    if regime == "near_hidden":
        c, r = rng.uniform(0, side, (n, 3)), rng.uniform(0.5, 1.5, n)
        k = n // 4
        u = rng.normal(size=(k, 3))
        u /= np.linalg.norm(u, axis=1)[:, None]
        gap = (r[k:2 * k] - r[:k] + rng.choice([1e-9, -1e-9, 1e-6], k)) * (r[k:2 * k] > r[:k])
        c[:k] = c[k:2 * k] + u * gap[:, None]
        return c, r
    raise ValueError(regime)


REGIMES = ["cluster", "ratio50", "scale_small", "scale_big", "offset", "near_dup", "line", "two_scales",
           "on_plane", "touching", "near_hidden", "lattice_1e-4", "lattice_1e-6", "fcc_1e-6", "lattice_1e-8", "bed",
           "far_clusters", "int_lattice", "two_radius_lattice"]


def lost_pairs(d, q):
    """Neighbour pairs of the oracle's vertices that the diagram's faces lack."""
    want = {tuple(sorted(x)) for row in q.tolist() for x in itertools.combinations(row, 2)}
    return len(want - set(map(tuple, d.faces.tolist())))


def failed(c, r, oracle_tol=1e-9):
    """(reason or "", lost neighbour pairs)."""
    d = voronoi.build(c, r)
    hid = hidden_mask(c, r)
    if not np.array_equal(d.hidden, hid):
        return "hidden", 0
    q, _, _ = brute_vertices(c, r, tol=oracle_tol)
    lost = lost_pairs(d, q)
    ours, theirs = {}, {}
    for i, k in enumerate(map(tuple, d.vertex_balls.tolist())):
        ours.setdefault(k, []).append(i)
    for i, k in enumerate(map(tuple, q.tolist())):
        theirs.setdefault(k, []).append(i)
    degen = [set(d.vertex_generators(v).tolist()) for v in np.nonzero(d.vertex_degree > 4)[0]]
    for k, rows in theirs.items():
        if len(ours.get(k, [])) < len(rows) and not any(set(k) <= g for g in degen):
            return "missing", lost
    for v in range(len(d.vertex_radii)):
        g = np.linalg.norm(c - d.vertex_centers[v], axis=1) - r - d.vertex_radii[v]
        g[hid] = np.inf
        gens = d.vertex_generators(v)
        sc = 1.0 + abs(d.vertex_radii[v]) + r.max()
        others = np.delete(g, gens)
        if np.abs(g[gens]).max() > 1e-7 * sc or (len(others) and others.min() < -1e-7 * sc):
            return "not empty/tangent", lost
    ev = d.edge_vertices
    ends = np.bincount(ev[ev >= 0], minlength=len(d.vertex_radii))
    if (d.vertex_degree == 4).all() and not (ends == 4).all():
        return "edge ends", lost
    return "", lost


_SAME = ("vertex_balls", "edge_balls", "edge_vertices", "closed_edges", "faces", "hidden_by")


def update_differs(c, r, rng, amps, translate) -> int:
    """Moves of the set (one per amplitude) whose ``update`` differs from ``build``."""
    d = voronoi.build(c, r)
    scale = float(np.median(r)) if np.median(r) > 0 else 1.0
    bad = 0
    for amp in amps:
        step = rng.normal(size=c.shape) * amp * scale
        if translate:
            step += rng.normal(size=3) * scale
        c2 = c + step
        du, db = d.update(c2), voronoi.build(c2, r)
        bad += not all(np.array_equal(getattr(du, k), getattr(db, k)) for k in _SAME)
    return bad


def insert_differs(c, r, rng) -> bool:
    """``build`` of the first balls then ``insert`` of the last m (1 <= m <= n/3, after a random
    permutation) differs from ``build`` of all."""
    n = len(r)
    m = max(1, int(rng.integers(1, max(2, n // 3))))
    perm = rng.permutation(n)
    c, r = c[perm], r[perm]
    di = voronoi.build(c[:-m], r[:-m]).insert(c[-m:], r[-m:])
    db = voronoi.build(c, r)
    return not all(np.array_equal(getattr(di, k), getattr(db, k)) for k in _SAME)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", type=int, default=50, help="sets per regime")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--regimes", nargs="*", default=REGIMES)
    ap.add_argument("--size", default="", help="LO,HI: ball counts drawn in [LO, HI) (default 6,32; update 8,60)")
    ap.add_argument("--update", default="", help="compare update with build for these move amplitudes")
    ap.add_argument("--insert", action="store_true",
                    help="compare insert (of a random third or less) with build")
    ap.add_argument("--oracle-tol", type=float, default=1e-9,
                    help="the oracle's emptiness tolerance (relative to the extent); near a degeneracy the "
                         "default also accepts spheres a ball enters by up to it (both splits of a nearly "
                         "cospherical cell): 1e-12 gives the oracle one answer there")
    a = ap.parse_args()
    size = tuple(int(x) for x in a.size.split(",")) if a.size else None
    if a.update:
        amps = [float(x) for x in a.update.split(",")]
        print(f"{'regime':14s} {'sets':>5s} {'moves':>6s} {'update != build':>16s}")
        for reg in a.regimes:
            rng = np.random.default_rng([a.seed, REGIMES.index(reg)])
            bad = sum(update_differs(*make(reg, rng, int(rng.integers(*(size or (8, 60))))), rng, amps, k % 3 == 0)
                      for k in range(a.sets))
            print(f"{reg:14s} {a.sets:5d} {a.sets * len(amps):6d} {bad:16d}", flush=True)
        return 0
    if a.insert:
        print(f"{'regime':14s} {'sets':>5s} {'insert != build':>16s}")
        for reg in a.regimes:
            rng = np.random.default_rng([a.seed, REGIMES.index(reg)])
            bad = sum(insert_differs(*make(reg, rng, int(rng.integers(*(size or (8, 60))))), rng)
                      for _ in range(a.sets))
            print(f"{reg:14s} {a.sets:5d} {bad:16d}", flush=True)
        return 0
    print(f"{'regime':14s} {'sets':>5s} {'failed':>7s} {'lost-pair sets':>15s}  reasons")
    for reg in a.regimes:
        rng = np.random.default_rng([a.seed, REGIMES.index(reg)])  # independent of the other regimes
        reasons = {}
        lost_sets = 0
        for _ in range(a.sets):
            c, r = make(reg, rng, int(rng.integers(*(size or (6, 32)))))
            why, lost = failed(c, r, a.oracle_tol)
            lost_sets += lost > 0
            if why:
                reasons[why] = reasons.get(why, 0) + 1
        print(f"{reg:14s} {a.sets:5d} {sum(reasons.values()):7d} {lost_sets:15d}  {reasons or ''}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
