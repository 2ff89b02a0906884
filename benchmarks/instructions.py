"""Instructions executed by one kernel's launches in a build, per kernel variant (not a test).

On the 2-core box wall-clock times of one benchmark drift by 20-40 % from minute to minute, so a
change of a few % cannot be timed. Instruction counts under valgrind's callgrind are exact and
repeatable: this script records the launches of ``--kernel`` during one one-thread ``build`` (or
``update``, ``--move``), then replays them under ``valgrind --tool=callgrind`` with the installed
``vdswarp.kernels.apollonius`` and with each VARIANT (a copy of ``kernels/apollonius.py`` with a
change), counting only the replays (``callgrind_control`` toggles the instrumentation), and prints
one count per module. Outputs are compared with ``benchmarks/replay_kernel.py`` (same variants).
Counts are a proxy for time, not time: they miss cache and memory stalls and branch
mispredictions. Confirm a gain with interleaved replays (``replay_kernel.py``): a per-ball box
test before the corner tests of ``hull_clear`` cut an update's trace instructions by 9.4 % and
made its replay 12-20 % slower (six data-dependent branches a ball, against four branch-light
corner forms), and the 1.75 growth's -2.5 % on 3dlb did not show in its replays (0.403 against
0.402 s); the flat-face change's -14 % on a landing bed did (0.51 -> 0.45 s).

    python benchmarks/instructions.py /tmp/variant.py                         # 3dlb, trace_from
    python benchmarks/instructions.py --balls random:10000 --subset unbounded /tmp/variant.py

``--subset`` replays only some items of ``trace_from`` (by the installed module's outcome:
``bounded`` / ``unbounded`` edges, or ``one-segment`` / ``more-segments`` traces). Needs valgrind
(Debian's package); one replay of a 10k-ball build's traces takes ~20 s under it.
"""

from __future__ import annotations

import argparse
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BALLS = ROOT.parent / "shared" / "data" / "balls" / "voronotalt_3dlb.xyzr"
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

#: trace_from's per-item inputs (positions in its argument list; 20 is the item offset, 0 here)
TRACE_PER_ITEM = (6, 7, 8, 9, 10, 12, 13, 14, 15, 16, 17, 18, 19)
SUBSETS = {
    # trace_from outputs: out_e (item 15 of the inputs), out_work (19: solves, search rounds)
    "all": lambda e, w: np.ones(len(e), dtype=bool),
    "bounded": lambda e, w: e >= 0,
    "unbounded": lambda e, w: e < 0,
    "one-segment": lambda e, w: w[:, 1] == 1,
    "more-segments": lambda e, w: w[:, 1] > 1,
}


def _encode(a, rows=None):
    import warp as wp

    if isinstance(a, wp.array):
        x = a.numpy()
        return ("array", (x if rows is None else x[rows]).copy(), a.dtype)
    if hasattr(a, "_cls"):
        return ("struct", a._cls.cls.__name__, {f: _encode(getattr(a, f)) for f in a._cls.vars})
    return ("value", a)


def _decode(x, mod):
    import warp as wp

    if x[0] == "array":
        return wp.array(x[1], dtype=x[2], device="cpu")
    if x[0] == "struct":
        s = getattr(mod, x[1])()
        for f in s._cls.vars:  # (a variant's struct may lack new fields, or add some)
            if f in x[2]:
                setattr(s, f, _decode(x[2][f], mod))
        return s
    return x[1]


def record(args, path: Path) -> int:
    """Record the launches (inputs and the installed module's outputs) to ``path``."""
    import replay_kernel as rk
    import warp as wp

    from vdswarp import voronoi

    c, r = rk.load_balls(args.balls)
    calls = rk.record(args.kernel, c, r, args.move)
    rec = []
    for dim, inputs in calls:
        wp.launch(getattr(voronoi.K, args.kernel), dim=dim, inputs=inputs, device="cpu")
        rows = None
        if args.kernel == "trace_from" and args.subset != "all":
            rows = np.nonzero(SUBSETS[args.subset](inputs[15].numpy(), inputs[19].numpy()))[0]
            if not len(rows):
                continue
        rec.append((dim if rows is None else len(rows),
                    [_encode(a, rows if k in TRACE_PER_ITEM else None) for k, a in enumerate(inputs)]))
    with open(path, "wb") as f:
        pickle.dump(rec, f)
    return len(rec)


def replay(path: Path, kernel: str, variants: list[str]) -> None:
    """Under callgrind: replay the recorded launches per module, one dump each."""
    import replay_kernel as rk
    import warp as wp

    from vdswarp import voronoi

    with open(path, "rb") as f:
        rec = pickle.load(f)
    mods = [("installed", voronoi.K)] + [(Path(v).stem, rk.load_variant(v)) for v in variants]
    pid = str(os.getpid())
    for name, mod in mods:
        launches = []
        for dim, inputs in rec:
            launches.append((dim, [_decode(x, mod) for x in inputs]))
        fn = getattr(mod, kernel)
        wp.launch(fn, dim=1, inputs=launches[0][1], device="cpu")  # load the module first
        subprocess.run(["callgrind_control", "-z", pid], capture_output=True, check=False)
        subprocess.run(["callgrind_control", "-i", "on", pid], capture_output=True, check=False)
        for dim, args in launches:
            wp.launch(fn, dim=dim, inputs=args, device="cpu")
        subprocess.run(["callgrind_control", "-i", "off", pid], capture_output=True, check=False)
        subprocess.run(["callgrind_control", "-d", name, pid], capture_output=True, check=False)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", nargs="*", help="copies of kernels/apollonius.py with a change")
    ap.add_argument("--balls", default=str(BALLS),
                    help="an XYZR or .npz file, or random:N (default: 3dlb)")
    ap.add_argument("--kernel", default="trace_from")
    ap.add_argument("--move", type=float, default=0.0, help="record the update after moves of up to this x r")
    ap.add_argument("--subset", choices=sorted(SUBSETS), default="all", help="trace_from items to replay")
    ap.add_argument("--replay", metavar="RECORD", help=argparse.SUPPRESS)  # (the run under valgrind)
    a = ap.parse_args(argv)
    if a.replay:
        replay(Path(a.replay), a.kernel, a.variants)
        return 0
    if a.subset != "all" and a.kernel != "trace_from":
        ap.error("--subset applies to trace_from only")
    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "launches.pkl"
        if not record(a, rec):
            print(f"no launch of {a.kernel} in that run", file=sys.stderr)
            return 1
        import replay_kernel as rk
        import warp as wp

        for v in a.variants:  # compiled here (into Warp's kernel cache), not under valgrind
            wp.load_module(rk.load_variant(v), device="cpu")
        cmd = ["valgrind", "--tool=callgrind", "--instr-atstart=no", sys.executable, __file__,
               "--replay", str(rec), "--kernel", a.kernel, *a.variants]
        log = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, check=False)
        counts = {}
        for out in sorted(Path(tmp).glob("callgrind.out.*.*")):
            text = out.read_text()
            name = next(ln.split("dump ", 1)[1] for ln in text.splitlines() if ln.startswith("desc: Trigger"))
            counts[name] = int(next(ln.split()[1] for ln in text.splitlines() if ln.startswith("totals:")))
        if "installed" not in counts:
            print(log.stderr[-2000:], file=sys.stderr)
            return 1
    base = counts.pop("installed")
    print(f"{a.kernel} on {a.balls} ({a.subset}): instructions under callgrind")
    print(f"  {'installed':24s} {base:16,d}")
    for name, v in counts.items():
        print(f"  {name:24s} {v:16,d}  {100.0 * (v - base) / base:+.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
