"""``vdswarp pack``: pack balls into a cube/box, a cylinder or a closed triangle mesh."""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from .cli import UserError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "pack",
        help="pack balls into a box, cylinder or mesh, guided by the Voronoi diagram",
        description=(
            "Pack balls into a container. A box occupies [0,LX]x[0,LY]x[0,LZ]; a cylinder has the z axis "
            "as axis, base z=0, top z=H; a mesh keeps its own coordinates (times --scale)."
        ),
    )
    p.add_argument("container", choices=("cube", "box", "cylinder", "mesh"))
    p.add_argument("path", nargs="?", help="mesh file (OBJ/PLY/STL/OFF) for 'mesh'")
    p.add_argument("--size", type=float, help="cube side L")
    p.add_argument("--box", type=float, nargs=3, metavar=("LX", "LY", "LZ"), help="box sides")
    p.add_argument("--diameter", type=float, help="cylinder diameter D")
    p.add_argument("--height", type=float, help="cylinder height H")
    p.add_argument("--scale", type=float, help="mesh scale factor (default 1)")
    p.add_argument("--radius", type=float, help="equal radii r")
    p.add_argument("--rmin", type=float, help="smallest radius (different radii)")
    p.add_argument("--rmax", type=float, help="largest radius (default: unbounded)")
    p.add_argument("--algorithm", choices=("V", "VE", "dense"), default="dense", help="candidates (default dense)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-balls", type=int, default=10_000_000)
    p.add_argument("--output", help="OUT.xyzr | .npz | .ply | .usd")
    p.add_argument("--stats", help="OUT.json with count, volume fraction, seconds, histogram, iterations")
    p.add_argument("--plot", help="OUT.png: per-iteration counts (thesis Fig. 7.2; needs matplotlib)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=run)


#: the container options and the containers they apply to
_FLAGS = {
    "--size": ("size", ("cube", "box")),
    "--box": ("box", ("cube", "box")),
    "--diameter": ("diameter", ("cylinder",)),
    "--height": ("height", ("cylinder",)),
    "--scale": ("scale", ("mesh",)),
    "a mesh path": ("path", ("mesh",)),
}


def _check_flags(a):
    """A container option given for a container it does not apply to is an error naming it."""
    for flag, (attr, kinds) in _FLAGS.items():
        if getattr(a, attr) is not None and a.container not in kinds:
            raise UserError(f"{flag} does not apply to '{a.container}' (only to {' and '.join(kinds)})")


def _container(a):
    from . import packing

    _check_flags(a)
    if a.container in ("cube", "box"):
        if a.box is not None and a.size is not None:
            raise UserError("give either --size or --box, not both")
        if a.box is not None:
            return packing.Box(*a.box)
        if a.size is None:
            raise UserError(f"'{a.container}' needs --size L or --box LX LY LZ")
        return packing.Box(a.size, a.size, a.size)
    if a.container == "cylinder":
        if a.diameter is None or a.height is None:
            raise UserError("'cylinder' needs --diameter D and --height H")
        return packing.Cylinder(a.diameter, a.height)
    if not a.path:
        raise UserError("'mesh' needs a mesh file: vdswarp pack mesh PATH")
    return packing.MeshContainer(a.path, scale=1.0 if a.scale is None else a.scale)


def _check_output(path):
    from .io import check_output_path

    if path is None:
        return
    check_output_path(path, "--output")  # (first: an empty or folder path has no suffix to name)
    ext = Path(path).suffix.lower()
    if ext not in (".xyzr", ".txt", ".npz", ".ply", ".usd", ".usda"):
        raise UserError(f"--output {path}: unknown format {ext!r} (use .xyzr, .npz, .ply, .usd or .usda)")


def write_ply_spheres(path, centers, radii):
    """ASCII PLY of the ball centres with a ``radius`` vertex property (atomic)."""
    from .io import atomic_write

    lines = [
        "ply",
        "format ascii 1.0",
        f"element vertex {len(radii)}",
        "property double x",
        "property double y",
        "property double z",
        "property double radius",
        "end_header",
    ]
    lines += [f"{c[0]:.17g} {c[1]:.17g} {c[2]:.17g} {r:.17g}" for c, r in zip(centers, radii)]
    atomic_write(path, "\n".join(lines) + "\n")


def run(a) -> int:
    from . import packing
    from .io import atomic_write, check_not_input, check_output_path, write_balls

    if a.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise UserError("--plot needs matplotlib (pip install matplotlib)") from None
    _check_output(a.output)
    seen = {}
    for flag, path in (("--output", a.output), ("--stats", a.stats), ("--plot", a.plot)):
        if path is not None:  # ("" is an error there, not "no output")
            if flag != "--output":
                check_output_path(path, flag)
            key = os.path.realpath(path)
            if key in seen:
                raise UserError(f"{flag} and {seen[key]} name the same file {path!r}: give each its own")
            seen[key] = flag
    if a.container == "mesh" and a.path:
        check_not_input((("--output", a.output), ("--stats", a.stats), ("--plot", a.plot)), (("mesh", a.path),))
    if a.max_balls < 1:
        raise UserError(f"--max-balls must be at least 1, got {a.max_balls}")
    if a.seed < 0:
        raise UserError(f"--seed must be a whole number >= 0, got {a.seed}")
    cont = _container(a)
    for note in getattr(cont, "repairs", ()):
        print(f"vdswarp: note: {a.path}: {note}", file=sys.stderr)
    res = packing.pack(
        cont, radius=a.radius, rmin=a.rmin, rmax=a.rmax, algorithm=a.algorithm, seed=a.seed,
        max_balls=a.max_balls, quiet=a.quiet,
    )
    s = res.stats
    if a.output:
        ext = Path(a.output).suffix.lower()
        if ext == ".ply":
            write_ply_spheres(a.output, res.centers, res.radii)
        elif ext.startswith(".usd"):
            from .usd import UsdWriter

            # one frame: the packing (UsdGeom.Points, widths = 2 r) with its float64 values as primvars
            w = UsdWriter(a.output, fps=1.0, exact=True, kind="packing")
            w.write_frame(0, res.centers, res.radii)
            w.close()
        else:
            write_balls(a.output, res.centers, res.radii)
    if a.stats:
        atomic_write(a.stats, json.dumps(s, indent=1) + "\n")
    if a.plot:
        plot_iterations(a.plot, s)
    if not a.quiet:
        print(
            f"{s['count']} balls, volume fraction {s['volume_fraction']:.4f}, {s['seconds']:.2f} s "
            f"({a.algorithm}, {len(s['iterations'])} iterations)"
        )
    return 0


def plot_iterations(path, stats):
    """Thesis Fig. 7.2: per iteration, vertices found, rejected outside, tested and accepted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import atomic_path

    it = stats["iterations"]
    x = np.arange(1, len(it) + 1)
    fig, ax = plt.subplots(figsize=(7, 4))
    for k, lab in (("found", "candidates found"), ("outside", "rejected outside"), ("tested", "tested"), ("accepted", "accepted")):
        ax.plot(x, [r[k] for r in it], marker="o", ms=3, label=lab)
    ax.set_xlabel("iteration")
    ax.set_ylabel("count")
    ax.set_yscale("symlog")
    ax.legend()
    ax.set_title(f"{stats['algorithm']}: {stats['count']} balls, fraction {stats['volume_fraction']:.3f}")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
    _ = math
