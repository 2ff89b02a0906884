"""Seconds per granular step and the phase breakdown for the cylinder scene at 156, 2,000, 10,000 balls.

Run: ``python benchmarks/bench_granular.py --device cpu [--sizes 156 2000 10000] [--steps 5]
[--contacts diagram|grid] [--diagram update|build]``. Each size settles for ``--warmup`` steps first (not timed: the balls
start apart, contacts appear once they land), then times ``--steps`` steps and prints a table.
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
    p.add_argument("--warmup", type=int, default=8)
    p.add_argument("--contacts", choices=("diagram", "grid"), default="diagram")
    p.add_argument("--diagram", choices=("update", "build"), default="update",
                   help="repair the previous diagram (Diagram.update, the default) or rebuild it")
    a = p.parse_args(argv)
    phases = ("sph", "to_host", "diagram", "resolve", "walls", "to_device")
    print("| balls | contacts | s/step | " + " | ".join(phases) + " | contacts/step |")
    print("|---" * (len(phases) + 4) + "|")
    for n in a.sizes:
        ns = argparse.Namespace(balls=n, r_max=0.004, ratio=2.0, seed=0, device=a.device)
        sc = cylinder.build(ns)
        params = {**sc.granular.__dict__, "contacts": a.contacts, "diagram_update": a.diagram == "update"}
        solver = GranularSolver(sc.model, GranularParams(**params))
        for _ in range(a.warmup):
            solver.step(sc.state, sc.dt)
        solver.timers = PhaseTimers()
        t = time.perf_counter()
        c = 0
        for _ in range(a.steps):
            c += solver.step(sc.state, sc.dt)["contacts"]
        wall = (time.perf_counter() - t) / a.steps
        sec = solver.timers.seconds
        row = " | ".join(f"{sec.get(k, 0.0) / a.steps:.4f}" for k in phases)
        print(f"| {n:,} | {a.contacts} | {wall:.3f} | {row} | {c // a.steps} |", flush=True)


if __name__ == "__main__":
    main()
