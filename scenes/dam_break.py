"""Dam break: a water column of width a and height 2a released against the back wall of a long tank.

A 3D slab (a few balls deep in y, free-slip walls) in a closed box tank of length 5a (x), height 3a
(z). The surge front ``x_front`` (largest ball centre x plus its radius, measured from the back wall
at x = 0) is recorded every frame; ``--front-csv PATH`` writes it as columns ``T,Z`` with
``T = t sqrt(2 g / a)`` and ``Z = x_front / a`` (Martin & Moyce 1952's variables: Z = 1 at T = 0).

Parameters are :data:`vdswarp.sph.WATER` rescaled to the resolution: ball radius
``r = a / (2 resolution)``, ``h = 3.4 r``, sound speed ``c = 10 sqrt(2 g 2a)`` (density varies by about 1%),
``dt = 0.24 h / c`` and the numerical viscosity scaled with ``h c``.

Output (the project's export spec, the same :class:`vdswarp.usd.UsdWriter` as the granular
scenes): ``--output OUT.usd`` (or ``.usda``) streams a USD stage with ``defaultPrim = "World"``, z up,
``metersPerUnit = 1``, ``timeCodesPerSecond = framesPerSecond = fps = 1 / frame-dt`` and time codes
0 .. ``--num-frames`` (frame number = time code): ``/World/balls`` is a ``UsdGeom.Points`` with
per-frame ``points`` [m], ``widths`` = 2 r [m], ``velocities`` [m/s] and ``ids`` (stable ball ids), and
``/World/tank`` is the tank box as a static ``UsdGeom.Mesh``. ``--output OUT.npz`` writes arrays
``positions`` (frames, n, 3) [m], ``radii`` (n,) [m], ``times`` (frames,) [s]. Outputs appear
atomically at the end (nothing on an error); a missing output folder is an error, never created.
Bad flags are one-line errors naming the flag (exit 2). Progress (frame, T, Z, ball-steps/s, ETA)
goes to stderr: one updating line on a terminal, else about ten full lines; none with ``--quiet``.

Run: ``python scenes/dam_break.py --device cpu --resolution 8 --num-frames 40 --front-csv front.csv``
(or ``vdswarp run dam_break ...`` / ``vdswarp run scenes/dam_break.py ...`` from a checkout: an SPH
scene, ``SCENE_KIND = "sph"``, with these flags, not the granular scenes' ones). SIGTERM is handled
like Ctrl-C (nothing left behind; exit 143).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from vdswarp._progress import CountLines
from vdswarp.io import _same_file, atomic_path, atomic_write, check_output_path
from vdswarp.scenes._common import (
    SceneArgumentParser,
    interrupted_exit,
    nonnegative_int,
    positive_float,
    positive_int,
    terminate_as_interrupt,
)
from vdswarp.scenes._shapes import box_mesh
from vdswarp.sph import WATER, SPHModel, SPHSolver, lattice_block
from vdswarp.usd import SUFFIXES as USD_SUFFIXES

G = 9.81
#: ``vdswarp run`` runs this script's own ``main`` (an SPH scene, not a granular one)
SCENE_KIND = "sph"


def build(
    *, a: float = 0.1, resolution: int = 10, depth_layers: int = 4, seed: int = 0, device: str | None = None
):
    """(model, state, params) of the dam break: column a x 2a, tank 5a x depth x 3a [m]."""
    if resolution < 2:
        raise ValueError(f"--resolution must be >= 2, got {resolution}")
    if depth_layers < 1:
        raise ValueError(f"--depth-layers must be >= 1, got {depth_layers}")
    r = a / (2.0 * resolution)
    h = 3.4 * r
    c = 10.0 * math.sqrt(2.0 * G * 2.0 * a)
    visc = WATER.viscosity * (h * c) / (WATER.smoothing_length * WATER.sound_speed)
    params = WATER.replace(
        particle_radius=r,
        smoothing_length=h,
        sound_speed=c,
        viscosity=visc,
        dt=0.24 * h / c,
        gravity=(0.0, 0.0, -G),
    )
    depth = depth_layers * 2.0 * r
    tank = ((0.0, 0.0, 0.0), (5.0 * a, depth, 3.0 * a))
    x, radii = lattice_block((0.0, 0.0, 0.0), (a, depth, 2.0 * a), radius=r, jitter=0.01 * r, seed=seed)
    x = np.clip(x, np.array(tank[0]) + r, np.array(tank[1]) - r)
    model = SPHModel(params, box=tank, device=device)
    return model, model.state(x, radii=radii), params


def front_position(state) -> float:
    """Surge front [m]: the largest ``x + r`` over the balls."""
    x = state.positions.numpy()
    r = state.radii.numpy()
    return float((x[:, 0] + r).max())


def check_invariants(model, state, *, tol: float = 1e-6) -> None:
    """Raise AssertionError on NaN, or a ball outside the tank (beyond ``tol`` [m])."""
    x = state.positions.numpy().astype(np.float64)
    v = state.velocities.numpy()
    r = state.radii.numpy().astype(np.float64)[:, None]
    if not (np.isfinite(x).all() and np.isfinite(v).all()):
        raise AssertionError("NaN or inf in positions or velocities")
    lo, hi = model.box
    bad = ((x < lo + r - tol) | (x > hi - r + tol)).any(axis=1)
    if bad.any():
        raise AssertionError(f"{int(bad.sum())} balls outside the tank, e.g. ball {int(np.argmax(bad))}")


def _output_kind(out) -> str | None:
    if not out:
        return None
    suffix = Path(out).suffix.lower()
    if suffix in USD_SUFFIXES:
        return "usd"
    if suffix == ".npz":
        return "npz"
    raise ValueError(f"--output must end in .usd, .usda or .npz, got {str(out)!r}")


def validate(args) -> str | None:
    """Check the flags and output paths before any work; returns the output kind (usd, npz, None).

    Raises:
        ValueError: one line naming the flag (a missing output folder included; nothing is created).
    """
    if not args.num_frames >= 1:
        raise ValueError(f"--num-frames must be >= 1, got {args.num_frames}")
    for flag, value in (("--frame-dt", args.frame_dt), ("--width", args.width)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{flag} must be a positive number, got {value!r}")
    if args.resolution < 2:
        raise ValueError(f"--resolution must be >= 2, got {args.resolution}")
    if args.depth_layers < 1:
        raise ValueError(f"--depth-layers must be >= 1, got {args.depth_layers}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    # the paths as given, before Path() drops a trailing slash or "" is taken for "no output"
    if args.output is not None:
        check_output_path(args.output, "--output")
    if args.front_csv is not None:
        check_output_path(args.front_csv, "--front-csv")
    kind = _output_kind(args.output)
    if args.front_csv:
        if args.output and _same_file(args.front_csv, args.output):
            raise ValueError("--front-csv and --output name the same file")
    return kind


def _discard(writer) -> None:
    """Drop an unfinished USD output (streams and parts folder); the output file is never touched."""
    if writer is not None and not writer.closed:
        writer.discard()


def run(args) -> dict:
    """Run the scene; returns ``{"T", "Z", "model", "state", "output"}``.

    Raises:
        ValueError: bad flags or output paths (before any simulation; nothing written).
        AssertionError: an invariant failed at the end (:func:`check_invariants`; nothing written).
    """
    from vdswarp import _warp
    from vdswarp.usd import UsdWriter

    kind = validate(args)
    _warp.init()
    model, state, params = build(
        a=args.width,
        resolution=args.resolution,
        depth_layers=args.depth_layers,
        seed=args.seed,
        device=args.device,
    )
    solver = SPHSolver(model)
    a = args.width
    dt = params.dt
    substeps = max(1, math.ceil(args.frame_dt / dt - 1e-9))
    dt = args.frame_dt / substeps
    n = state.count
    radii = state.radii.numpy().copy()
    ids = np.arange(n, dtype=np.int64)  # the state order: balls are never added, removed or sorted
    writer = None
    ts, xf = [0.0], [front_position(state)]
    frames = [state.positions.numpy().copy()] if kind == "npz" else None
    try:
        if kind == "usd":
            writer = UsdWriter(args.output, fps=1.0 / args.frame_dt, kind="sph")
            tank = box_mesh(*model.box)  # closed, outward triangles
            writer.add_mesh("tank", tank.vertices, tank.faces)
            writer.write_frame(
                0, state.positions.numpy(), radii, velocities=state.velocities.numpy(), ids=ids
            )
        if not args.quiet:
            print(
                f"dam break: {n} balls, r = {params.particle_radius * 1e3:.2f} mm, dt = {dt:.2e} s, "
                f"{substeps} substeps/frame, device {model.device}",
                file=sys.stderr,
            )
        prog = CountLines(args.num_frames, args.quiet)
        t0 = time.perf_counter()
        for f in range(1, args.num_frames + 1):
            for _ in range(substeps):
                solver.step(state, state, dt)
            ts.append(f * args.frame_dt)
            xf.append(front_position(state))
            if writer is not None:
                writer.write_frame(
                    f, state.positions.numpy(), radii, velocities=state.velocities.numpy(), ids=ids
                )
            elif frames is not None:
                frames.append(state.positions.numpy().copy())
            if not args.quiet:
                el = time.perf_counter() - t0
                rate = f * substeps * n / el if el > 0 else 0.0
                eta = el / f * (args.num_frames - f)
                prog.show(
                    f,
                    f"frame {f}/{args.num_frames}  T = {ts[-1] * math.sqrt(2 * G / a):5.2f}  "
                    f"Z = {xf[-1] / a:5.2f}  {rate:,.0f} ball-steps/s  ETA {eta:5.1f} s",
                )
        prog.close()
        check_invariants(model, state)
        T = np.asarray(ts) * math.sqrt(2.0 * G / a)
        Z = np.asarray(xf) / a
        if writer is not None:
            writer.close()
        elif frames is not None:
            with atomic_path(args.output) as tmp:
                with open(tmp, "wb") as fh:
                    np.savez(fh, positions=np.asarray(frames), radii=radii, times=np.asarray(ts))
        if args.front_csv:
            atomic_write(
                args.front_csv, "T,Z\n" + "".join(f"{t:.6f},{z:.6f}\n" for t, z in zip(T, Z, strict=True))
            )
    except BaseException:
        _discard(writer)
        raise
    out = Path(args.output) if kind else None
    return {"T": T, "Z": Z, "model": model, "state": state, "output": out}


def build_parser(prog: str = "dam_break") -> SceneArgumentParser:
    p = SceneArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    p.add_argument("--device", default=None, help="Warp device (cpu, cuda:0; default: CUDA if present)")
    p.add_argument("--num-frames", type=positive_int, default=60, help="frames to simulate (default 60)")
    p.add_argument("--frame-dt", type=positive_float, default=0.005, help="seconds per frame (default 0.005)")
    p.add_argument("--output", default=None, help="OUT.usd/.usda (points, tank mesh) or OUT.npz")
    p.add_argument("--front-csv", default=None, help="write the surge front as CSV columns T,Z")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the initial lattice jitter")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--resolution", type=int, default=10, help="balls across the column width a (default 10)")
    p.add_argument("--depth-layers", type=positive_int, default=4, help="balls across the slab (default 4)")
    p.add_argument("--width", type=positive_float, default=0.1, help="column width a [m] (default 0.1)")
    return p


def main(argv=None, *, prog: str | None = None) -> int:
    args = build_parser(prog or "dam_break").parse_args(argv)
    try:
        with terminate_as_interrupt():
            res = run(args)
    except ValueError as e:
        print(f"dam_break: error: {e}", file=sys.stderr)
        return 2
    except AssertionError as e:
        print(f"dam_break: error: invariant violated: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as e:
        return interrupted_exit("dam_break", e)
    if not args.quiet:
        wrote = f", wrote {res['output']} ({len(res['T'])} frames)" if res["output"] else ""
        print(f"final T = {res['T'][-1]:.2f}, Z = {res['Z'][-1]:.2f}{wrote}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
