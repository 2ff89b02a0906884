"""Edge completeness of large diagrams against sampled ellipses (not a test: seconds to minutes).

Every triple of visible balls whose pairwise gaps |c_i - c_j| - r_i - r_j are below ``--gap`` x
the median radius and
whose trisector is an ellipse with an empty sphere among ``--samples`` spheres on it
(``K.ellipse_points``; empty: no ball enters by more than 1e-7 x (r_max + |t|),
``K.vertices_entered``) must be an edge triple of the diagram: a vertex's, an edge's or a closed
edge's. The oracle is independent of the tracing (no trace, no seed, no frontier: sampled spheres
and an emptiness test) and scales to large sets, where ``completeness.py``'s all-triples oracle
cannot go. A triple the samples miss (an empty arc shorter than their spacing) goes unchecked;
a reported one is a real miss. Open trisector branches are not sampled.

    python benchmarks/edge_completeness.py                                  # random 10k, 3dlb
    python benchmarks/edge_completeness.py --balls random:2000 x.npz --gap 3

(A sphere tangent to two balls a gap g apart has a radius of at least g / 2, so every edge with a
sphere smaller than half the gap limit is among the triples tried: at the default, 2 median
radii, every edge with a sphere below one median radius.)

``--balls``: ``random:N`` (the benchmark's random set), an XYZR file or an ``.npz`` with
``centers`` and ``radii``. Exits 1 when an edge is missing.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from replay_kernel import load_balls  # noqa: E402

from vdswarp import voronoi  # noqa: E402

BALLS = ROOT.parent / "shared" / "data" / "balls" / "voronotalt_3dlb.xyzr"


def close_pairs(c: np.ndarray, r: np.ndarray, ids: np.ndarray, gap: float) -> np.ndarray:
    """Pairs (i < j) (m, 2) of the balls ``ids`` with |c_i - c_j| - r_i - r_j < gap: cells of
    side 2 r_max + gap, each cell's balls against those of its own and 13 forward neighbours."""
    h = 2.0 * float(r[ids].max()) + gap
    ijk = np.floor((c[ids] - c[ids].min(axis=0)) / h).astype(np.int64)
    dims = ijk.max(axis=0) + 2
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    o = np.argsort(key, kind="stable")
    ks, srt = key[o], ids[o]
    out = []
    offsets = [(a, b, e) for a in (-1, 0, 1) for b in (-1, 0, 1) for e in (-1, 0, 1)
               if (a, b, e) >= (0, 0, 0)]
    for a, b, e in offsets:
        nk = ks + (a * dims[1] + b) * dims[2] + e
        lo = np.searchsorted(ks, nk, side="left")
        hi = np.searchsorted(ks, nk, side="right")
        cnt = hi - lo
        i = np.repeat(np.arange(len(ks)), cnt)
        j = np.repeat(lo - np.cumsum(cnt) + cnt, cnt) + np.arange(int(cnt.sum()))
        if (a, b, e) == (0, 0, 0):
            keep = j > i
            i, j = i[keep], j[keep]
        p, q = srt[i], srt[j]
        g = np.linalg.norm(c[p] - c[q], axis=1) - r[p] - r[q]
        sel = g < gap
        out.append(np.column_stack([np.minimum(p, q)[sel], np.maximum(p, q)[sel]]))
    return np.concatenate(out) if out else np.zeros((0, 2), np.int64)


def close_triples(pairs: np.ndarray) -> np.ndarray:
    """Triples (a < b < k) (m, 3) of which all three pairs are in ``pairs`` (i < j)."""
    nb = {}
    for a, b in pairs.tolist():
        nb.setdefault(a, set()).add(b)
        nb.setdefault(b, set()).add(a)
    out = [(a, b, k) for a, b in pairs.tolist() for k in nb[a] & nb[b] if k > b]
    return np.array(out, dtype=np.int64).reshape(-1, 3)


def check(spec: str, gap: float, samples: int, threads: int) -> int:
    c, r = load_balls(spec)
    t0 = time.perf_counter()
    d = voronoi.build(c, r, threads=threads)
    n = len(r)
    vis = np.nonzero(d.hidden_by < 0)[0]
    pairs = close_pairs(c, r, vis, gap * float(np.median(r)))
    if len(pairs) > 200 * max(len(vis), 1):
        raise SystemExit(f"{spec}: {len(pairs)} close pairs ({len(pairs) / len(vis):.0f} a ball) at "
                         f"--gap {gap}: use a smaller gap")
    tri = close_triples(pairs)
    key = voronoi._triple_key  # (a n + b) n + c of the sorted triple
    have = [key(d.edge_balls, n), key(np.asarray(d.closed_edges).reshape(-1, 3), n)]
    have += [key(np.delete(d.vertex_balls, s, axis=1), n) for s in range(4)]
    have = np.unique(np.concatenate(have))
    cand = tri[~np.isin(key(tri, n), have)]
    b = voronoi._Builder(c, r, "cpu", threads=threads)
    missing = []
    for s in range(0, len(cand), 100_000):
        tt = cand[s:s + 100_000]
        pts, ts = b.ellipse_points(tt, samples)
        ell = ts[:, 0] < 1.0e299
        tt, pts, ts = tt[ell], pts[ell], ts[ell]
        empty = ~b.entered(pts.reshape(-1, 3), ts.ravel(), 1.0e-7).reshape(len(tt), samples)
        missing.extend(tt[empty.any(axis=1)].tolist())
    sec = time.perf_counter() - t0
    print(f"| {spec} | {n} | {len(tri)} | {len(cand)} | {len(missing)} | {sec:.1f} |", flush=True)
    for m in missing[:10]:
        print(f"  missing edge triple {tuple(m)}")
    return len(missing)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--balls", nargs="+", default=["random:10000", str(BALLS)])
    ap.add_argument("--gap", type=float, default=2.0,
                    help="pairwise gap (x the median radius) below which triples are tried")
    ap.add_argument("--samples", type=int, default=32, help="spheres sampled on each ellipse")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    print("| balls | n | close triples | not edges | missing (empty sphere on the ellipse) | seconds |")
    print("|---|---:|---:|---:|---:|---:|")
    bad = sum(check(s, a.gap, a.samples, a.threads) for s in a.balls)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
