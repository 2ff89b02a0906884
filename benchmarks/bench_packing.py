"""Packing benchmark beside the thesis's reported counts and seconds (chapter 7.1).

Set-ups: cube sides 20-60 with equal radii 3 and 4 (Table 7.3, thesis: V algorithm) and with
rmin 2 and 3 (Tables 7.1 V / 7.2 VE; rmax unbounded here, the thesis does not state it); cylinders of
diameter 20-90 with height = diameter (the thesis's heights are not all stated; Tables 7.4-7.6); the
bunny and kitten scaled to a bounding-box diagonal of 100 with rmin 0.9, rmax 50 (Figs. 7.15-7.17).

Run: ``python benchmarks/bench_packing.py [--quick] [--only cube-eq,cyl-eq,...] [--match LABEL,...]
[--timeout S]`` (``--match`` runs only the rows with these exact labels).
Each case runs in a child process with a wall-clock limit (default 120 s) so one slow case does
not block the table; a case over the limit prints ``timeout``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT / ".." / "shared" / "meshes"

# thesis counts / seconds: {(side, r): (count, seconds)}
T73 = {(20, 3): (26, 1.227), (30, 3): (63, 24.43), (40, 3): (160, 437.658), (50, 3): (339, 1941.351),
       (60, 3): (606, 100031.398), (20, 4): (19, 0.514), (30, 4): (36, 3.354), (40, 4): (63, 27.556),
       (50, 4): (122, 281.807), (60, 4): (227, 1065.883)}
T71 = {(20, 2): (39, 3.168), (30, 2): (64, 14.819), (40, 2): (131, 73.569), (50, 2): (163, 157.03),
       (60, 2): (314, 1135.712), (20, 3): (23, 0.995), (30, 3): (48, 6.645), (40, 3): (68, 36.839),
       (50, 3): (110, 65.256), (60, 3): (224, 417.513)}
T72 = {(20, 2): (49, 5.58), (30, 2): (108, 82.699), (40, 2): (248, 600.971), (50, 2): (62, 45.539),
       (60, 2): (99, 168.742), (20, 3): (19, 0.56), (30, 3): (43, 4.112), (40, 3): (64, 7.167),
       (50, 3): (81, 22.375), (60, 3): (71, 23.8623)}
T76 = {(20, 3): (14, 0.153), (30, 3): (64, 32.251), (40, 3): (128, 171.101), (50, 3): (123, 53.425),
       (60, 3): (492, 6952.4936), (20, 4): (14, 0.152), (30, 4): (14, 0.152), (40, 4): (68, 36.864),
       (50, 4): (117, 156.733), (60, 4): (86, 18.454)}
T74 = {(20, 1): (28, 6.08), (30, 1): (35, 10.55), (40, 1): (40, 11.754), (50, 1): (35, 9.134), (60, 1): (54, 58.884),
       (70, 1): (87, 253.36), (80, 1): (87, 211.808), (90, 1): (75, 129.934), (20, 2): (32, 8.35), (30, 2): (29, 5.512),
       (40, 2): (33, 9.001), (50, 2): (34, 8.002), (60, 2): (48, 42.873), (70, 2): (77, 190.152), (80, 2): (54, 60.65),
       (90, 2): (46, 37.24), (20, 3): (14, 0.144), (40, 3): (30, 5.6), (50, 3): (34, 7.411), (60, 3): (34, 10.612),
       (70, 3): (62, 83.111), (80, 3): (48, 28.3), (90, 3): (38, 15.107)}


def cases(quick):
    sides = (20, 40, 60) if quick else (20, 30, 40, 50, 60)
    for r in (3, 4):
        for L in sides:
            yield ("cube-eq", f"cube {L} r={r}", ("box", L), dict(radius=float(r)), T73.get((L, r)), "7.3 V")
    for rm in (2, 3):
        for L in sides:
            yield ("cube-var", f"cube {L} rmin={rm}", ("box", L), dict(rmin=float(rm)), T72.get((L, rm)), "7.2 VE")
    diams = (20, 60, 90) if quick else (20, 30, 40, 50, 60, 70, 80, 90)
    for r in (3, 4):
        for D in diams:
            if D <= 60:
                yield ("cyl-eq", f"cylinder D=H={D} r={r}", ("cyl", D), dict(radius=float(r)), T76.get((D, r)), "7.6 V")
    for rm in (1, 2, 3):
        for D in diams:
            yield ("cyl-var", f"cylinder D=H={D} rmin={rm}", ("cyl", D), dict(rmin=float(rm)), T74.get((D, rm)), "7.4 VE")
    for name in ("bunny", "kitten"):
        yield ("mesh", f"{name} diag 100, rmin 0.9 rmax 50", ("mesh", name), dict(rmin=0.9, rmax=50.0), None, "Fig 7.15-7.17")
    # not the thesis's set-up: the rmin at which the bunny's largest-first packing reaches 0.85
    # (``--only mesh-fine``, not in ``--quick``; see benchmarks/README.md and packing_voids.py)
    for rm in () if quick else (0.6, 0.45):
        yield ("mesh-fine", f"bunny diag 100, rmin {rm:g} rmax 50", ("mesh", "bunny"),
               dict(rmin=rm, rmax=50.0), None, "-")


def _run(spec, kw, q):
    import numpy as np

    from vdswarp import packing

    kind, arg = spec
    if kind == "box":
        cont = packing.Box(arg, arg, arg)
    elif kind == "cyl":
        cont = packing.Cylinder(arg, arg)
    else:
        import trimesh

        m = trimesh.load(str(MESHES / f"{arg}.obj"), process=False)
        diag = float(np.linalg.norm(np.ptp(np.asarray(m.vertices), axis=0)))
        cont = packing.MeshContainer(MESHES / f"{arg}.obj", scale=100.0 / diag)
    res = packing.pack(cont, **kw)
    s = res.stats
    q.put({"count": s["count"], "fraction": s["volume_fraction"], "seconds": s["seconds"]})


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", default="")
    ap.add_argument("--match", default="", help="comma-separated labels to run, e.g. 'cylinder D=H=70 rmin=1'")
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--json", help="write the rows here")
    a = ap.parse_args(argv)
    only = set(filter(None, a.only.split(",")))
    match = set(filter(None, (m.strip() for m in a.match.split(","))))
    rows = []
    print("| set-up | thesis table | thesis count | thesis s | count | volume fraction | s |")
    print("|---|---|---:|---:|---:|---:|---:|")
    ctx = mp.get_context("spawn")
    for group, label, spec, kw, ref, table in cases(a.quick):
        if only and group not in only:
            continue
        if match and label not in match:
            continue
        q = ctx.Queue()
        p = ctx.Process(target=_run, args=(spec, kw, q))
        p.start()
        p.join(a.timeout)
        if p.is_alive():
            p.terminate()
            p.join()
            out = None
        else:
            out = q.get() if not q.empty() else None
        rc, rs = (str(ref[0]), f"{ref[1]:g}") if ref else ("-", "-")
        if out:
            print(f"| {label} | {table} | {rc} | {rs} | {out['count']} | {out['fraction']:.3f} | {out['seconds']:.2f} |", flush=True)
        else:
            print(f"| {label} | {table} | {rc} | {rs} | timeout (> {a.timeout:g} s) | | |", flush=True)
        rows.append({"setup": label, "thesis": ref, "ours": out})
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
