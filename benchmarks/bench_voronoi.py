"""Benchmark of the Voronoi diagram of balls (not a test).

Prints a table: case, balls, vertices, seconds, vertices/s, peak memory (RSS of a fresh process
per case), for random overlapping balls (r uniform in [0.5, 1.5], 0.125 balls per unit volume) and
the ball sets in ../shared/data/balls, plus the cost of ``update`` after a small motion.

    python benchmarks/bench_voronoi.py                      # 1k, 10k, 100k + proteins, CPU
    python benchmarks/bench_voronoi.py --sizes 1000000 --device cuda:0 --no-files
    python benchmarks/bench_voronoi.py --sizes --no-files --update-sizes 10000 100000 --breakdown
    python benchmarks/bench_voronoi.py --sizes --no-files --no-update --degenerate
    python benchmarks/bench_voronoi.py --sizes 3000 --no-files --no-update --outlier 1000 10000
    python benchmarks/bench_voronoi.py --sizes 10000 --no-files --no-update --clusters 1e3 1e5

``--breakdown``: for the update cases, the seconds spent in each Warp kernel during ``update``
(wall time of its launches) and the rest (numpy and Python).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BALLS = ROOT.parent / "shared" / "data" / "balls"


def one_case(spec: str, device: str, repeat: int, threads: int = 1, breakdown: bool = False) -> dict:
    import resource

    import numpy as np

    sys.path.insert(0, str(ROOT))
    from vdswarp import voronoi
    from vdswarp._cmd_voronoi import random_balls
    from vdswarp.io import read_balls

    if spec.startswith("random:"):
        c, r = random_balls(int(spec.split(":")[1]), seed=0)
    elif spec.startswith("update:"):
        c, r = random_balls(int(spec.split(":")[1]), seed=0)
    elif spec.startswith("outlier:"):  # random N plus one ball of radius 1 at (D, 0, 0)
        _, n_s, d_s = spec.split(":")
        c, r = random_balls(int(n_s), seed=0)
        c, r = np.vstack([c, [[float(d_s), 0.0, 0.0]]]), np.append(r, 1.0)
    elif spec.startswith("clusters:"):  # two random N/2 sets, the second moved by D (1, 0.3, 0)
        _, n_s, d_s = spec.split(":")
        ca, ra = random_balls(int(n_s) // 2, seed=1)
        cb, rb = random_balls(int(n_s) - int(n_s) // 2, seed=2)
        c, r = np.vstack([ca, cb + float(d_s) * np.array([1.0, 0.3, 0.0])]), np.append(ra, rb)
    elif spec.startswith("grid:"):  # M x M equal balls on a flat square grid (z = 0)
        m = int(spec.split(":")[1])
        g = np.stack(np.meshgrid(np.arange(m), np.arange(m)), -1).reshape(-1, 2).astype(float)
        c, r = np.column_stack([g, np.zeros(len(g))]), np.full(len(g), 0.3)
    elif spec.startswith("circle:"):  # N equal balls on one circle (z = 0)
        k = int(spec.split(":")[1])
        th = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
        c, r = np.column_stack([3.0 * np.cos(th), 3.0 * np.sin(th), np.zeros(k)]), np.full(k, 0.05)
    else:
        c, r = read_balls(spec)
    voronoi.build(c[:64], r[:64], device=device, threads=threads)  # compile / load kernels
    best = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        d = voronoi.build(c, r, device=device, threads=threads)
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    out = {"balls": len(r), "vertices": len(d.vertex_radii), "seconds": best}
    if spec.startswith("update:"):
        rng = np.random.default_rng(1)
        step = rng.normal(size=c.shape)
        step *= (0.05 * r * rng.uniform(0, 1, len(r)) / np.linalg.norm(step, axis=1))[:, None]
        launch = voronoi._launch
        kernels = {}

        def timed(kernel, dim, inputs, dev):
            t1 = time.perf_counter()
            launch(kernel, dim, inputs, dev)
            kernels[kernel.key] = kernels.get(kernel.key, 0.0) + time.perf_counter() - t1

        # update and rebuild alternate, best of --repeat each (the box's noise is per minute); the
        # breakdown is that of the fastest update
        tu = tb = None
        for _ in range(repeat):
            kernels.clear()
            if breakdown:
                voronoi._launch = timed
            t0 = time.perf_counter()
            d2 = d.update(c + step)
            dt = time.perf_counter() - t0
            voronoi._launch = launch
            if tu is None or dt < tu:
                tu = dt
                if breakdown:
                    out["update_kernels"] = dict(kernels)
            t0 = time.perf_counter()
            d3 = voronoi.build(c + step, r, device=device, threads=threads)
            dt = time.perf_counter() - t0
            tb = dt if tb is None else min(tb, dt)
        out["update_seconds"] = tu
        out["rebuild_seconds"] = tb
        out["update_equals_build"] = bool(
            np.array_equal(d2.vertex_balls, d3.vertex_balls) and np.array_equal(d2.faces, d3.faces)
        )
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="*", default=[1000, 10000, 100000])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeat", type=int, default=None,
                    help="best of this many builds per case (default: 3 on the CPU, whose timings "
                         "drift by 10-40 %% from minute to minute on a shared box; 1 on a GPU)")
    ap.add_argument("--threads", type=int, default=1,
                    help="CPU threads for the tracing kernels (the issue's targets are for one)")
    ap.add_argument("--no-files", action="store_true", help="skip the ball files of ../shared/data/balls")
    ap.add_argument("--no-update", action="store_true")
    ap.add_argument("--update-sizes", type=int, nargs="*", default=[10000],
                    help="random set sizes for the update case (moves of up to 0.05 r)")
    ap.add_argument("--breakdown", action="store_true", help="kernel seconds of each update")
    ap.add_argument("--json", help="also write the rows as JSON here")
    ap.add_argument("--degenerate", action="store_true",
                    help="also the slow degenerate sets: grids of 20x20 and 30x30 equal balls on a plane, "
                         "100 and 200 equal balls on one circle")
    ap.add_argument("--outlier", type=float, nargs="*", default=[],
                    help="also each random size with one more ball this far away (a stray ball: the "
                         "grid spans the dense part and puts it in a boundary cell)")
    ap.add_argument("--clusters", type=float, nargs="*", default=[],
                    help="also each random size split into two clusters this far apart (the grid "
                         "gives each gap between them one cell)")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.repeat is None:
        a.repeat = 3 if a.device == "cpu" else 1
    if a.case:
        print(json.dumps(one_case(a.case, a.device, a.repeat, a.threads, a.breakdown)))
        return 0
    cases = [f"random:{n}" for n in a.sizes]
    if not a.no_files and BALLS.is_dir():
        cases += [str(p) for p in sorted(BALLS.glob("*.xyzr"))]
    if not a.no_update:
        cases += [f"update:{n}" for n in a.update_sizes]
    cases += [f"outlier:{n}:{d:g}" for n in a.sizes for d in a.outlier]
    cases += [f"clusters:{n}:{d:g}" for n in a.sizes for d in a.clusters]
    if a.degenerate:
        cases += ["grid:20", "grid:30", "circle:100", "circle:200"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    rows = []
    print(f"device {a.device}, {a.threads} thread(s), best of {a.repeat}; one process per case "
          "(peak RSS of that process)")
    print(f"{'case':34s} {'balls':>8s} {'vertices':>9s} {'seconds':>9s} {'vertices/s':>11s} {'peak MB':>8s}")
    for spec in cases:
        r = subprocess.run(
            [sys.executable, __file__, "--case", spec, "--device", a.device, "--repeat", str(a.repeat),
             "--threads", str(a.threads)] + (["--breakdown"] if a.breakdown else []),
            capture_output=True, text=True, env=env,
        )
        if r.returncode != 0:
            print(f"{spec}: failed\n{r.stderr[-2000:]}")
            continue
        row = json.loads(r.stdout.strip().splitlines()[-1])
        row["case"] = Path(spec).name if "/" in spec else spec
        rows.append(row)
        print(f"{row['case']:34s} {row['balls']:8d} {row['vertices']:9d} {row['seconds']:9.3f} "
              f"{row['vertices'] / row['seconds']:11.0f} {row['peak_rss_mb']:8.0f}")
        if "update_seconds" in row:
            print(f"{'  update after moves <= 0.05 r':34s} {'':8s} {'':9s} {row['update_seconds']:9.3f}"
                  f"   ratio to rebuild {row['update_seconds'] / row['rebuild_seconds']:.2f},"
                  f" equals build: {row['update_equals_build']}")
            for k, sec in sorted(row.get("update_kernels", {}).items(), key=lambda kv: -kv[1]):
                print(f"    {k:30s} {sec:9.3f}")
            if row.get("update_kernels"):
                rest = row["update_seconds"] - sum(row["update_kernels"].values())
                print(f"    {'(numpy and Python)':30s} {rest:9.3f}")
    sizes = {r["balls"]: r["seconds"] for r in rows if r["case"].startswith("random:")}
    if 10000 in sizes and 100000 in sizes:
        print(f"time ratio 100k / 10k: {sizes[100000] / sizes[10000]:.1f}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
