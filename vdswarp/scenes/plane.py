"""Granules falling onto a plane (thesis Figure 6.8): a random block of balls dropped on the ground."""

from __future__ import annotations

from ..granular import GranularParams, granular_sph_params
from ..sph import SPHModel
from ._common import Scene, place_block, positive_float, positive_int, ratio_float, scene_main
from ._shapes import ground_mesh

DESCRIPTION = __doc__.split("\n")[0]


def add_arguments(p):
    p.add_argument("--balls", type=positive_int, default=300, help="number of balls (default 300)")
    p.add_argument("--r-max", type=positive_float, default=0.004, help="largest radius [m] (default 0.004)")
    p.add_argument("--ratio", type=ratio_float, default=2.0, help="r_max / r_min (default 2)")


def build(args) -> Scene:
    if args.balls < 1 or not args.r_max > 0 or not args.ratio >= 1:
        raise ValueError("need --balls >= 1, --r-max > 0, --ratio >= 1")
    r_max, r_min = args.r_max, args.r_max / args.ratio
    side = max((args.balls * (r_min + r_max) ** 3 / 0.3) ** (1 / 3), 2.5 * r_max)
    x, r, top = place_block(
        (-side / 2, -side / 2, 0.03),
        (side / 2, side / 2, 0.03 + side),
        args.balls,
        radius=(r_min, r_max),
        seed=args.seed,
    )
    domain = ((-0.3, -0.3, 0.0), (0.3, 0.3, top + 0.07))
    model = SPHModel(
        granular_sph_params(0.5 * (r_min + r_max)), ground=0.0, domain=domain, device=args.device
    )

    def inside(xs, rs):
        return xs[:, 2] >= rs - 1e-6

    return Scene(
        "plane",
        model,
        model.state(x, radii=r),
        GranularParams(),
        fps=30.0,
        steps_per_frame=4,
        preview_meshes=(),
        meshes={"ground": ground_mesh(domain[0], domain[1], 0.0)},
        inside=inside,
        camera=((0.12, -0.16, 0.12), (0.0, 0.0, 0.01)),
    )


main = scene_main(__name__, DESCRIPTION, add_arguments, build, default_frames=30)
