"""Balls poured onto the Stanford bunny (``../shared/meshes/bunny.obj``) as a solid obstacle in a box.

The bunny (y-up file turned z-up, scaled to about 15 cm, standing on the floor) is a closed mesh
used with ``mesh_side="outside"``: balls stay out of it and collect around it in the box. The mesh
is read from the repository's shared folder, resolved from the package location
(``<repo>/../shared/meshes/bunny.obj``) or ``--mesh PATH``; it is never copied into the package.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..granular import GranularParams, granular_sph_params
from ..sph import SPHModel, load_mesh
from ._common import Scene, place_block, positive_float, positive_int, ratio_float, scene_main
from ._shapes import box_mesh, mesh_distance, winding_number

DESCRIPTION = __doc__.split("\n")[0]
REPO = Path(__file__).resolve().parents[2]
DEFAULT_MESH = REPO / ".." / "shared" / "meshes" / "bunny.obj"


def add_arguments(p):
    p.add_argument("--balls", type=positive_int, default=400, help="number of balls (default 400)")
    p.add_argument("--r-max", type=positive_float, default=0.004, help="largest radius [m] (default 0.004)")
    p.add_argument("--ratio", type=ratio_float, default=2.0, help="r_max / r_min (default 2)")
    p.add_argument("--mesh", default=None, help="bunny mesh (default ../shared/meshes/bunny.obj)")


def build(args) -> Scene:
    if args.balls < 1 or not args.r_max > 0 or not args.ratio >= 1:
        raise ValueError("need --balls >= 1, --r-max > 0, --ratio >= 1")
    path = Path(args.mesh) if args.mesh else DEFAULT_MESH
    if not path.is_file():
        raise ValueError(f"bunny mesh not found: {path} (pass --mesh PATH)")
    m = load_mesh(path, up_axis="y", scale=0.1)
    m.apply_translation((0.0, 0.0, -float(m.bounds[0][2])))
    r_max, r_min = args.r_max, args.r_max / args.ratio
    top = float(m.bounds[1][2])
    side = 0.08
    # the pour block above the bunny: tall enough for the largest ball (a block thinner than
    # 2 r_max dropped every large ball: --ratio 10 --balls 80 gave 37 balls of ratio 5), and
    # taller when the random placement cannot fit every ball
    height = max(4.0 * r_max, args.balls * (r_min + r_max) ** 3 / (side * side * 0.25))
    x, r, block_top = place_block(
        (-side / 2, -side / 2, top + 0.01),
        (side / 2, side / 2, top + 0.01 + height),
        args.balls,
        radius=(r_min, r_max),
        seed=args.seed,
    )
    height = block_top - (top + 0.01)
    box = ((-0.13, -0.13, 0.0), (0.13, 0.13, top + 0.04 + height))
    model = SPHModel(
        granular_sph_params(0.5 * (r_min + r_max)), box=box, mesh=m, mesh_side="outside", device=args.device
    )
    lo, hi = np.array(box[0]), np.array(box[1])
    V, F = np.asarray(m.vertices), np.asarray(m.faces)

    def inside(xs, rs):
        ok = ((xs >= lo + rs[:, None] - 1e-6) & (xs <= hi - rs[:, None] + 1e-6)).all(axis=1)
        # the centre outside the bunny and the whole ball too (distance to the surface >= r)
        clear = mesh_distance(xs, V, F, 2.0 * float(rs.max())) >= rs - 1e-6
        return ok & clear & (winding_number(xs, V, F) < 0.5)

    return Scene(
        "bunny",
        model,
        model.state(x, radii=r),
        GranularParams(),
        fps=30.0,
        steps_per_frame=4,
        preview_meshes=("bunny",),
        meshes={"bunny": m, "box": box_mesh(*box)},
        inside=inside,
        camera=((0.25, -0.33, 0.3), (0.0, 0.0, 0.07)),
    )


main = scene_main(__name__, DESCRIPTION, add_arguments, build, default_frames=40)
