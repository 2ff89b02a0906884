"""``vdswarp voronoi``: the Voronoi diagram of a ball set, summary and files."""

from __future__ import annotations

import argparse
import time

import numpy as np


def add_parser(sub) -> None:
    p = sub.add_parser(
        "voronoi",
        help="compute the Voronoi diagram of balls",
        description=(
            "Compute the (additively weighted) Voronoi diagram of balls and print a one-line summary. "
            "BALLS is an XYZR text file ('x y z r' per line, '#' comments) or an .npz with 'centers' and "
            "'radii'. Without BALLS, --random N generates N random overlapping balls."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("balls", nargs="?", help="ball file (.xyzr text or .npz)")
    p.add_argument("--random", type=int, metavar="N", help="use N random balls (r in [0.5, 1.5], 0.125 per unit volume)")
    p.add_argument("--seed", type=int, default=0, help="random seed for --random")
    p.add_argument("--vertices", metavar="OUT.txt", help="write vertices 'i j k l x y z R' (Voronota's layout)")
    p.add_argument("--neighbors", metavar="OUT.txt", help="write neighbour pairs 'i j' (i < j), one per line")
    p.add_argument("--output", metavar="OUT.npz", help="write every array of the diagram to an .npz")
    p.add_argument("--usd", metavar="OUT.usd",
                   help="write the balls (UsdGeom.Points) and the diagram's edges (UsdGeom.BasisCurves, "
                        "cubic Bezier) to a USD stage, in the ball file's units")
    p.add_argument("--edge-radius", type=float, metavar="R", default=None,
                   help="--usd: draw the edges whose vertex spheres have radius <= R, unbounded ends cut "
                        "at R (default: 2 x the largest ball radius)")
    p.add_argument("--device", default="cpu", help="Warp device for the kernels (cpu, cuda:0)")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="CPU threads for the kernels (default: VDSWARP_THREADS or every CPU available)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=run)


def random_balls(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n random balls: radii uniform in [0.5, 1.5], centres uniform in a cube with 0.125 balls per unit volume."""
    rng = np.random.default_rng(seed)
    side = (n / 0.125) ** (1.0 / 3.0)
    return rng.uniform(0.0, side, (n, 3)), rng.uniform(0.5, 1.5, n)


def vertices_text(d) -> str:
    """Vertices as 'i j k l x y z R' lines, sorted by quadruple then R (degenerate vertices: the
    four smallest generator indices); numbers with 17 significant digits (round-trip exact at
    any scale)."""
    rows = [
        f"{q[0]} {q[1]} {q[2]} {q[3]} {p[0]:.17g} {p[1]:.17g} {p[2]:.17g} {t:.17g}"
        for q, p, t in zip(d.vertex_balls, d.vertex_centers, d.vertex_radii)
    ]
    return "\n".join(rows) + ("\n" if rows else "")


def run(args) -> int:
    from ._progress import TimedLines
    from .cli import UserError
    from .io import atomic_path, atomic_write, check_not_input, check_output_path, read_balls, resolve_output

    if args.balls == "":
        raise UserError("BALLS: empty path, expected a ball file")
    outs = [("--vertices", args.vertices), ("--neighbors", args.neighbors), ("--output", args.output),
            ("--usd", args.usd)]
    outs = [(flag, p) for flag, p in outs if p is not None]  # "" is an error, not "no output"
    seen = {}
    for flag, p in outs:
        check_output_path(p, flag)
        target, stream = resolve_output(p, flag)
        if stream:
            continue  # /dev/null, /dev/stdout or a FIFO may take several outputs in turn
        if str(target) in seen:
            raise UserError(f"{flag} and {seen[str(target)]} name the same file {p!r}: give each its own")
        seen[str(target)] = flag
    if args.balls is not None:
        check_not_input(outs, [("BALLS", args.balls)])
    if args.usd is not None:
        from .usd import SUFFIXES

        if not args.usd.lower().endswith(SUFFIXES):
            raise UserError(f"--usd must end in {' or '.join(SUFFIXES)}, got {args.usd!r}")
    if args.edge_radius is not None and not (np.isfinite(args.edge_radius) and args.edge_radius > 0):
        raise UserError(f"--edge-radius must be positive, got {args.edge_radius!r}")

    if args.balls is not None and args.random is not None:
        raise UserError("give either BALLS or --random N, not both")
    if args.threads is not None and args.threads < 1:
        raise UserError(f"--threads must be >= 1, got {args.threads}")
    if args.balls is not None:
        centers, radii = read_balls(args.balls)
    elif args.random is not None:
        if args.random < 0:
            raise UserError(f"--random must be >= 0, got {args.random}")
        centers, radii = random_balls(args.random, args.seed)
    else:
        raise UserError("no balls: give a BALLS file or --random N (see vdswarp voronoi --help)")
    from . import voronoi

    t0 = time.perf_counter()
    # a long build shows its rounds (from 1 s on)
    lines = TimedLines(args.quiet, delay=1.0)
    d = voronoi.build(centers, radii, device=args.device, threads=args.threads,
                      progress=lambda msg: lines.show(f"[voronoi] {lines.elapsed():6.1f} s  {msg}"))
    lines.close()
    seconds = time.perf_counter() - t0
    if args.vertices is not None:
        atomic_write(args.vertices, vertices_text(d))
    if args.neighbors is not None:
        f = d.faces
        atomic_write(args.neighbors, "".join(f"{i} {j}\n" for i, j in f))
    if args.output is not None:
        with atomic_path(args.output) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(
                    fh,
                    centers=d.centers,
                    radii=d.radii,
                    hidden_by=d.hidden_by,
                    vertex_balls=d.vertex_balls,
                    vertex_centers=d.vertex_centers,
                    vertex_radii=d.vertex_radii,
                    vertex_degree=d.vertex_degree,
                    vertex_gen_offsets=d.vertex_gen_offsets,
                    vertex_gen_indices=d.vertex_gen_indices,
                    edge_balls=d.edge_balls,
                    edge_vertices=d.edge_vertices,
                    edge_dirs=d.edge_dirs,
                    closed_edges=d.closed_edges,
                    neighbor_offsets=d.neighbor_offsets,
                    neighbor_indices=d.neighbor_indices,
                )
    if args.usd is not None:
        from .usd import UsdWriter

        w = UsdWriter(args.usd, fps=1.0, exact=True, kind="voronoi", edges=True)
        try:
            _, counts, pts = d.edge_curves(max_radius=args.edge_radius)
            w.write_frame(0, d.centers, d.radii, edges=(counts, pts))
        except BaseException:
            w.discard()  # nothing resumes it: no parts folder left behind
            raise
        w.close()
    if not args.quiet:
        print(
            f"balls {d.num_balls}, vertices {len(d.vertex_radii)}, edges {len(d.edge_balls) + len(d.closed_edges)}"
            f" ({len(d.closed_edges)} closed), faces {len(d.faces)}, hidden {int(d.hidden.sum())},"
            f" vertex-less cells {len(d.vertexless_balls)}, {seconds:.3f} s"
        )
    return 0
