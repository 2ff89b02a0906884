"""SPH throughput: vdswarp's solver (with triangle-mesh collision on) beside Warp's example_sph.

For each size N both run in the same process on the same device:

- **vdswarp**: a dam-break-like block of about N balls (``WATER`` preset, lattice spacing 2r, so
  ``h / spacing = kappa / 2``, 1.7 by default: ~20 neighbours) in a closed tank 4x the block's width,
  with the Stanford bunny (``../shared/meshes/bunny.obj``, scaled to the tank) as a mesh obstacle on the
  floor (swept ray + closest-point queries for every ball, every substep) and the box walls.
  One substep = hash-grid build, density + pressure, forces, integration + all walls.
- **warp example**: ``warp/examples/core/example_sph.py``'s own kernels and ``Example.step`` (its
  grid build, density, acceleration, bounds, kick, drift), with its smoothing length set so that
  its particle count ``32000 / h^3`` is N (h = 0.8 gives 62,499 as shipped). Its lattice spacing
  equals its smoothing length (h / spacing = 1: ~4-6 neighbours).

Each run is warmed up (kernel compilation, first grid builds), then timed over ``--steps``
substeps with a device synchronisation. Output: a table of ms per substep and million
particle-steps per second. ``--kappa 2`` gives vdswarp the example's h / spacing = 1.

Run: ``python benchmarks/bench_sph.py --device cuda:0`` or ``--device cpu --sizes 5000``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

from vdswarp import _warp
from vdswarp.sph import WATER, SPHModel, SPHSolver, lattice_block, load_mesh

BUNNY = Path(__file__).resolve().parents[1] / ".." / "shared" / "meshes" / "bunny.obj"


def _sync(device):
    wp.synchronize_device(device)


def bench_vdswarp(n_target: int, device: str, steps: int, warmup: int, kappa: float, mesh: bool):
    r = WATER.particle_radius
    params = WATER.replace(smoothing_length=kappa * r)
    d = 2.0 * r
    m = max(2, round((n_target / 4.0) ** (1.0 / 3.0)))  # block m x m x 4m
    bw = m * d
    x, radii = lattice_block((0, 0, 0), (bw, bw, 4 * bw), radius=r, jitter=0.001 * r, seed=1)
    tank = ((0.0, 0.0, 0.0), (4 * bw, 4 * bw, 4 * bw))
    mesh_obj = None
    if mesh:
        b = load_mesh(BUNNY, up_axis="y")
        s = 1.2 * bw / (b.bounds[1] - b.bounds[0]).max()
        b = load_mesh(b, scale=s)
        c = 0.5 * (b.bounds[0] + b.bounds[1])
        mesh_obj = load_mesh(b, translate=(2.5 * bw - c[0], 2.5 * bw - c[1], -b.bounds[0][2]))
    model = SPHModel(params, box=tank, mesh=mesh_obj, mesh_side="outside", device=device)
    state = model.state(x, radii=radii)
    solver = SPHSolver(model)
    dt = params.dt
    for _ in range(warmup):
        solver.step(state, state, dt)
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        solver.step(state, state, dt)
    _sync(device)
    el = time.perf_counter() - t0
    if not np.isfinite(state.positions.numpy()).all():
        raise RuntimeError("vdswarp run produced NaN")
    return state.count, el / steps


def bench_warp_example(n_target: int, device: str, steps: int, warmup: int):
    import warp.examples.core.example_sph as ex

    e = ex.Example.__new__(ex.Example)
    # Example.__init__ with its smoothing length (hard-coded 0.8 there) chosen for n_target
    e.verbose = False
    e.frame_dt = 1.0 / 60
    e.sim_time = 0.0
    e.smoothing_length = (32000.0 / n_target) ** (1.0 / 3.0)
    e.width = e.height = e.length = 80.0
    e.isotropic_exp = 20
    e.base_density = 1.0
    e.particle_mass = 0.01 * e.smoothing_length**3
    e.dt = 0.01 * e.smoothing_length
    e.dynamic_visc = 0.025
    e.damping_coef = -0.95
    e.gravity = -0.1
    e.n = int(e.height * (e.width / 4.0) * (e.height / 4.0) / (e.smoothing_length**3))
    e.density_normalization = (315.0 * e.particle_mass) / (64.0 * np.pi * e.smoothing_length**9)
    e.pressure_normalization = -(45.0 * e.particle_mass) / (np.pi * e.smoothing_length**6)
    e.viscous_normalization = (45.0 * e.dynamic_visc * e.particle_mass) / (np.pi * e.smoothing_length**6)
    with wp.ScopedDevice(device):
        e.x = wp.empty(e.n, dtype=wp.vec3)
        e.v = wp.zeros(e.n, dtype=wp.vec3)
        e.rho = wp.zeros(e.n, dtype=float)
        e.a = wp.zeros(e.n, dtype=wp.vec3)
        wp.launch(
            ex.initialize_particles, dim=e.n, inputs=[e.x, e.smoothing_length, e.width, e.height, e.length]
        )
        grid_size = int(e.height / (4.0 * e.smoothing_length))
        e.grid = wp.HashGrid(grid_size, grid_size, grid_size)
        e.renderer = None
        quiet = io.StringIO()  # Example.step prints its ScopedTimer
        e.sim_step_to_frame_ratio = warmup
        with contextlib.redirect_stdout(quiet):
            e.step()
        _sync(device)
        e.sim_step_to_frame_ratio = steps
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(quiet):
            e.step()
        _sync(device)
        el = time.perf_counter() - t0
    return e.n, el / steps


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default=None, help="Warp device (default: CUDA if present)")
    p.add_argument("--sizes", default="62500,500000,1200000", help="comma-separated particle counts")
    p.add_argument("--steps", type=int, default=None, help="timed substeps (default 200 GPU, 10 CPU)")
    p.add_argument("--warmup", type=int, default=None, help="untimed substeps first (default 20 GPU, 2 CPU)")
    p.add_argument("--kappa", type=float, default=WATER.kappa, help="vdswarp h / r (default %(default).2f)")
    p.add_argument("--no-mesh", action="store_true", help="vdswarp without the bunny obstacle")
    p.add_argument("--skip-warp-example", action="store_true")
    args = p.parse_args(argv)
    _warp.init()
    device = _warp.resolve_device(args.device)
    cpu = device == "cpu"
    steps = args.steps or (10 if cpu else 200)
    warmup = args.warmup if args.warmup is not None else (2 if cpu else 20)
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    dev_name = wp.get_device(device).name
    print(
        f"device: {device} ({dev_name}), warp {wp.__version__}, {steps} timed substeps after {warmup}, "
        f"vdswarp kappa = {args.kappa:.2f} (h/spacing {args.kappa / 2:.2f}), "
        f"mesh {'off' if args.no_mesh else 'on'}"
    )
    rows = []
    for n in sizes:
        nv, tv = bench_vdswarp(n, device, steps, warmup, args.kappa, not args.no_mesh)
        if args.skip_warp_example:
            nw, tw = 0, math.nan
        else:
            nw, tw = bench_warp_example(n, device, steps, warmup)
        rows.append((n, nv, tv, nw, tw))
        print(
            f"  N~{n}: vdswarp {nv} balls {tv * 1e3:.3f} ms/substep; "
            f"warp example {nw} {tw * 1e3:.3f} ms/substep",
            file=sys.stderr,
            flush=True,
        )
    hdr = (
        "| target N | vdswarp N | vdswarp ms/substep | vdswarp M particle-steps/s | "
        "warp example N | example ms/substep | example M particle-steps/s | vdswarp / example throughput |"
    )
    print(hdr)
    print("|" + "---|" * 8)
    for n, nv, tv, nw, tw in rows:
        mv = nv / tv / 1e6
        mw = nw / tw / 1e6 if nw else math.nan
        print(
            f"| {n:,} | {nv:,} | {tv * 1e3:.3f} | {mv:.2f} | {nw:,} | {tw * 1e3:.3f} | {mw:.2f} "
            f"| {mv / mw:.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
