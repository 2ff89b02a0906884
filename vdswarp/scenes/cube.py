"""Balls in a cube (thesis Figure 6.9), radius ratio 1:10 by default: a mixed block dropped into a box."""

from __future__ import annotations

import numpy as np

from ..granular import GranularParams, granular_sph_params
from ..sph import SPHModel
from ._common import Scene, place_block, positive_float, positive_int, ratio_float, scene_main
from ._shapes import box_mesh

DESCRIPTION = __doc__.split("\n")[0]


def add_arguments(p):
    p.add_argument("--balls", type=positive_int, default=250, help="number of balls (default 250)")
    p.add_argument("--r-max", type=positive_float, default=0.005, help="largest radius [m] (default 0.005)")
    p.add_argument("--ratio", type=ratio_float, default=10.0, help="r_max / r_min (default 10)")
    p.add_argument("--size", type=positive_float, default=0.06, help="cube edge [m] (default 0.06)")


def build(args) -> Scene:
    if args.balls < 1 or not args.r_max > 0 or not args.ratio >= 1 or not args.size > 4 * args.r_max:
        raise ValueError("need --balls >= 1, --r-max > 0, --ratio >= 1, --size > 4 r_max")
    r_max, r_min, L = args.r_max, args.r_max / args.ratio, args.size
    # the block starts at 0.4 L and is as tall as the balls need (random placement fills ~25% of
    # the (r_min + r_max)^3 cells); the box is a cube unless the block reaches above it
    z0 = 0.4 * L
    top = z0 + max(0.6 * L, args.balls * (r_min + r_max) ** 3 / (L * L * 0.25))
    x, r, top = place_block((0.0, 0.0, z0), (L, L, top), args.balls, radius=(r_min, r_max), seed=args.seed)
    box = ((0.0, 0.0, 0.0), (L, L, max(L, top)))
    model = SPHModel(granular_sph_params(0.5 * (r_min + r_max)), box=box, device=args.device)
    lo, hi = np.array(box[0]), np.array(box[1])

    def inside(xs, rs):
        return ((xs >= lo + rs[:, None] - 1e-6) & (xs <= hi - rs[:, None] + 1e-6)).all(axis=1)

    return Scene(
        "cube",
        model,
        model.state(x, radii=r),
        GranularParams(),
        fps=30.0,
        steps_per_frame=4,
        meshes={"cube": box_mesh(*box)},
        inside=inside,
        camera=((2.1 * L, -1.6 * L, 2.0 * L), (L / 2, L / 2, L / 3)),
    )


main = scene_main(__name__, DESCRIPTION, add_arguments, build, default_frames=30)
