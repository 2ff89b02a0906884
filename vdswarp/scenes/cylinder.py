"""Balls in a cylinder (thesis Figure 7.19): 156 balls by default, ``--balls N`` scales to 10,000+.

The cylinder (open top, floor at z = 0) grows with the ball count, ``R = 3 cm (N / 156)^(1/3)``;
balls start at random, without overlap, in the inscribed square prism and settle.
"""

from __future__ import annotations

import numpy as np

from ..granular import GranularParams, granular_sph_params
from ..sph import Cylinder, SPHModel
from ._common import Scene, place_block, positive_float, positive_int, ratio_float, scene_main

DESCRIPTION = __doc__.split("\n")[0]


def add_arguments(p):
    p.add_argument("--balls", type=positive_int, default=156, help="number of balls (default 156)")
    p.add_argument("--r-max", type=positive_float, default=0.004, help="largest radius [m] (default 0.004)")
    p.add_argument("--ratio", type=ratio_float, default=2.0, help="r_max / r_min (default 2)")


def build(args) -> Scene:
    if args.balls < 1 or not args.r_max > 0 or not args.ratio >= 1:
        raise ValueError("need --balls >= 1, --r-max > 0, --ratio >= 1")
    r_max, r_min = args.r_max, args.r_max / args.ratio
    R = 0.03 * (args.balls / 156.0) ** (1.0 / 3.0) * (r_max / 0.004)
    R = max(R, 1.1 * r_max * np.sqrt(2.0) / 0.95)  # the start block at least 2.2 r_max wide (--balls 1)
    half = 0.95 * R / np.sqrt(2.0)
    height = args.balls * (r_min + r_max) ** 3 / (4 * half * half * 0.25)
    x, r, height = place_block(
        (-half, -half, 0.0), (half, half, height), args.balls, radius=(r_min, r_max), seed=args.seed
    )
    H = height + 0.02
    cyl = Cylinder(center=(0.0, 0.0), radius=R, z_min=0.0, z_max=H)
    model = SPHModel(granular_sph_params(0.5 * (r_min + r_max)), cylinder=cyl, device=args.device)

    def inside(xs, rs):
        rho = np.hypot(xs[:, 0], xs[:, 1])
        return (rho <= R - rs + 1e-6) & (xs[:, 2] >= rs - 1e-6)

    import trimesh

    wall = trimesh.creation.annulus(r_min=R, r_max=R * 1.04, height=H)
    wall.apply_translation((0, 0, H / 2))
    return Scene(
        "cylinder",
        model,
        model.state(x, radii=r),
        GranularParams(),
        fps=30.0,
        steps_per_frame=4,
        meshes={"cylinder": wall},
        inside=inside,
        camera=((2.8 * R, -3.6 * R, 1.2 * H + 2 * R), (0.0, 0.0, 0.35 * H)),
    )


main = scene_main(__name__, DESCRIPTION, add_arguments, build, default_frames=30)
