"""Where a packing leaves its volume empty: uncovered share by depth below the container wall.

Packs a mesh (``../shared/meshes/NAME.obj`` scaled to a bounding-box diagonal of 100, the
benchmark's set-up) or a sphere (an icosphere of radius R, 5 subdivisions) with different radii,
then samples points uniformly in the container and reports, by brute force (every ball, the wall
distance from ``MeshContainer.clearance``):

- the uncovered share (points in no ball) and the largest clearance (room for a ball there; a
  saturated packing has none of rmin or more),
- for shells of depth [0, 1), [1, 2), [2, 4) and >= 4 x rmin below the wall: the shell's share of the
  volume, its uncovered share, and what that adds to the uncovered volume.

A bound for the outer shell: a ball of radius >= rmin touching a flat wall fills at most 2/3 of
the prism over its footprint in the slab of depth rmin (cap volume over footprint x rmin:
(rho - rmin/3) / (2 rho - rmin), 2/3 at rho = rmin), and the footprints never overlap (each
ball's part of the shell reaches up to depth rmin), so that shell is at most 2/3 full (~0.60 for
equal balls, whose footprints cover at most 0.9069 of the wall).

    python benchmarks/packing_voids.py bunny --rmin 0.9 --rmax 50
    python benchmarks/packing_voids.py sphere --radius 10 --rmin 0.5 --rmax 5
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vdswarp import packing  # noqa: E402

MESHES = ROOT / ".." / "shared" / "meshes"


def container(name: str, radius: float, tmp: Path):
    import trimesh

    if name == "sphere":
        path = tmp / "sphere.obj"
        trimesh.creation.icosphere(subdivisions=5, radius=radius).export(path)
        return packing.MeshContainer(path), np.full(3, -radius), np.full(3, radius)
    path = MESHES / f"{name}.obj"
    m = trimesh.load(str(path), process=False)
    v = np.asarray(m.vertices)
    s = 100.0 / float(np.linalg.norm(np.ptp(v, axis=0)))
    return packing.MeshContainer(path, scale=s), v.min(axis=0) * s, v.max(axis=0) * s


def clearance(cont, centers, radii, lo, hi, n: int, seed: int):
    """Sample points inside (uniform in the box, kept where the wall clearance is > 0); returns
    (clearance to every ball and the wall, wall clearance)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(lo, hi, (n, 3))
    wall = cont.clearance(p)
    p, wall = p[wall > 0], wall[wall > 0]
    gap = np.empty(len(p))
    for s in range(0, len(p), 8192):
        q = p[s:s + 8192]
        gap[s:s + 8192] = (np.linalg.norm(q[:, None, :] - centers[None], axis=2) - radii[None]).min(axis=1)
    return np.minimum(gap, wall), wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("name", help="bunny, kitten (../shared/meshes) or sphere")
    ap.add_argument("--radius", type=float, default=10.0, help="sphere radius")
    ap.add_argument("--rmin", type=float, default=0.9)
    ap.add_argument("--rmax", type=float, default=50.0)
    ap.add_argument("--samples", type=int, default=400_000)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        cont, lo, hi = container(a.name, a.radius, Path(tmp))
        t0 = time.perf_counter()
        res = packing.pack(cont, rmin=a.rmin, rmax=a.rmax)
        secs = time.perf_counter() - t0
        cl, wall = clearance(cont, res.centers, res.radii, lo, hi, a.samples, a.seed)
    s = res.stats
    print(f"{a.name}: rmin {a.rmin:g}, rmax {a.rmax:g}: {s['count']} balls, volume fraction "
          f"{s['volume_fraction']:.4f}, {secs:.1f} s, largest ball {res.radii.max():.3f}")
    print(f"samples inside {len(cl)}: uncovered {(cl > 0).mean():.4f}, largest clearance {cl.max():.3f} "
          f"({cl.max() / a.rmin:.2f} rmin)")
    print("| depth below the wall (x rmin) | share of the volume | uncovered there | adds to uncovered |")
    print("|---|---:|---:|---:|")
    for d0, d1 in ((0, 1), (1, 2), (2, 4), (4, np.inf)):
        sh = (wall >= d0 * a.rmin) & (wall < d1 * a.rmin)
        share = sh.mean()
        unc = (cl[sh] > 0).mean() if sh.any() else 0.0
        print(f"| {d0:g}-{d1:g} | {share:.3f} | {unc:.3f} | {share * unc:.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
