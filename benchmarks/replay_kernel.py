"""Replay one kernel's launches from a build with variants of the kernel module (not a test).

Times a kernel change without the build's noise around it: the launches of ``--kernel`` during one
one-thread ``build`` are recorded (their inputs), then replayed with the installed
``vdswarp.kernels.apollonius`` and with each VARIANT (a copy of ``kernels/apollonius.py`` with the
change), interleaved, best of ``--repeat`` each. Every variant's outputs are compared with the
installed module's first, per array argument (in the order of the kernel's array arguments): a
change meant to be exact must report none, or differences in work counters only. The recorded
arrays are reused by every replay, so the kernel must only write its outputs (``trace_from``,
``seed_edges``, ``canonicalize_vertices`` do; a kernel that accumulates into a counter does not
fit this harness). On a noisy
box, interleaving is what makes a 5-10 % difference visible (back-to-back builds drift by 10-40 %).

    python benchmarks/replay_kernel.py /tmp/variant.py                       # 3dlb, trace_from
    python benchmarks/replay_kernel.py --balls random:10000 --kernel seed_edges /tmp/variant.py
    python benchmarks/replay_kernel.py --balls random:10000 --move 0.05 /tmp/variant.py    # update
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import warp as wp  # noqa: E402

from vdswarp import voronoi  # noqa: E402
from vdswarp._cmd_voronoi import random_balls  # noqa: E402
from vdswarp.io import read_balls  # noqa: E402

BALLS = ROOT.parent / "shared" / "data" / "balls" / "voronotalt_3dlb.xyzr"


def load_balls(spec: str) -> tuple[np.ndarray, np.ndarray]:
    """``random:N`` (the benchmark's random set, seed 0), else an XYZR or ``.npz`` file."""
    if spec.startswith("random:"):
        return random_balls(int(spec.split(":", 1)[1]), seed=0)
    return read_balls(spec)


def moved(c: np.ndarray, r: np.ndarray, move: float) -> np.ndarray:
    """The centres after every ball moved by up to ``move`` x its radius (fixed seed)."""
    rng = np.random.default_rng(1)
    u = rng.normal(size=c.shape)
    u *= (move * r * rng.uniform(0.0, 1.0, len(r)) / np.linalg.norm(u, axis=1))[:, None]
    return c + u


def record(kernel: str, c: np.ndarray, r: np.ndarray, move: float = 0.0) -> list:
    """(dim, inputs) of every launch of ``kernel`` in a one-thread build of the balls, or with
    ``move`` > 0 in the ``update`` after every ball moved by up to ``move`` x its radius."""
    calls = []
    launch = voronoi._launch

    def spy(k, dim, inputs, device):
        if k.key == kernel:
            calls.append((dim, list(inputs)))
        launch(k, dim, inputs, device)

    d = voronoi.build(c, r, threads=1) if move > 0 else None
    voronoi._launch = spy
    try:
        if d is None:
            voronoi.build(c, r, threads=1)
        else:
            d.update(moved(c, r, move))
    finally:
        voronoi._launch = launch
    return calls


def load_variant(path: str):
    name = "vdswarp.kernels." + Path(path).stem
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # (Warp resolves the module's annotations through it)
    spec.loader.exec_module(mod)
    return mod


def with_struct(mod, inputs: list) -> list:
    """The inputs with each Warp struct rebuilt as the variant module's own struct type."""
    out = []
    for a in inputs:
        cls = getattr(mod, a._cls.cls.__name__, None) if hasattr(a, "_cls") else None
        if cls is not None:
            s = cls()
            for field in s._cls.vars:  # (a variant's struct may lack new fields, or add some)
                setattr(s, field, getattr(a, field))
            a = s
        out.append(a)
    return out


def replay(mod, kernel: str, calls: list, keep: bool = False):
    outs = []
    t0 = time.perf_counter()
    for dim, inputs in calls:
        args = inputs if mod is voronoi.K else with_struct(mod, inputs)
        wp.launch(getattr(mod, kernel), dim=dim, inputs=args, device="cpu")
        if keep:
            outs.append([a.numpy().copy() for a in inputs if isinstance(a, wp.array)])
    return time.perf_counter() - t0, outs


def differing(x: np.ndarray, y: np.ndarray) -> int:
    """Items (rows of the first axis) where two arrays of one shape differ."""
    ne = x != y
    return int(ne.reshape(len(ne), -1).any(axis=1).sum()) if ne.ndim > 1 else int(ne.sum())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", nargs="*", help="copies of kernels/apollonius.py with a change")
    ap.add_argument("--balls", default=str(BALLS), help="an XYZR or .npz file, or random:N (default: 3dlb)")
    ap.add_argument("--kernel", default="trace_from")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--move", type=float, default=0.0,
                    help="record the update after moves of up to this x the radius, not the build")
    a = ap.parse_args(argv)
    c, r = load_balls(a.balls)
    calls = record(a.kernel, c, r, a.move)
    if not calls:
        print(f"no launch of {a.kernel} in that {'update' if a.move > 0 else 'build'}", file=sys.stderr)
        return 1
    mods = {"installed": voronoi.K} | {Path(p).stem: load_variant(p) for p in a.variants}
    _, ref = replay(voronoi.K, a.kernel, calls, keep=True)
    for name, mod in mods.items():
        if mod is voronoi.K:
            continue
        _, got = replay(mod, a.kernel, calls, keep=True)
        per_arg = np.zeros(len(ref[0]), dtype=np.int64)
        for g, f in zip(got, ref, strict=True):
            per_arg += [differing(x, y) for x, y in zip(g, f, strict=True)]
        where = ", ".join(f"array argument {k}: {v}" for k, v in enumerate(per_arg) if v) or "none"
        print(f"{name}: items differing from the installed module's: {where}")
    best = dict.fromkeys(mods, float("inf"))
    for _ in range(a.repeat):
        for name, mod in mods.items():
            best[name] = min(best[name], replay(mod, a.kernel, calls)[0])
    items = sum(d for d, _ in calls)
    print(f"{a.kernel}: {len(calls)} launches, {items} items; best of {a.repeat}, interleaved:")
    for name, t in best.items():
        print(f"  {name:24s} {t:.4f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
