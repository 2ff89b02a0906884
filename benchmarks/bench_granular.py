"""Seconds per granular step and the phase breakdown for the cylinder scene at 156, 2,000, 10,000 balls.

Run: ``python benchmarks/bench_granular.py --device cpu [--sizes 156 2000 10000] [--steps 5]
[--windows 8 30] [--contacts diagram|grid] [--diagram update|build]``. Each size runs the scene
and times ``--steps`` steps after each of the ``--windows`` step counts (default 8 and 30: the
column still falling, and landing -- at 10,000 balls the column is ~0.34 m tall and lands over
steps ~15-45, when the diagram changes most), one table row per window.
"""

from __future__ import annotations

import argparse
import time

from vdswarp.granular import GranularParams, GranularSolver, PhaseTimers
from vdswarp.scenes import cylinder


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--sizes", type=int, nargs="+", default=[156, 2000, 10000])
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--windows", type=int, nargs="+", default=[8, 30],
                   help="time --steps steps after each of these step counts (one run per size)")
    p.add_argument("--contacts", choices=("diagram", "grid"), default="diagram")
    p.add_argument("--diagram", choices=("update", "build"), default="update",
                   help="repair the previous diagram (Diagram.update, the default) or rebuild it")
    a = p.parse_args(argv)
    phases = ("sph", "to_host", "diagram", "resolve", "walls", "to_device")
    print("| balls | after step | contacts | s/step | " + " | ".join(phases) + " | contacts/step |")
    print("|---" * (len(phases) + 5) + "|")
    for n in a.sizes:
        ns = argparse.Namespace(balls=n, r_max=0.004, ratio=2.0, seed=0, device=a.device)
        sc = cylinder.build(ns)
        params = {**sc.granular.__dict__, "contacts": a.contacts, "diagram_update": a.diagram == "update"}
        solver = GranularSolver(sc.model, GranularParams(**params))
        done = 0
        for w in sorted(a.windows):
            while done < w:
                solver.step(sc.state, sc.dt)
                done += 1
            solver.timers = PhaseTimers()
            t = time.perf_counter()
            c = 0
            for _ in range(a.steps):
                c += solver.step(sc.state, sc.dt)["contacts"]
            done += a.steps
            wall = (time.perf_counter() - t) / a.steps
            sec = solver.timers.seconds
            row = " | ".join(f"{sec.get(k, 0.0) / a.steps:.4f}" for k in phases)
            print(f"| {n:,} | {w} | {a.contacts} | {wall:.3f} | {row} | {c // a.steps} |", flush=True)


if __name__ == "__main__":
    main()
