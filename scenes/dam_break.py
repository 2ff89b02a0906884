"""Dam break: a water column of width a and height 2a released against the back wall of a long tank.

A 3D slab (a few balls deep in y, free-slip walls) in a closed box tank of length 5a (x), height 3a
(z). The surge front ``x_front`` (largest ball centre x plus its radius, measured from the back wall
at x = 0) is recorded every frame; ``--front-csv PATH`` writes it as columns ``T,Z`` with
``T = t sqrt(2 g / a)`` and ``Z = x_front / a`` (Martin & Moyce 1952's variables: Z = 1 at T = 0).

Parameters are :data:`vdswarp.sph.WATER` rescaled to the resolution: ball radius
``r = a / (2 resolution)``, ``h = 3.4 r``, sound speed ``c = 10 sqrt(2 g 2a)`` (density varies by about 1%),
``dt = 0.24 h / c`` and the numerical viscosity scaled with ``h c``.

Output: ``--output OUT.usd`` (or ``.usda``) writes a USD stage with one ``UsdGeom.Points`` prim whose
positions and widths are time-sampled per frame (frame number = time code, 1 / frame-dt codes per
second); ``--output OUT.npz`` writes arrays ``positions`` (frames, n, 3) [m], ``radii`` (n,) [m],
``times`` (frames,) [s]. Both are written atomically at the end.

Run: ``python scenes/dam_break.py --device cpu --resolution 8 --num-frames 40 --front-csv front.csv``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from vdswarp.io import atomic_path, atomic_write
from vdswarp.sph import WATER, SPHModel, SPHSolver, lattice_block

G = 9.81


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


def _write_usd(path, frames, radii, frame_dt):
    from pxr import Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max(len(frames) - 1, 0))
    stage.SetTimeCodesPerSecond(1.0 / frame_dt)
    pts = UsdGeom.Points.Define(stage, "/dam_break/balls")
    widths = Vt.FloatArray([float(w) for w in 2.0 * radii])
    for k, x in enumerate(frames):
        pts.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(x, dtype=np.float32)), k)
        pts.GetWidthsAttr().Set(widths, k)
    with atomic_path(path) as tmp:
        stage.GetRootLayer().Export(str(tmp))


def run(args) -> dict:
    """Run the scene; returns ``{"T": ..., "Z": ..., "model": ..., "state": ...}``."""
    from vdswarp import _warp

    _warp.init()
    if args.output and not str(args.output).lower().endswith((".usd", ".usda", ".usdc", ".npz")):
        raise ValueError(f"--output must end in .usd, .usda, .usdc or .npz, got {str(args.output)!r}")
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
    if not args.quiet:
        print(
            f"dam break: {n} balls, r = {params.particle_radius * 1e3:.2f} mm, dt = {dt:.2e} s, "
            f"{substeps} substeps/frame, device {model.device}",
            file=sys.stderr,
        )
    ts, xf, frames = [0.0], [front_position(state)], [state.positions.numpy().copy()]
    t0 = time.perf_counter()
    for f in range(1, args.num_frames + 1):
        for _ in range(substeps):
            solver.step(state, state, dt)
        ts.append(f * args.frame_dt)
        xf.append(front_position(state))
        if args.output:
            frames.append(state.positions.numpy().copy())
        if not args.quiet:
            el = time.perf_counter() - t0
            rate = f * substeps * n / el
            eta = el / f * (args.num_frames - f)
            print(
                f"\rframe {f}/{args.num_frames}  T = {ts[-1] * math.sqrt(2 * G / a):5.2f}  "
                f"Z = {xf[-1] / a:5.2f}  {rate:,.0f} ball-steps/s  ETA {eta:5.1f} s",
                end="",
                file=sys.stderr,
                flush=True,
            )
    if not args.quiet:
        print(file=sys.stderr)
    check_invariants(model, state)
    T = np.asarray(ts) * math.sqrt(2.0 * G / a)
    Z = np.asarray(xf) / a
    if args.front_csv:
        atomic_write(
            args.front_csv, "T,Z\n" + "".join(f"{t:.6f},{z:.6f}\n" for t, z in zip(T, Z, strict=True))
        )
    if args.output:
        out = str(args.output)
        radii = state.radii.numpy()
        if out.lower().endswith(".npz"):
            with atomic_path(out) as tmp:
                with open(tmp, "wb") as fh:
                    np.savez(fh, positions=np.asarray(frames), radii=radii, times=np.asarray(ts))
        elif out.lower().endswith((".usd", ".usda", ".usdc")):
            _write_usd(out, frames, radii, args.frame_dt)
        else:
            raise ValueError(f"--output must end in .usd, .usda, .usdc or .npz, got {out!r}")
    return {"T": T, "Z": Z, "model": model, "state": state}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default=None, help="Warp device (cpu, cuda:0; default: CUDA if present)")
    p.add_argument("--num-frames", type=int, default=60, help="frames to simulate (default 60)")
    p.add_argument("--frame-dt", type=float, default=0.005, help="seconds per frame (default 0.005)")
    p.add_argument("--output", default=None, help="OUT.usd (time-sampled points) or OUT.npz")
    p.add_argument("--front-csv", default=None, help="write the surge front as CSV columns T,Z")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial lattice jitter")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--resolution", type=int, default=10, help="balls across the column width a (default 10)")
    p.add_argument("--depth-layers", type=int, default=4, help="balls across the slab (default 4)")
    p.add_argument("--width", type=float, default=0.1, help="column width a [m] (default 0.1)")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        res = run(args)
    except ValueError as e:
        print(f"dam_break: error: {e}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(f"final T = {res['T'][-1]:.2f}, Z = {res['Z'][-1]:.2f}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
