"""Instructions executed by one whole ``build`` (Python, numpy and kernels), per source tree (not a test).

``instructions.py`` counts one kernel's replayed launches; a change that also moves work between
the kernels and numpy (a table that saves solves but costs lookups) needs the whole build. Each
TREE (a checkout of this repository, e.g. ``git worktree add /tmp/base <commit>``; default: this
one) runs in its own process under ``valgrind --tool=callgrind`` with the instrumentation off
until one warm-up build is done (kernels loaded, caches filled), then on for one build. Counts are
repeatable to ~0.1 % and independent of the other core's load; like every count they miss cache
misses and branch mispredictions, so confirm a gain in wall time too.

    python benchmarks/build_instructions.py /tmp/base .                  # 3dlb, one thread
    python benchmarks/build_instructions.py --balls random:10000 /tmp/base .
    python benchmarks/build_instructions.py --balls bed.npz --move 0.05 .  # the update after moves

``--balls`` takes an XYZR file, ``random:N`` (the benchmark's random set) or an ``.npz`` with
``centers`` and ``radii``. Needs valgrind (Debian's package); a 10k-ball build takes ~1 min under it.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BALLS = ROOT.parent / "shared" / "data" / "balls" / "voronotalt_3dlb.xyzr"


def child(balls: str, threads: int, move: float) -> None:
    """In the process under callgrind: warm up, then one instrumented build (or update)."""
    from vdswarp import voronoi

    # after vdswarp (imported from the TREE of PYTHONPATH): replay_kernel puts this checkout first
    rk = importlib.import_module("replay_kernel")

    c, r = rk.load_balls(balls)
    d = voronoi.build(c, r, threads=threads)
    c2 = None
    if move > 0:
        c2 = rk.moved(c, r, move)
        d.update(c2)  # (warm-up of the update's own paths)
    pid = str(os.getpid())
    subprocess.run(["callgrind_control", "-z", pid], capture_output=True, check=False)
    subprocess.run(["callgrind_control", "-i", "on", pid], capture_output=True, check=False)
    if c2 is None:
        voronoi.build(c, r, threads=threads)
    else:
        d.update(c2)
    subprocess.run(["callgrind_control", "-i", "off", pid], capture_output=True, check=False)
    subprocess.run(["callgrind_control", "-d", "counted", pid], capture_output=True, check=False)


def count(tree: Path, balls: str, threads: int, move: float) -> int:
    """Instructions of the counted build in a process that imports vdswarp from ``tree``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "cg.out"
        env = {**os.environ, "PYTHONPATH": str(tree)}
        cmd = ["valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={out}",
               sys.executable, str(Path(__file__).resolve()), "--child", "--balls", balls,
               "--threads", str(threads), "--move", str(move)]
        res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise SystemExit(f"{tree}: the run under valgrind failed:\n{res.stderr[-2000:]}")
        total = 0
        for f in Path(tmp).glob("cg.out*"):
            text = f.read_text(errors="replace")
            m = re.search(r"^totals:\s+(\d+)", text, re.M)
            if m and re.search(r"^desc: Trigger: dump counted", text, re.M):
                total += int(m.group(1))
        if total == 0:
            raise SystemExit(f"{tree}: no counted dump found")
        return total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs="*", help="checkouts of this repository (default: this one)")
    ap.add_argument("--balls", default=str(BALLS), help="an XYZR file, random:N or an .npz (default: 3dlb)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--move", type=float, default=0.0, help="count the update after moves of up to this x r")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        child(a.balls, a.threads, a.move)
        return 0
    trees = [Path(t).resolve() for t in a.trees] or [ROOT]
    what = "update" if a.move > 0 else "build"
    print(f"one {what} of {a.balls} ({a.threads} thread(s)): instructions under callgrind")
    base = None
    for t in trees:
        n = count(t, a.balls, a.threads, a.move)
        rel = "" if base is None else f"  {100.0 * (n - base) / base:+.1f} %"
        base = n if base is None else base
        print(f"  {str(t):40s} {n:>16,d}{rel}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
