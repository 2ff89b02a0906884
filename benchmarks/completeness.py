"""Completeness of closed edges and faces against sampling oracles (not a test: minutes).

Random small sets of each kind are built, and every closed vertex-less edge that
``tests/oracle.py:closed_edges_by_sampling`` finds (every ellipse sampled), and every face that
``faces_by_sampling`` finds (every bisector sheet sampled), must be in the diagram. A face the
oracle misses is not an error (too small for its samples), so only missing ones are counted.

    python benchmarks/completeness.py --sets 100 --seed 1            # every kind
    python benchmarks/completeness.py --kinds groove satellites --sets 300

Kinds: ``random`` (r in [0.5, 1.5], some x5), ``groove`` (two overlapping big balls, small ones
round their circle of intersection, tiny ones on those), ``satellites`` (small balls on a big
one, some clustered), ``row`` (a jittered row of balls, one off the line), ``ratio20`` (radii
0.1-2), ``near_hidden`` (small balls just inside or across big ones' surfaces).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from ballsets import groove_set, satellite_set  # noqa: E402
from oracle import closed_edges_by_sampling, faces_by_sampling  # noqa: E402

from vdswarp import voronoi  # noqa: E402


def _random(rng):
    n = int(rng.integers(5, 20))
    side = rng.uniform(0.3, 0.8) * (n / 0.125) ** (1 / 3)
    return rng.uniform(0, side, (n, 3)), rng.uniform(0.5, 1.5, n) * rng.choice([1, 5], n, p=[0.8, 0.2])


def _row(rng):
    n = int(rng.integers(4, 12))
    c = np.column_stack([np.cumsum(rng.uniform(0.8, 2.5, n)), rng.normal(0, 0.05, n), rng.normal(0, 0.05, n)])
    c[rng.integers(0, n)] += [0, rng.uniform(0.5, 2), 0]
    return c, rng.uniform(0.4, 1.0, n)


def _ratio20(rng):
    n = int(rng.integers(5, 18))
    side = rng.uniform(0.5, 1.5) * (n / 0.125) ** (1 / 3)
    return rng.uniform(0, side, (n, 3)), np.exp(rng.uniform(np.log(0.1), np.log(2.0), n))


def _near_hidden(rng):
    m = int(rng.integers(2, 4))
    big = rng.uniform(0, 3, (m, 3))
    k = int(rng.integers(4, 12))
    host = rng.integers(0, m, k)
    u = rng.normal(size=(k, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    c = np.vstack([big, big[host] + u * rng.uniform(0.8, 1.05, (k, 1)) * 1.2])
    return c, np.concatenate([np.full(m, 1.2), rng.uniform(0.05, 0.3, k)])


KINDS = {"random": _random, "groove": groove_set, "satellites": satellite_set, "row": _row,
         "ratio20": _ratio20, "near_hidden": _near_hidden}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", default=list(KINDS), choices=list(KINDS))
    ap.add_argument("--sets", type=int, default=100, help="sets per kind")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    print("| kind | sets | closed edges (oracle) | sets missing one | sets missing a face |")
    print("|---|---:|---:|---:|---:|")
    bad = 0
    for kind in a.kinds:
        rng = np.random.default_rng(a.seed)
        loops = miss_c = miss_f = 0
        t0 = time.perf_counter()
        for _ in range(a.sets):
            c, r = KINDS[kind](rng)
            d = voronoi.build(c, r)
            want = closed_edges_by_sampling(c, r)
            loops += len(want)
            miss_c += bool(set(want) - set(map(tuple, d.closed_edges.tolist())))
            faces = set(faces_by_sampling(c, r, nrho=60, nphi=48))
            miss_f += bool(faces - set(map(tuple, d.faces.tolist())))
        bad += miss_c + miss_f
        sec = time.perf_counter() - t0
        print(f"| {kind} | {a.sets} | {loops} | {miss_c} | {miss_f} |  ({sec:.0f} s)", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
