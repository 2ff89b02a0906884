"""Nearly degenerate input against an exact reference (not a test; needs scipy: ``pip install scipy``).

Equal balls make the Voronoi diagram of balls the ordinary Voronoi diagram of the centres, so its
vertices are the Delaunay tetrahedra, which qhull (scipy.spatial.Delaunay) computes robustly. A
cubic lattice moved by a tiny jitter is the hard case: the eight balls of each cell are
cospherical to about the jitter. For each jitter, ``--sets`` lattices of ``--side``^3 balls; a
tetrahedron whose circumradius is past the far radius (1e4 x the extent; slivers on the flat
faces of the hull) is at infinity under the diagram's far rule and left out. Reported: tetrahedra
missing from the diagram (outside a merged degenerate vertex), Delaunay edges missing from the
faces, faces that are no Delaunay edge (outside the generator pairs of a merged vertex), and
degree-4 vertices that a ball enters by more than 1e-10 (a wrong split of a cell).

    python benchmarks/lattice_vs_qhull.py --sets 6 --side 6
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vdswarp import voronoi  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sets", type=int, default=6)
    p.add_argument("--side", type=int, default=6)
    p.add_argument("--jitters", type=float, nargs="+", default=[1e-6, 1e-7, 1e-8, 1e-9])
    a = p.parse_args(argv)
    try:
        from scipy.spatial import Delaunay
    except ImportError:
        sys.exit("lattice_vs_qhull.py needs scipy (pip install scipy)")
    g = np.stack(np.meshgrid(*[np.arange(a.side)] * 3, indexing="ij"), -1).reshape(-1, 3).astype(float)
    r0 = 0.3
    print("| jitter | tetrahedra | missing | faces lost | spurious faces | degree-4 vertices | entered > 1e-10 | merged |")
    print("|---|---|---|---|---|---|---|---|")
    for jit in a.jitters:
        tot = np.zeros(7, dtype=np.int64)
        for s in range(a.sets):
            rng = np.random.default_rng(100 + s)
            c = g + rng.normal(scale=jit, size=g.shape)
            r = np.full(len(g), r0)
            d = voronoi.build(c, r)
            simp = np.sort(Delaunay(c, qhull_options="Qbb Qc Qz Q12 Qt").simplices, axis=1)
            P = c[simp]
            A = 2.0 * (P[:, 1:] - P[:, :1])
            b = (P[:, 1:] ** 2).sum(2) - (P[:, :1] ** 2).sum(2)
            ok = np.abs(np.linalg.det(A)) > 1e-300
            cen = np.full((len(simp), 3), np.inf)
            cen[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
            far = 1e4 * (np.linalg.norm(np.ptp(c, axis=0)) + 2 * r0)
            simp = simp[np.linalg.norm(cen - P[:, 0], axis=1) < 0.5 * far]
            tets = set(map(tuple, simp.tolist()))
            edges = {e for t in tets for e in itertools.combinations(t, 2)}
            merged = [set(d.vertex_generators(v).tolist()) for v in np.nonzero(d.vertex_degree > 4)[0]]
            mpairs = {e for m in merged for e in itertools.combinations(sorted(m), 2)}
            ours = set(map(tuple, d.vertex_balls.tolist()))
            faces = set(map(tuple, d.faces.tolist()))
            missing = [t for t in tets - ours if not any(set(t) <= m for m in merged)]
            four = np.nonzero(d.vertex_degree == 4)[0]
            gap = np.linalg.norm(c[None] - d.vertex_centers[four, None], axis=2) - r0 - d.vertex_radii[four, None]
            tot += [len(tets), len(missing), len(edges - faces), len((faces - edges) - mpairs), len(four),
                    int((gap.min(axis=1) < -1e-10).sum()), len(merged)]
        print(f"| {jit:g} | " + " | ".join(str(int(x)) for x in tot) + " |")


if __name__ == "__main__":
    main()
