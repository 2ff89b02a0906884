"""Ball-ball contact kernels of the granular step: a hash-grid certificate of overlaps.

The granular step (``vdswarp/granular.py``) takes its contact candidates from the Voronoi diagram of
the balls and resolves overlaps in vectorised numpy. ``find_overlaps`` is the independent
certificate run at the end of every step: every pair ``i < j`` with ``r_i + r_j - |x_i - x_j| > tol``
found on a ``wp.HashGrid`` (query radius ``r_i + r_max + max(0, -tol)``; a negative ``tol`` lists pairs within reach) is written out, so a pair the diagram
did not list cannot survive unnoticed. ``project_walls`` applies the walls of ``kernels/collide.py``
to positions alone, between the separation passes.
"""

from __future__ import annotations

import warp as wp

from .collide import Boundaries, collide_particle


@wp.func
def pair_overlap(xi: wp.vec3, ri: float, xj: wp.vec3, rj: float) -> float:
    """Overlap depth [m] of two balls, ``r_i + r_j - |x_i - x_j|`` (negative: a gap)."""
    return ri + rj - wp.length(xi - xj)


@wp.kernel
def find_overlaps(
    grid: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    r_max: float,
    tol: float,
    capacity: int,
    count: wp.array(dtype=int),
    pairs: wp.array(dtype=wp.vec2i),
):
    """Write the pairs ``(i, j)``, ``i < j``, overlapping by more than ``tol`` [m].

    ``count[0]`` is incremented for every such pair; only the first ``capacity`` are stored in
    ``pairs`` (the caller retries with a larger buffer when ``count[0] > capacity``).
    """
    tid = wp.tid()
    i = wp.hash_grid_point_id(grid, tid)
    if i == -1:
        i = tid
    xi = x[i]
    ri = radius[i]
    query = wp.hash_grid_query(grid, xi, ri + r_max + wp.max(0.0, -tol))
    j = int(0)  # noqa: UP018 (a dynamic Warp variable)
    while wp.hash_grid_query_next(query, j):
        if j > i:
            if pair_overlap(xi, ri, x[j], radius[j]) > tol:
                k = wp.atomic_add(count, 0, 1)
                if k < capacity:
                    pairs[k] = wp.vec2i(i, j)


@wp.kernel
def project_walls(
    b: Boundaries,
    x_prev: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=float),
    x: wp.array(dtype=wp.vec3),
):
    """Positions [m] (n,) pushed back inside all walls of ``b`` in place (velocities untouched).

    The sweep runs from ``x_prev`` (the step's start positions), as in the SPH substeps.
    """
    i = wp.tid()
    xn, vn = collide_particle(x[i], wp.vec3(0.0), x_prev[i], radius[i], b)
    x[i] = xn
