"""Balls poured into a cup (thesis Figure 7.20): the default main job of ``vdswarp run``.

A procedural cup (a wall profile revolved with trimesh: radius 4 cm, height 8 cm, 4 mm wall, 5 mm
bottom; a closed mesh used as a solid obstacle, ``mesh_side="outside"``) stands on the ground in a
box that catches spills. A column of ``--balls`` balls (radii ``--r-max / --ratio`` to ``--r-max``,
placed at random without overlap) is released above it and falls in.
"""

from __future__ import annotations

import numpy as np

from ..granular import GranularParams, granular_sph_params
from ..sph import SPHModel
from ._common import Scene, place_block, positive_float, positive_int, ratio_float, scene_main
from ._shapes import box_mesh, cup_mesh, cup_profile, mesh_distance, polygon_distance

DESCRIPTION = __doc__.split("\n")[0]
SECTIONS = 48


def add_arguments(p):
    p.add_argument("--balls", type=positive_int, default=400, help="number of balls (default 400)")
    p.add_argument("--r-max", type=positive_float, default=0.004, help="largest radius [m] (default 0.004)")
    p.add_argument("--ratio", type=ratio_float, default=2.0, help="r_max / r_min (default 2)")


def build(args) -> Scene:
    if args.balls < 1:
        raise ValueError(f"--balls must be >= 1, got {args.balls}")
    if not (args.r_max > 0 and args.ratio >= 1):
        raise ValueError(f"need --r-max > 0 and --ratio >= 1, got {args.r_max}, {args.ratio}")
    r_max = args.r_max
    r_min = r_max / args.ratio
    prof = cup_profile()
    mesh = cup_mesh(prof, SECTIONS)
    inner = prof[3, 0]
    half = 0.7 * inner / np.sqrt(2.0) + 0.0 * r_max
    mean_d3 = (r_min + r_max) ** 3
    height = args.balls * mean_d3 / (4 * half * half * 0.25)
    z0 = 0.09
    # at least 2.5 r_max tall, taller until every ball fits (a few balls: thinner than one ball)
    x, r, top = place_block(
        (-half, -half, z0), (half, half, z0 + height), args.balls, radius=(r_min, r_max), seed=args.seed
    )
    height = top - z0
    box = ((-0.12, -0.12, 0.0), (0.12, 0.12, z0 + height + 0.02))
    params = granular_sph_params(0.5 * (r_min + r_max))
    model = SPHModel(params, ground=0.0, box=box, mesh=mesh, mesh_side="outside", device=args.device)
    state = model.state(x, radii=r)
    lo, hi = np.array(box[0]), np.array(box[1])
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)

    def inside(xs, rs):
        ok = ((xs >= lo + rs[:, None] - 1e-6) & (xs <= hi - rs[:, None] + 1e-6)).all(axis=1)
        rho = np.hypot(xs[:, 0], xs[:, 1])
        _, inn = polygon_distance(np.column_stack([rho, xs[:, 2]]), prof)  # centre in the wall?
        clear = mesh_distance(xs, V, F, 2.0 * float(rs.max())) >= rs - 1e-6  # the ball off the mesh
        return ok & ~inn & clear

    return Scene(
        name="cup",
        model=model,
        state=state,
        granular=GranularParams(restitution=0.3, friction=0.3, sph_substeps=2),
        fps=30.0,
        steps_per_frame=4,
        preview_meshes=("cup",),
        meshes={"cup": mesh, "box": box_mesh(*box)},
        inside=inside,
        camera=((0.13, -0.18, 0.17), (0.0, 0.0, 0.045)),
    )


main = scene_main(__name__, DESCRIPTION, add_arguments, build, default_frames=45)
