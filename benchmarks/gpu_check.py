"""CUDA against CPU for the Voronoi diagram (not a test: needs a GPU; run it on the GPU machine).

The same kernels build the diagram on ``cuda:0`` and on the CPU; the topology must be identical
(vertex quadruples, edges, closed edges, faces) and the vertex radii equal to 1e-6 relative
(round-off; an H200 gave 1.5e-7 on spheres of ~1e5 tangent to four nearly collinear balls). A CUDA
``update`` after a small motion must equal a CPU ``build`` of the moved set. Prints one line per
case and exits 1 on any difference.

    python3 benchmarks/gpu_check.py  # random 2k, 10k, a lattice, 3k + 2 stray, 2 clusters, loops, GFP
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from ballsets import groove_set, satellite_set  # noqa: E402

from vdswarp import voronoi  # noqa: E402
from vdswarp._cmd_voronoi import random_balls  # noqa: E402
from vdswarp.io import read_balls  # noqa: E402

SAME = ("vertex_balls", "edge_balls", "edge_vertices", "closed_edges", "faces", "hidden_by")


def cases():
    yield "random 2k", *random_balls(2000, seed=3)
    yield "random 10k", *random_balls(10000, seed=0)
    rng = np.random.default_rng(0)
    g = np.stack(np.meshgrid(*[np.arange(6)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    yield "6^3 lattice 1e-4", 2.0 * g + rng.normal(scale=1e-4, size=g.shape), np.full(len(g), 0.7)
    # stray balls: the grid spans the dense part, the two far balls sit in its boundary cells
    c, r = random_balls(3000, seed=5)
    yield "3k + 2 stray", np.vstack([c, [[1.0e4, 5.0, 5.0], [-3.0e5, 2.0e5, 1.0]]]), np.append(r, [1.0, 0.8])
    # two clusters far apart: the grid's cells are as fine as in one, and each gap is one cell
    ca, ra = random_balls(2000, seed=6)
    cb, rb = random_balls(1500, seed=7)
    yield "2 clusters 1e4", np.vstack([ca, cb + 1.0e4 * np.array([1.0, 0.3, -0.2])]), np.append(ra, rb)
    yield "loops + satellites", *loop_sets()
    gfp = ROOT.parent / "shared" / "data" / "balls" / "voronota_1ema_gfp.xyzr"
    if gfp.exists():
        yield "GFP", *read_balls(gfp)


def loop_sets():
    """40 small sets 10 apart on a line (the loop pass, ``_loop_pass``): grooves of two large
    overlapping balls (closed vertex-less edges, two per small ball) and small balls on a big one
    whose cells meet only far out (``tests/ballsets.py``)."""
    rng = np.random.default_rng(9)
    cs, rs = [], []
    for s in range(40):
        c, r = (groove_set if s % 2 == 0 else satellite_set)(rng)
        cs.append(c + [10.0 * s, 0.0, 0.0])
        rs.append(r)
    return np.vstack(cs), np.concatenate(rs)


def differs(a, b) -> list:
    out = [k for k in SAME if not np.array_equal(getattr(a, k), getattr(b, k))]
    if not out and len(a.vertex_radii):
        err = np.abs(a.vertex_radii - b.vertex_radii) / (1.0 + np.abs(b.vertex_radii))
        if err.max() > 1e-6:  # spheres of ~1e5 on nearly collinear balls are known to ~1e-7 only
            out.append(f"vertex_radii (max rel {err.max():.1e})")
    return out


def main() -> int:
    bad = 0
    for name, c, r in cases():
        t0 = time.perf_counter()
        dg = voronoi.build(c, r, device="cuda:0")
        tg = time.perf_counter() - t0
        dc = voronoi.build(c, r, device="cpu")
        diff = differs(dg, dc)
        rng = np.random.default_rng(1)
        step = rng.normal(size=c.shape)
        step *= (0.05 * r * rng.uniform(0, 1, len(r)) / np.linalg.norm(step, axis=1))[:, None]
        du = dg.update(c + step)
        db = voronoi.build(c + step, r, device="cpu")
        udiff = differs(du, db)
        bad += bool(diff) + bool(udiff)
        same, usame = "yes" if not diff else diff, "yes" if not udiff else udiff
        print(f"{name:18s} balls {len(r):6d} vertices {len(dg.vertex_radii):7d} cuda build {tg:7.3f} s  "
              f"cuda==cpu: {same}  cuda update==cpu build: {usame}", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
