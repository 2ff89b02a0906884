"""Warp kernels for sphere packing: gaps to packed balls on a hash grid, mesh clearance, thickness.

Positions are float64 (``wp.vec3d``) so that validity holds to 1e-9 relative; the hash grid that
finds neighbours is built on float32 copies and queried with a padded radius. Mesh queries are
float32 (``wp.Mesh``); callers keep a margin of a few float32 ulps of the mesh size.
"""

from __future__ import annotations

import warp as wp

# forward-only kernels: no adjoint code (smaller, faster CPU builds)
wp.set_module_options({"enable_backward": False})


@wp.kernel
def min_gap_to_balls(
    grid: wp.uint64,
    points: wp.array(dtype=wp.vec3d),
    point_radii: wp.array(dtype=wp.float64),
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    search: wp.array(dtype=float),
    cap: wp.array(dtype=wp.float64),
    gap: wp.array(dtype=wp.float64),
):
    """gap[i] = min over balls j within ``search[i]`` of |p_i - c_j| - r_j - point_radii[i].

    Balls farther than ``search[i]`` are not looked at; where none is nearer, gap = cap[i].
    """
    i = wp.tid()
    p = points[i]
    pf = wp.vec3(float(p[0]), float(p[1]), float(p[2]))
    best = cap[i]
    q = wp.hash_grid_query(grid, pf, search[i])
    j = int(0)
    while wp.hash_grid_query_next(q, j):
        d = wp.length(p - centers[j]) - radii[j] - point_radii[i]
        if d < best:
            best = d
    gap[i] = best


@wp.kernel
def mesh_clearance(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3d),
    max_dist: float,
    clearance: wp.array(dtype=wp.float64),
    away: wp.array(dtype=wp.vec3d),
):
    """Signed distance to a closed mesh (positive inside, sign by the generalised winding number;
    the mesh needs ``support_winding_number=True``) and the unit direction away from
    the closest surface point (into the free side); points farther than ``max_dist`` get -max_dist."""
    i = wp.tid()
    p = points[i]
    pf = wp.vec3(float(p[0]), float(p[1]), float(p[2]))
    # winding-number sign: the normal-based sign misclassifies points outside concave parts
    # (two balls of r = 11.7 and 6.7 outside the bunny at diagonal 100)
    q = wp.mesh_query_point_sign_winding_number(mesh, pf, max_dist, 2.0, 0.5)
    if q.result:
        cp = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        delta = wp.vec3d(p[0] - wp.float64(cp[0]), p[1] - wp.float64(cp[1]), p[2] - wp.float64(cp[2]))
        d = wp.length(delta)
        s = wp.float64(-q.sign)
        clearance[i] = s * d
        if d > wp.float64(0.0):
            away[i] = delta * (s / d)
        else:
            away[i] = wp.vec3d(0.0, 0.0, 0.0)
    else:
        clearance[i] = wp.float64(-max_dist)
        away[i] = wp.vec3d(0.0, 0.0, 0.0)


@wp.kernel
def inward_thickness(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    max_dist: float,
    thickness: wp.array(dtype=float),
):
    """Distance from a surface point along the inward normal to the opposite wall (max_dist if none)."""
    i = wp.tid()
    n = -normals[i]
    o = points[i] + n * (1.0e-4 * max_dist)
    q = wp.mesh_query_ray(mesh, o, n, max_dist)
    if q.result:
        thickness[i] = q.t
    else:
        thickness[i] = max_dist


@wp.kernel
def nearest_ball_gap(
    grid: wp.uint64,
    points: wp.array(dtype=wp.vec3d),
    centers: wp.array(dtype=wp.vec3d),
    radii: wp.array(dtype=wp.float64),
    search: wp.array(dtype=float),
    cap: wp.array(dtype=wp.float64),
    gap: wp.array(dtype=wp.float64),
    nearest: wp.array(dtype=int),
):
    """As ``min_gap_to_balls`` (no point radii), plus the index of the nearest ball (-1: none
    nearer than the cap)."""
    i = wp.tid()
    p = points[i]
    pf = wp.vec3(float(p[0]), float(p[1]), float(p[2]))
    best = cap[i]
    bj = int(-1)
    q = wp.hash_grid_query(grid, pf, search[i])
    j = int(0)
    while wp.hash_grid_query_next(q, j):
        d = wp.length(p - centers[j]) - radii[j]
        if d < best:
            best = d
            bj = j
    gap[i] = best
    nearest[i] = bj


@wp.kernel
def mesh_closest(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3d),
    max_dist: float,
    closest: wp.array(dtype=wp.vec3d),
    face: wp.array(dtype=int),
):
    """Closest surface point (unsigned query, no winding number) and its face (-1: none within
    ``max_dist``)."""
    i = wp.tid()
    p = points[i]
    pf = wp.vec3(float(p[0]), float(p[1]), float(p[2]))
    q = wp.mesh_query_point_no_sign(mesh, pf, max_dist)
    if q.result:
        cp = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        closest[i] = wp.vec3d(wp.float64(cp[0]), wp.float64(cp[1]), wp.float64(cp[2]))
        face[i] = q.face
    else:
        closest[i] = p
        face[i] = -1
