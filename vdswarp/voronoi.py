"""The Voronoi diagram of balls (additively weighted Voronoi diagram of 3D spheres).

Distance from a point p to ball i is ``|p - c_i| - r_i``. A *vertex* is the centre of an empty
sphere tangent to four balls (its signed radius is negative where balls overlap), an *edge* is an
empty arc of the trisector conic of three balls, a *face* is a pair of neighbouring balls.

Algorithm (exact up to float64 round-off, local, compiled in Warp kernels; see
``vdswarp/kernels/apollonius.py`` for the geometry):

1. A grid of the centres (of their dense part: stray balls far away go to the boundary cells,
   :func:`_dense_box`), uniform, or where the centres leave gaps of more than four cells along an
   axis (clusters far apart), with cells as fine as inside the clusters and one cell per gap
   (:func:`_gap_grid`). Hidden balls (inside another ball; of identical balls the later
   one) are marked and take no part: their cells are empty.
2. Seeds, one per visible ball i, all in parallel: the ball j of smallest gap gives an empty sphere
   tangent to i and j (on the segment between them); sliding it over the face (i, j) in a plane
   through both centres meets a third ball c first (an empty sphere on edge (i, j, c)); sliding
   that along the trisector meets a fourth ball: a vertex. Where the trisector is a closed ellipse
   that meets no fourth ball, it is a closed vertex-less edge; where it is open and meets none in
   either direction, an infinite vertex-less edge.
3. Frontier-parallel edge tracing: every vertex has four edges (leave out one of its balls); each
   untraced one is slid from the vertex, away from the left-out ball, to the first ball it touches
   (the next vertex) or to infinity. Found vertices are canonicalised (sorted quadruple, root of one
   canonical system), deduplicated, and their untraced edges form the next frontier, until none is
   left. The edge from w back to v is marked traced when v -> w is traced. Where, when a
   half-edge (v, triple T) is traced, exactly one other known vertex w holds T (a table of the
   vertices' triples, ``kernels/hashtable.py``; about half the half-edges of a build), w is its
   expected end: the arc v -> w is certified at once as an update certifies an old edge (below:
   no ball but the two end balls may enter between two empty ends), and only a ball met first
   makes the trace an ordinary one (:func:`_known_ends`; on the CPU: a 3dlb build solves half as
   many balls). The result is the same either way (in exactly degenerate input, up to which
   arcs of a degenerate sphere's circle of collinear triples the tracing reports).
4. Every search is certified: candidates come from a grid query around c_a whose radius covers
   every ball that can enter any sphere of the traced arc (|c_e - c_a| < r_a + r_e + 2 t_max); the
   radius grows until it does; an open edge's tail to infinity is certified by a wedge test, so no
   step scans all balls. The query reads rows of cells (a row's balls are contiguous) cut to the
   arc's bounding ball; segments with big spheres or a tail cull blocks of 4^3 cells, sub-blocks
   of 2^3 and cells by their balls' boxes first. Each root is polished by Newton steps on the
   2 x 2 system of the trisector conic and the fourth ball's plane (a fourth centre nearly in the
   plane of three makes the closed-form root lose half its digits); a root whose tangency residual
   still exceeds 1e-7 of the triple's scale (a near-singular system) is discarded rather than
   traced. Where eight or more balls touch one axis plane on a side of the set (a bed on a
   floor, :func:`_flat_faces`), an edge whose big sphere climbs past that plane with nothing met
   takes the tail test at once (a cost hint: a landing bed's traces -14 % instructions).
5. The walk at infinity: edges that reach the far radius T (below) cross the far sphere, and the
   crossings (spheres of radius T tangent to three balls) joined by arcs (tangent to two) form a
   graph on the boundary of the union of the balls inflated by T. It is walked from the
   crossings of the traced edges (``walk_far_arcs``: per arc the first ball met by the sphere rolling
   on two balls, over grid blocks culled by a rate bound on the blocks' and cells' ball boxes --
   boxes of centres +- radii, so a bed of balls resting on a plane is not scanned whole per arc),
   and every crossing not yet reached by a
   traced edge is traced inwards. This finds the vertices that no finite edge joins to the rest --
   the huge spheres above and below nearly flat sets of balls, which step 3 cannot reach -- and the
   vertex-less edges infinite at both ends. In generic sets every crossing is known already and
   the walk costs ~2% of the build.
6. The loop pass (:func:`_loop_pass`): a seed finds one edge per ball, so a ball on two closed
   vertex-less edges (a small ball in the groove of two large overlapping ones) could keep only
   one. Every ball of a known closed edge and every visible ball with no vertex has each triple
   of it and two of its neighbours (a ball with no edge at all: also its nearest balls by gap),
   with no vertex and no known edge, tried: on an ellipse, traced from an empty sphere of it;
   new loops flag their balls in turn, and a trace that meets a ball hands its vertex to the
   frontier. On an open trisector (of a ball with no edge) an empty far crossing starts the walk
   at infinity again: the far graph need not be connected -- small balls on a big one whose
   cells meet only far out form a part of it of their own, with no vertex near -- and before
   this ~1 in 160 such sets lost a face. Where no ball is flagged (the protein sets) the pass
   costs one pass over the vertex table; random 10k (62 closed edges): ~9 ms, 1% of the build.

Degenerate input (five or more balls tangent to one empty sphere, as on cubic or FCC lattices):
tracing never fails -- zero-length arcs join the quadruples of one empty sphere -- and the diagram
reports each distinct empty sphere once, with all its generators (``vertex_generators``) and its
four smallest generator indices in ``vertex_balls``; ``vertex_degree`` > 4 marks such a vertex.
Spheres closer than about ``1e-9 * |t|`` in centre and radius are the same sphere. Input close to
a degeneracy but not on it (a lattice moved by 1e-6..1e-9) puts several balls' tangency roots
within the trace's start window (1e-8 relative); those that enter are taken in the order of their
own parameters, so the first of them is the next vertex: equal balls on cubic lattices so moved
give exactly the Delaunay tetrahedra of qhull (``benchmarks/lattice_vs_qhull.py``). A sphere
tangent to nine or more balls (to 1e-8 x (r_max + |t|): a ball removed from a dense packing
leaves such a hole, tangent to its 10-110 contacts) is left along the facets of the convex hull of
its tangency directions only, and its quadruples are one vertex with all those generators
(:class:`_HullVertices`; zero-length arcs between its C(k, 4) quadruples ran away). Left: near
rank-2 systems (four nearly cocircular balls of nearly equal radii in a plane: a near one-parameter
family of tangent spheres).

Far radius: an empty sphere larger than 10^4 times the extent of the ball set (``r_all``, the
diagonal of the centres' box plus twice the largest radius) is numerically a half-space in float64 (its tangency
residual is ~1e-10 of the extent); it is treated as at infinity, so an edge that reaches it is
reported as unbounded (on an open trisector branch and on a near-parabolic ellipse alike).
Voronota's GFP reference (largest sphere 6461 for an extent of ~90) lies
well inside this limit; balls resting on a plane (granular scenes) produce spheres of 1e5-1e7 x
the extent under the plane, where tracing in float64 would be noise, and this rule drops them.


Update (``Diagram.update``, moved balls): the old vertices are re-solved where their generators
moved them and kept if still empty and within the far radius (the spheres under a bed resting on
a plane swing past it with tiny motions); every old edge between two kept vertices is verified towards
its expected end (``trace_from`` with ``verify_end``: the two end balls cannot enter between two
empty ends, so only the other balls are searched; first by the hull of the arc as one convex piece
in the (t, mu) plane -- no ball's linear form negative at a corner confirms it without a solve,
``hull_clear`` -- else in one certified segment);
what fails, and every half-edge of a vertex met anew, is traced as in a build, and so are the
seeds of all balls that do not land on a confirmed edge. The result is that
of ``build``; the cost is ~0.75 x a build when every ball moves by up to 0.05 x its radius. Where
the old or the new diagram has a degenerate vertex, ``update`` is a ``build`` (which quadruples of
a degenerate sphere the tracing reaches, and so its edges, can depend on the order of the work);
so it is where the motion would leave few old vertices (their generators moved apart,
``_mostly_changed``: a landing granular bed), where a build is cheaper.

Neighbours are the pairs of balls that share a face: the pairs in a vertex's generator set, in an
edge's triple, in a closed edge, and each seed pair; a ball with no vertex also gets the nearest
ball on the other side of it from its seed neighbour when the sphere on their segment is empty (a
face with no edge, as between balls in a row: ``_edgeless_faces``). In degenerate input pairs that meet only in an
edge or a vertex of zero area (the diagonal pairs of a cubic lattice) are neighbours too.
"""

from __future__ import annotations

import operator
import os
import time
from dataclasses import dataclass, field, replace
from types import SimpleNamespace

import numpy as np
import warp as wp

from . import _warp
from .io import validate_balls

_warp.init()
from .kernels import apollonius as K  # noqa: E402
from .kernels import hashtable as H  # noqa: E402

__all__ = ["Diagram", "build", "insert"]


# ----------------------------------------------------------------------------------------------
# grid


@dataclass
class _Grid:
    struct: object
    arrays: tuple
    h: float
    r_all: float
    spacing: float  # mean distance between centres (cube root of volume per ball)


def _dense_box(centers: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The box the grid covers: the centres' bounding box [lo, hi], except along an axis where all
    but the k = max(4, n // 256) most extreme centres on either side span less than a quarter of
    it (a few stray balls far away); there it spans those. The grid's cells then stay about one
    ball spacing wide, and the stray balls go to its boundary cells, whose boxes the kernels
    extend to the balls they hold (``grid_box_lo`` / ``grid_box_hi``)."""
    lo, hi = lo.copy(), hi.copy()
    n = len(centers)
    if n < 16:
        return lo, hi
    k = max(4, n // 256)
    for ax in range(3):
        x = np.partition(centers[:, ax], [k, n - 1 - k])
        lo_t, hi_t = x[k], x[n - 1 - k]
        if 4.0 * (hi_t - lo_t) < hi[ax] - lo[ax]:
            lo[ax], hi[ax] = lo_t, hi_t
    return lo, hi


#: a stretch of more than this many cells with no centre along an axis is one empty cell
_GAP_CELLS = 4.0
#: tests set this to put every grid through the kernels' path for cell bounds (non-uniform cells)
_FORCE_BOUNDS = False


def _axis_stretches(xs: np.ndarray, ext: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) of the occupied stretches of the sorted coordinates ``xs`` (relative to the
    grid's lower corner, in [0, ext]): split where consecutive centres are more than
    ``_GAP_CELLS`` cells apart; the first stretch starts at 0, the last ends at ext."""
    cut = np.nonzero(np.diff(xs) > _GAP_CELLS * h)[0]
    return np.concatenate([[0.0], xs[cut + 1]]), np.concatenate([xs[cut], [ext]])


def _axis_bounds(starts: np.ndarray, ends: np.ndarray, h: float) -> np.ndarray:
    """Cell bounds along one axis: cells h wide over each stretch, one cell over each gap
    between stretches (from the end of a stretch's cells to the start of the next stretch, which
    is more than ``_GAP_CELLS - 1`` cells further), and the last upper bound."""
    m = np.floor((ends - starts) / h).astype(np.int64) + 1
    cnt = m.copy()
    cnt[:-1] += 1  # the gap cell after every stretch but the last
    first = np.repeat(np.cumsum(cnt) - cnt, cnt)
    b = np.repeat(starts, cnt) + h * (np.arange(int(cnt.sum())) - first)
    return np.append(b, starts[-1] + m[-1] * h)


def _bounded_coords(bounds: list, rel: np.ndarray) -> np.ndarray:
    """Cell coordinates (n, 3) of the points ``rel`` (relative to the grid's lower corner) on a
    grid of cell ``bounds`` per axis, by the kernels' rule (``cell_coord``): the last cell whose
    lower bound is <= x, clamped to the grid."""
    return np.column_stack([np.clip(np.searchsorted(b[:-1], rel[:, a], side="right") - 1, 0, len(b) - 2)
                            for a, b in enumerate(bounds)])


def _gap_grid(rel: np.ndarray, ext: np.ndarray, n: int, h: float):
    """Cell bounds for centres (``rel``, relative to the grid's lower corner) that leave gaps of
    more than ``_GAP_CELLS`` cells of the uniform grid's width ``h`` along an axis
    (:class:`vdswarp.kernels.apollonius.BallGrid`, ``uniform`` 0). The cell width starts as that
    of a uniform grid over the occupied stretches of the three axes, then is refined until the
    occupied cells hold about 8 balls on average, as a uniform grid's cells do in a uniform set
    (the stretches' product counts every pairing of stretches: two clusters on a diagonal fill 2
    of its 8 boxes), and is at least 1/256 of the longest stretch; it grows until the grid has at
    most 8 n + 64 cells and 1024 a side. Returns (h, [x, y, z bounds], occupied volume, cell
    coordinates (n, 3)), or None where there is no gap or the grid would not be finer than ``h``
    (``_FORCE_BOUNDS``: never None)."""
    h0 = h
    xs = [np.sort(np.clip(rel[:, a], 0.0, ext[a])) for a in range(3)]

    def stretches(h):
        return [_axis_stretches(xs[a], float(ext[a]), h) for a in range(3)]

    def cells(st, h):
        bounds = [_axis_bounds(s, e, h) for s, e in st]
        return bounds, np.array([len(x) - 1 for x in bounds], dtype=np.int64)

    def occupied(st, h):  # per axis: the length of the stretches' cells; and the floor of h
        occ = np.array([float(np.sum(np.floor((e - s) / h) + 1.0)) * h for s, e in st])
        return occ, float(occ.max()) / 256.0

    def coords(bounds, dims):  # cell coordinates and the number of occupied cells
        ijk = _bounded_coords(bounds, rel)
        return ijk, len(np.unique((ijk[:, 2] * dims[1] + ijk[:, 1]) * dims[0] + ijk[:, 0]))

    st = stretches(h)
    if not _FORCE_BOUNDS and all(len(s) == 1 for s, _ in st):
        return None
    for _ in range(8):
        occ, h_min = occupied(st, h)
        h_new = max((float(np.prod(occ)) * 8.0 / max(n, 1)) ** (1.0 / 3.0), h_min, 1e-300)
        if h_new >= 0.9 * h:
            break
        h = h_new
        st = stretches(h)
    for it in range(4):
        bounds, dims = cells(st, h)
        ijk, n_occ = coords(bounds, dims)
        h_min = occupied(st, h)[1]
        if n / n_occ <= 12.0 or it == 3 or h <= h_min:
            break
        h = max(h * (8.0 / (n / n_occ)) ** (1.0 / 3.0), h_min)
        st = stretches(h)
    grown = False
    while dims.max() > 1024 or int(np.prod(dims)) > 8 * n + 64:
        h *= 1.25
        st = stretches(h)
        bounds, dims = cells(st, h)
        grown = True
    if h >= h0 and not _FORCE_BOUNDS:
        return None
    if grown:
        ijk, n_occ = coords(bounds, dims)
    return h, bounds, n_occ * h**3, ijk


#: balls that must touch one plane (to 1e-6 x the largest radius, plus float32 round-off of the
#: coordinates: scenes step in float32) for a face of the set to be flat
_FLAT_MIN = 8


def _flat_faces(centers: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Planes normal to x, y, z that at least ``_FLAT_MIN`` balls touch from above (``lo``) or
    below (``hi``) on the low or high side of the set -- a bed on a floor, balls against a wall
    -- else -inf / +inf: :class:`~vdswarp.kernels.apollonius.BallGrid`'s cost hint."""
    lo = np.full(3, -np.inf)
    hi = np.full(3, np.inf)
    if len(radii) < _FLAT_MIN:
        return lo, hi
    eps32 = 8.0 * float(np.finfo(np.float32).eps)
    for a in range(3):
        tol = 1.0e-6 * float(radii.max()) + eps32 * float(np.abs(centers[:, a]).max())
        low = centers[:, a] - radii
        m = float(low.min())
        if np.count_nonzero(low <= m + tol) >= _FLAT_MIN:
            lo[a] = m
        high = centers[:, a] + radii
        m = float(high.max())
        if np.count_nonzero(high >= m - tol) >= _FLAT_MIN:
            hi[a] = m
    return lo, hi


def _make_grid(centers: np.ndarray, radii: np.ndarray, device: str) -> _Grid:
    n = len(centers)
    lo_all, hi_all = centers.min(axis=0), centers.max(axis=0)
    lo, hi = _dense_box(centers, lo_all, hi_all)
    ext = np.maximum(hi - lo, 1e-9 * (1.0 + np.abs(hi).max()))
    vol = float(np.prod(ext))
    h = (vol * 8.0 / max(n, 1)) ** (1.0 / 3.0)
    h = max(h, float(ext.max()) / 256.0, 1e-300)
    dims = np.minimum(np.floor(ext / h).astype(np.int64) + 1, 1024)
    while int(np.prod(dims)) > 8 * n + 64:
        h *= 1.25
        dims = np.minimum(np.floor(ext / h).astype(np.int64) + 1, 1024)
    rel = centers - lo
    # centres that leave wide gaps along an axis (clusters far apart): cells as fine as inside
    # the clusters, one cell per gap (a uniform grid over two clusters 1e4 apart held ~1000 balls
    # a cell: 11 s against 1 s for 10k balls)
    fine = _gap_grid(rel, ext, n, h)
    g = K.BallGrid()
    if fine is None:
        ijk = np.clip(np.floor(rel / h).astype(np.int64), 0, dims - 1)
        bounds = np.concatenate([h * np.arange(d + 1) for d in dims])
        g.uniform = 1
    else:
        # cell coordinates by the kernels' rule (cell_coord): the last cell whose lower bound is <= x
        h, bx, vol, ijk = fine
        dims = np.array([len(b) - 1 for b in bx], dtype=np.int64)
        bounds = np.concatenate(bx)
        g.uniform = 0
    cell = (ijk[:, 2] * dims[1] + ijk[:, 1]) * dims[0] + ijk[:, 0]
    order = np.argsort(cell, kind="stable")
    counts = np.bincount(cell, minlength=int(np.prod(dims)))
    start = np.zeros(len(counts) + 1, dtype=np.int32)
    np.cumsum(counts, out=start[1:])
    g.lower = wp.vec3d(*lo)
    g.h = float(h)
    g.nx, g.ny, g.nz = (int(d) for d in dims)
    a_bounds = wp.array(bounds, dtype=wp.float64, device=device)
    g.bounds = a_bounds
    a_start = wp.array(start, dtype=int, device=device)
    a_balls = wp.array(order.astype(np.int32), dtype=int, device=device)
    g.cell_start = a_start
    g.cell_balls = a_balls
    a_spheres = wp.array(np.column_stack([centers[order], radii[order]]), dtype=wp.vec4d, device=device)
    g.cell_spheres = a_spheres
    boxes = _ball_boxes(centers, radii, cell, order, counts, dims)
    g.cell_lo, g.cell_hi, g.block_lo, g.block_hi, g.sub_lo, g.sub_hi = (
        wp.array(x, dtype=wp.vec3d, device=device) for x in boxes)
    g.flat_lo, g.flat_hi = (wp.vec3d(*x) for x in _flat_faces(centers, radii))
    # the extent of all balls, stray ones too (the far radius; ``ext`` where the grid spans all)
    r_all = float(np.linalg.norm(np.maximum(hi_all - lo_all, ext))) + 2.0 * float(radii.max())
    arrays = (a_start, a_balls, a_spheres, g.cell_lo, g.cell_hi, g.block_lo, g.block_hi, g.sub_lo, g.sub_hi,
              a_bounds)
    # spacing: the mean distance between centres where they are (the occupied volume)
    return _Grid(g, arrays, float(h), r_all, float((vol / max(n, 1)) ** (1.0 / 3.0)))


def _ball_boxes(centers, radii, cell, order, counts, dims):
    """Bounding boxes of the balls (centre +- radius) of every grid cell, of every block of
    4 x 4 x 4 cells and of every sub-block of 2 x 2 x 2 (:class:`BallGrid`): (cell lo, hi, block
    lo, hi, sub-block lo, hi); an empty one has lo = +inf, hi = -inf."""
    nc = int(np.prod(dims))
    lo = np.full((nc, 3), np.inf)
    hi = np.full((nc, 3), -np.inf)
    full = np.nonzero(counts)[0]
    if len(full):
        first = np.concatenate([[0], np.cumsum(counts[full])[:-1]])
        r = radii[order][:, None]
        lo[full] = np.minimum.reduceat(centers[order] - r, first, axis=0)
        hi[full] = np.maximum.reduceat(centers[order] + r, first, axis=0)
    ijk = np.stack(np.unravel_index(np.arange(nc), (dims[2], dims[1], dims[0]))[::-1], axis=1)
    out = [lo, hi]
    for side in (4, 2):
        nb = (np.asarray(dims) + side - 1) // side
        b = ijk // side
        block = (b[:, 2] * nb[1] + b[:, 1]) * nb[0] + b[:, 0]
        blo = np.full((int(np.prod(nb)), 3), np.inf)
        bhi = np.full((int(np.prod(nb)), 3), -np.inf)
        np.minimum.at(blo, block[full], lo[full])
        np.maximum.at(bhi, block[full], hi[full])
        out += [blo, bhi]
    return tuple(out)


# ----------------------------------------------------------------------------------------------
# the diagram


def _index(i, n: int, what: str) -> int:
    """``i`` as an index into ``n`` items (negative counts from the end); IndexError outside."""
    try:
        k = operator.index(i)
    except TypeError:
        raise TypeError(f"{what} index must be an integer, got {i!r}") from None
    if not -n <= k < n:
        plural = {"ball": "balls", "vertex": "vertices"}[what]
        raise IndexError(f"{what} index {k} is out of range for {n} {what if n == 1 else plural}")
    return k + n if k < 0 else k


@dataclass
class Diagram:
    """The Voronoi diagram of balls. Indices refer to the caller's input order.

    Attributes:
        centers: ball centres [length], shape (n, 3), float64.
        radii: ball radii [length], shape (n,).
        hidden_by: for a hidden ball (empty cell) the index of a ball containing it, else -1; (n,).
        vertex_balls: generator quadruples, ascending per row, shape (V, 4), int64. A quadruple
            with two empty tangent spheres appears twice.
        vertex_centers: empty-sphere centres [length], shape (V, 3).
        vertex_radii: signed empty-sphere radii [length], shape (V,) (negative: balls overlap).
        vertex_degree: number of balls tangent to the empty sphere, shape (V,) (4 unless degenerate).
        vertex_gen_offsets, vertex_gen_indices: CSR list of all generators of each vertex.
        edge_balls: generator triples of the edges, ascending per row, shape (E, 3).
        edge_vertices: end vertices of each edge, shape (E, 2); -1 marks an unbounded end. An edge
            whose both ends are -1 is an infinite edge with no vertex; a closed loop through one
            vertex has both ends equal; with two vertices the lower index comes first.
        edge_dirs: +1/-1: the edge runs from ``edge_vertices[:, 0]`` in this direction of the
            trisector parameter of ``edge_balls`` (mu, or the ellipse angle), shape (E,); +1 for
            an infinite edge with no vertex (it runs both ways).
        closed_edges: triples whose whole trisector ellipse is an edge with no vertex, (C, 3).
        neighbor_offsets, neighbor_indices: CSR neighbour lists (``neighbors(i)``), sorted.
        seconds: wall time of the build [s].
        threads: CPU threads the kernels used (kept for ``update`` and ``insert``).
    """

    centers: np.ndarray
    radii: np.ndarray
    hidden_by: np.ndarray
    vertex_balls: np.ndarray
    vertex_centers: np.ndarray
    vertex_radii: np.ndarray
    vertex_degree: np.ndarray
    vertex_gen_offsets: np.ndarray
    vertex_gen_indices: np.ndarray
    edge_balls: np.ndarray
    edge_vertices: np.ndarray
    edge_dirs: np.ndarray
    closed_edges: np.ndarray
    neighbor_offsets: np.ndarray
    neighbor_indices: np.ndarray
    seconds: float = 0.0
    device: str = "cpu"
    stats: dict = field(default_factory=dict)
    threads: int = 1

    # -- queries ------------------------------------------------------------------------------
    @property
    def num_balls(self) -> int:
        return len(self.radii)

    @property
    def hidden(self) -> np.ndarray:
        """Boolean mask of hidden balls (empty cells), shape (n,)."""
        return self.hidden_by >= 0

    @property
    def faces(self) -> np.ndarray:
        """Neighbour pairs (i < j), shape (F, 2), sorted."""
        n = self.num_balls
        i = np.repeat(np.arange(n), np.diff(self.neighbor_offsets))
        j = self.neighbor_indices
        m = i < j
        return np.column_stack([i[m], j[m]])

    def neighbors(self, i: int) -> np.ndarray:
        """Indices of the neighbours of ball ``i`` (negative: from the end), ascending (O(degree))."""
        i = _index(i, self.num_balls, "ball")
        return self.neighbor_indices[self.neighbor_offsets[i] : self.neighbor_offsets[i + 1]]

    def vertex_generators(self, v: int) -> np.ndarray:
        """All balls tangent to the empty sphere of vertex ``v`` (negative: from the end)."""
        v = _index(v, len(self.vertex_radii), "vertex")
        return self.vertex_gen_indices[self.vertex_gen_offsets[v] : self.vertex_gen_offsets[v + 1]]

    @property
    def vertexless_balls(self) -> np.ndarray:
        """Visible balls whose cell has no vertex (Voronota drops these), ascending."""
        has = np.zeros(self.num_balls, dtype=bool)
        has[self.vertex_gen_indices] = True
        return np.nonzero(~has & (self.hidden_by < 0))[0]

    def summary(self) -> str:
        return (
            f"balls {self.num_balls}, vertices {len(self.vertex_radii)}, edges {len(self.edge_balls)}"
            f" (+{len(self.closed_edges)} closed), faces {len(self.faces)}, hidden {int(self.hidden.sum())},"
            f" {self.seconds:.3f} s"
        )

    # -- edge geometry ------------------------------------------------------------------------
    def edge_points_at_radius(self, radius: float, edges=None) -> tuple[np.ndarray, np.ndarray]:
        """Points of edges where the empty sphere has signed radius ``radius``.

        Args:
            radius: wanted empty-sphere radius [length].
            edges: edge indices to look at (default: all edges): ``0 .. E-1`` are the rows of
                ``edge_balls``, ``E .. E+C-1`` the closed edges (row ``k - E`` of ``closed_edges``).

        Returns:
            (edge_index, points): shape (P,) and (P, 3), indices numbered as ``edges``; an edge
            can give 0, 1 or 2 points.
        """
        radius = float(radius)
        if not np.isfinite(radius):
            raise ValueError(f"edge_points_at_radius: radius must be finite, got {radius!r}")
        return _edge_points_at_radius(self, radius, edges)

    def edge_bezier(self, edges=None, *, max_radius: float | None = None, pieces: int = 4):
        """Rational quadratic Bézier arcs of edges.

        Each edge is split into ``pieces`` arcs in its curve parameter; an unbounded end is cut
        where the empty sphere reaches ``max_radius`` (default: the diagonal of the balls' box).

        Returns:
            (edge_index (S,), P0 (S, 3), P1 (S, 3), P2 (S, 3), weight (S,)).
        """
        return _edge_bezier(self, edges, max_radius, pieces)

    def edge_curves(self, *, max_radius: float | None = None, pieces: int = 2):
        """The edges as cubic Bézier curves, for drawing (USD ``BasisCurves``, ``bezier`` basis).

        Drawn: the edges whose end vertices' empty spheres have radius at most ``max_radius``
        [length] (default: twice the largest ball radius), unbounded ends cut where the sphere
        reaches it, and the vertex-less edges within it. Each edge is ``pieces`` cubic segments
        (one curve of ``3 pieces + 1`` control points), each the cubic of a rational quadratic
        arc of :meth:`edge_bezier` with handles ``4 w / (3 (1 + w))`` of the way to its middle
        point: exact ends and end tangents, exact for parabolic arcs, close for the others.

        Returns:
            (edge_index (K,) numbered as in :meth:`edge_points_at_radius`, vertex counts (K,),
            control points (sum of counts, 3) [length]).
        """
        return _edge_curves(self, max_radius, pieces)

    def insert(self, new_centers, new_radii) -> Diagram:
        """Diagram with balls added (new indices follow the old ones); see :func:`insert`."""
        return insert(self, new_centers, new_radii)

    def update(self, new_centers, *, new_radii=None) -> Diagram:
        """Diagram of the moved balls, repaired from this one (for small motions)."""
        return _update(self, new_centers, new_radii)


# ----------------------------------------------------------------------------------------------
# build


def _unique_sorted(key: np.ndarray) -> np.ndarray:
    key = np.sort(key)
    if len(key) == 0:
        return key
    keep = np.empty(len(key), dtype=bool)
    keep[0] = True
    np.not_equal(key[1:], key[:-1], out=keep[1:])
    return key[keep]


def _pairs_to_csr(n: int, pairs: list) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric CSR (offsets (n+1,), sorted neighbour indices) of unordered pairs: a list of
    (a, b) index-array tuples."""
    keys = []
    for a, b in pairs:
        a = np.asarray(a, dtype=np.int64)
        b = np.asarray(b, dtype=np.int64)
        lo = np.minimum(a, b)
        hi = np.maximum(a, b)
        keys.append((lo * n + hi)[lo != hi])
    if not keys or sum(len(k) for k in keys) == 0:
        return np.zeros(n + 1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    key = _unique_sorted(np.concatenate(keys))
    i = key // n
    j = key - i * n
    return _csr_from_keys(n, np.concatenate([key, j * n + i]))


def _csr_from_keys(n: int, key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CSR of distinct directed pairs given as keys i*n + j (any order)."""
    key = np.sort(key)
    i = key // n
    off = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(i, minlength=n), out=off[1:])
    return off, key - i * n


def _key_order(hi: np.ndarray, lo: np.ndarray, lo_range: int) -> np.ndarray:
    """Stable order of the keys (hi, lo) (non-negative, lo < lo_range): one argsort of a packed key
    where hi * lo_range + lo fits in int64, else a two-key lexsort (~2x the cost)."""
    if len(hi) and int(hi.max()) < (2**62) // max(lo_range, 1):
        return np.argsort(hi * lo_range + lo, kind="stable")
    return np.lexsort((lo, hi))


def _vertex_key(q: np.ndarray, root: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(hi, lo) int64 key of canonical vertices: sorted quadruple q (m, 4) and root key (m,);
    lo < 2 n^2 (see :func:`_vertex_key_order`)."""
    return q[:, 0] * n + q[:, 1], (q[:, 2] * n + q[:, 3]) * 2 + root


def _vertex_key_order(hi: np.ndarray, lo: np.ndarray, n: int) -> np.ndarray:
    """Stable order of the vertex keys of :func:`_vertex_key` (n balls)."""
    return _key_order(hi, lo, 2 * max(n, 1) ** 2)


#: from this many balls a triple's key (a n + b) n + c overflows int64: no expected ends
_TRIPLE_KEY_MAX = 2_000_000


def _rows(a: np.ndarray, i) -> np.ndarray:
    """``a[i]`` for integer indices ``i`` along the first axis: ``np.take`` copies whole rows (of a
    (m, 3) float array ~6x faster than fancy indexing, which goes element by element)."""
    return np.take(a, i, axis=0)


def _masked(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``a[mask]`` for a boolean mask along the first axis (``np.compress``: 2-6x faster)."""
    return np.compress(mask, a, axis=0)


def _pow2_at_least(x: int, floor: int) -> int:
    """The smallest power of two >= max(x, floor) (floor a power of two)."""
    cap = floor
    while cap < x:
        cap *= 2
    return cap


def _host(a: np.ndarray):
    """A CPU Warp view of an int64 numpy array (no copy: the kernel's writes land in ``a``)."""
    return wp.array(a, dtype=wp.int64, device="cpu", copy=False)


class _VertexTable:
    """Growing table of canonical vertices, deduplicated by (quadruple, root).

    Rows live in capacity-doubling arrays (the attributes are views of the filled part); their
    keys are found in an open-addressing hash table (``kernels/hashtable.py``, at most half full),
    so a lookup costs O(batch) (the sorted index with ``np.insert`` it replaced moved O(V) per
    round: 56 -> 12 ms in a 3dlb build). New vertices get their ids in the order of their keys.
    """

    _FIELDS = (("quads", (4,), np.int64), ("p", (3,), np.float64), ("t", (), np.float64),
               ("degenerate", (), bool), ("queued", (4,), bool), ("khi", (), np.int64), ("klo", (), np.int64))

    def __init__(self, n: int, triples: bool = True, expect: int = 0):
        """``triples``: keep the triple table too (:meth:`other_ends`; a CPU build's). ``expect``:
        the vertices expected, which the rows and both hash tables are sized for at once (growing
        re-inserts every key: random 100k grew each table four times, ~0.5 s in all). Results do
        not depend on the sizes, only the cost does."""
        self.n = max(n, 1)
        self.size = 0
        rows = max(int(expect), 16)
        self._buf = {name: np.zeros((rows,) + shape, dtype=dt) for name, shape, dt in self._FIELDS}
        self._hash_arrays(_pow2_at_least(2 * expect, 1024))  # load <= 1/2
        self.triples = triples and self.n < _TRIPLE_KEY_MAX
        # ~2 triple keys a vertex, and room for a round's worth of new ones at load <= 1/2 (see
        # _add_triples): 3dlb, random 10k and 100k end at the sizes growth reached, 1M at 2^25
        self._triple_arrays(_pow2_at_least(9 * expect // 2, 1024) if self.triples else 1024)

    def __getattr__(self, name):
        buf = self.__dict__.get("_buf")
        if buf is not None and name in buf:
            return buf[name][: self.size]
        raise AttributeError(name)

    def _grow(self, need: int):
        cap = len(self._buf["t"])
        if need <= cap:
            return
        cap = max(need, 2 * cap)
        for name, shape, dt in self._FIELDS:
            nb = np.zeros((cap,) + shape, dtype=dt)
            nb[: self.size] = self._buf[name][: self.size]
            self._buf[name] = nb

    def _hash_arrays(self, cap: int):
        # per slot: key hi, key lo, value (-1: a free slot, whose other entries are never read), pad
        self._hk = np.full((cap, 4), -1, dtype=np.int64)
        self._hw = _host(self._hk)

    def _probe(self, hi: np.ndarray, lo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`H.lookup_or_insert_keys` on the keys: (values or placeholders, slots)."""
        m = len(hi)
        found = np.empty(m, dtype=np.int64)
        slots = np.empty(m, dtype=np.int64)
        wp.launch(H.lookup_or_insert_keys, 1, inputs=[
            wp.array(hi, dtype=wp.int64, device="cpu"), wp.array(lo, dtype=wp.int64, device="cpu"), m,
            self._hw, len(self._hk) - 1,
            wp.array(found, dtype=wp.int64, device="cpu", copy=False),
            wp.array(slots, dtype=wp.int64, device="cpu", copy=False)], device="cpu")
        return found, slots

    def _reserve(self, need: int):
        """Hash capacity for ``need`` keys at load <= 1/2 (re-inserting the rows when it grows)."""
        cap = len(self._hk)
        if 2 * need <= cap:
            return
        while 2 * need > cap:
            cap *= 4
        self._hash_arrays(cap)
        if self.size:
            _, slots = self._probe(self.khi, self.klo)  # distinct keys: each one inserted
            self._hk[slots, 2] = np.arange(self.size)

    def _key(self, q, root):
        return _vertex_key(q, root, self.n)

    # the triples of the rows (``kernels/hashtable.py``): which other row shares a half-edge's
    # triple, the end that a trace from it is expected to reach (:meth:`other_ends`)
    def _triple_arrays(self, cap: int):
        # per slot: the triple's key (-1: a free slot, whose codes are never read), its codes
        self._tk = np.full((cap, 2), -1, dtype=np.int64)
        self._tw = _host(self._tk)
        self._tkeys = np.zeros(1, dtype=np.int64)  # keys in the table

    def _add_triples(self, first: int, count: int):
        """Insert the four triples of rows first .. first + count - 1, at load <= 1/2 even if all
        four are new (each edge's triple is held by its two ends: about two new keys a row)."""
        if not self.triples:
            return
        need = int(self._tkeys[0]) + 4 * count
        if 2 * need > len(self._tk):
            self._triple_arrays(_pow2_at_least(2 * need, len(self._tk)))
            count, first = first + count, 0  # re-insert every row, in order (the same keys again)
        wp.launch(H.insert_triples, 1, inputs=[self._quads_w(), first, count, self.n, self._tw,
                                               len(self._tk) - 1, _host(self._tkeys)], device="cpu")

    def _quads_w(self):
        return _host(self._buf["quads"])

    def other_ends(self, rows: np.ndarray, slots: np.ndarray, threads: int = 1) -> tuple:
        """For half-edges (row, slot): the one other row whose quadruple holds the triple and the
        slot of its left-out ball there, (-1, -1) when none or several do."""
        m = len(rows)
        out = np.full(m, -1, dtype=np.int64)
        if m and self.triples:
            inputs = [self._quads_w(), _host(np.ascontiguousarray(rows, dtype=np.int64)),
                      _host(np.ascontiguousarray(slots, dtype=np.int64)), self.n, self._tw, len(self._tk) - 1,
                      _host(out), 0]
            _launch_parts(H.find_other_ends, m, inputs, (), "cpu", threads, base=len(inputs) - 1)
        return np.where(out >= 0, out // 4, -1), np.where(out >= 0, out % 4, -1)

    def lookup_or_add(self, q, root, p, t, degenerate):
        """Ids of the given canonical vertices, adding new ones. Returns (ids, is_new_mask)."""
        m = len(q)
        if m == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
        hi, lo = self._key(q, root)
        self._reserve(self.size + m)
        ids, slots = self._probe(np.ascontiguousarray(hi), np.ascontiguousarray(lo))
        # the first row of each new key holds the placeholder -(row + 2)
        rows = np.nonzero(ids == -np.arange(2, m + 2))[0]
        is_new = np.zeros(m, dtype=bool)
        if len(rows):
            rows = rows[_vertex_key_order(hi[rows], lo[rows], self.n)]
            base = self.size
            new_ids = np.arange(base, base + len(rows))
            self._hk[slots[rows], 2] = new_ids
            first_id = np.empty(m, dtype=np.int64)
            first_id[rows] = new_ids
            neg = ids < 0
            ids[neg] = first_id[-ids[neg] - 2]
            self._grow(base + len(rows))
            sl = slice(base, base + len(rows))
            self._buf["quads"][sl] = _rows(q, rows)
            self._buf["p"][sl] = _rows(p, rows)
            self._buf["t"][sl] = t[rows]
            self._buf["degenerate"][sl] = False
            self._buf["queued"][sl] = False
            self._buf["khi"][sl] = hi[rows]
            self._buf["klo"][sl] = lo[rows]
            self.size = base + len(rows)
            is_new[rows] = True
            self._add_triples(base, len(rows))
        dg = self.degenerate
        np.logical_or.at(dg, ids[degenerate], True)
        return ids, is_new


def _launch(kernel, dim, inputs, device):
    wp.launch(kernel, dim=dim, inputs=inputs, device=device)


#: launches smaller than this run on one thread
_SPLIT_MIN = 1024
_pools = {}  # worker count -> ThreadPoolExecutor (exactly that many workers run at once)


def _map_parts(run, m: int, threads: int, split_min: int = _SPLIT_MIN, per_worker: int = 4) -> list:
    """``run(slice)`` over contiguous parts of range(m) on ``threads`` workers; results in order.
    Warp's CPU launches release the GIL, so the parts run in parallel; results are independent of
    the split. Four parts per worker (each at least ``split_min`` items) balance the load: the
    cost of items varies (an unbounded edge under a flat bed costs ~10 ordinary ones)."""
    w = max(1, min(threads, m // split_min))
    if w == 1:
        return [run(slice(0, m))]
    k = max(w, min(per_worker * w, m // split_min))
    if w not in _pools:
        from concurrent.futures import ThreadPoolExecutor

        _pools[w] = ThreadPoolExecutor(max_workers=w)
    bounds = np.linspace(0, m, k + 1).astype(int)
    return list(_pools[w].map(run, [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]))


def _launch_parts(kernel, m: int, inputs: list, sliced: tuple, device, threads: int,
                  split_min: int = _SPLIT_MIN, per_worker: int = 4, base: int | None = None):
    """Launch ``kernel`` over m items split in parts (see :func:`_map_parts`); ``inputs[k]`` for k
    in ``sliced`` are per-item arrays (indexed by the thread id), given to each part as views.
    ``base``: the index in ``inputs`` of the kernel's item offset (item = offset + thread id);
    then each part gets its first item there and the whole arrays, no views (a view of a Warp
    array costs ~6 us in Python, under the GIL: 13 of them per part of a trace launch)."""

    def run(sl):
        if base is not None:
            args = list(inputs)
            args[base] = sl.start
        elif sl.start == 0 and sl.stop == m:
            args = inputs  # one part: no views (under cProfile ~8% of a 400-ball build)
        else:
            args = [a[sl.start:sl.stop] if k in sliced else a for k, a in enumerate(inputs)]
        _launch(kernel, sl.stop - sl.start, args, device)

    if m:
        _map_parts(run, m, threads, split_min, per_worker)


def _resolve_threads(threads, device: str) -> int:
    """CPU worker threads for the kernels: ``threads``, else ``VDSWARP_THREADS``, else the CPUs
    this process may use; 1 on a GPU. A count that is not a whole number >= 1 is an error (also
    on a GPU, where it is not used)."""
    source = "threads"
    if threads is None:
        env = os.environ.get("VDSWARP_THREADS", "")
        if env.strip():
            source = "VDSWARP_THREADS"
            try:
                threads = int(env)
            except ValueError:
                raise ValueError(f"VDSWARP_THREADS must be a whole number >= 1, got {env!r}") from None
    if threads is not None:
        if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or int(threads) < 1:
            raise ValueError(f"{source} must be a whole number >= 1, got {threads!r}")
        threads = int(threads)
    if device != "cpu":
        return 1
    if threads is None:
        threads = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return threads


class _Builder:
    def __init__(self, centers, radii, device, active=None, threads=1, progress=None, rank=None):
        """``rank``: the caller's index of each ball when ``centers`` are permuted (None: the
        identity); it decides which ball hides which, so that the diagram does not depend on it."""
        self.threads = threads
        self.progress = progress  # callable(str) or None (see build)
        self.c = centers
        self.r = radii
        self.n = len(radii)
        self.device = device
        self.grid = _make_grid(centers, radii, device)
        self.wc = wp.array(centers, dtype=wp.vec3d, device=device)
        self.wr = wp.array(radii, dtype=wp.float64, device=device)
        self.rmax = float(radii.max())
        # initial slide search radius beyond the start sphere: about one ball spacing
        self.r_guess = 0.5 * self.grid.spacing
        self.t_far = float(K.FAR_FACTOR) * self.grid.r_all  # the far radius
        self.work = {}
        self.filter_hits = False  # set when a build restarts after a run-away (_Runaway)
        self.failed_closed = []  # (triple, vertex) rows of half-edges lost on (nearly) collinear triples
        if active is None:
            hidden_by = wp.zeros(self.n, dtype=int, device=device)
            rk = np.arange(self.n) if rank is None else rank
            _launch(K.mark_hidden, self.n, [self.grid.struct, self.wc, self.wr, self.rmax,
                                            wp.array(rk.astype(np.int32), dtype=int, device=device), hidden_by],
                    device)
            self.hidden_by = hidden_by.numpy().astype(np.int64)
        else:
            self.hidden_by = active
        self.wactive = wp.array((self.hidden_by < 0).astype(np.int32), dtype=int, device=device)

    def common(self):
        return [self.grid.struct, self.wc, self.wr, self.wactive, self.rmax, self.grid.r_all]

    def trace(self, triples, excl, p, t, dirs, hint_p=None, hint_t=None, verify_end=None):
        """:func:`K.trace_from` over the half-edges (see there); returns (e, p, t, flags)."""
        m = len(triples)
        d = self.device
        if hint_t is None:
            hint_p = np.zeros((m, 3))
            hint_t = np.full(m, 1.0e300)  # F64_INF: no hint
        if verify_end is None:
            verify_end = np.full(m, -1, dtype=np.int64)
        if m == 0:
            self.last_work = np.zeros((0, 2), dtype=np.int32)
            return (np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int32))
        outs = [wp.zeros(m, dtype=int, device=d), wp.zeros(m, dtype=wp.vec3d, device=d),
                wp.zeros(m, dtype=wp.float64, device=d), wp.zeros(m, dtype=int, device=d),
                wp.zeros(m, dtype=wp.vec2i, device=d)]
        inputs = self.common() + [
            wp.array(triples.astype(np.int32), dtype=wp.vec3i, device=d),
            wp.array(excl.astype(np.int32), dtype=int, device=d),
            wp.array(p, dtype=wp.vec3d, device=d),
            wp.array(t, dtype=wp.float64, device=d),
            wp.array(dirs, dtype=wp.float64, device=d),
            self.r_guess,
            wp.array(hint_p, dtype=wp.vec3d, device=d),
            wp.array(hint_t, dtype=wp.float64, device=d),
            wp.array(verify_end.astype(np.int32), dtype=int, device=d),
        ] + outs + [0]
        _launch_parts(K.trace_from, m, inputs, (), d, self.threads, split_min=128, base=len(inputs) - 1)
        e, pp, tt, f, w = (o.numpy() for o in outs)
        self.work["solves"] = self.work.get("solves", 0) + int(w[:, 0].sum())
        self.work["traces"] = self.work.get("traces", 0) + m
        self.last_work = w
        return e.astype(np.int64), pp, tt, f

    def canonical(self, quads, p, t, jump_tol=1.0e-6):
        """:func:`K.canonicalize_vertices`: (sorted quadruples, root key, centres, radii)."""
        m = len(quads)
        d = self.device
        if m == 0:
            return np.zeros((0, 4), np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0)
        outs = [wp.zeros(m, dtype=wp.vec4i, device=d), wp.zeros(m, dtype=int, device=d),
                wp.zeros(m, dtype=wp.vec3d, device=d), wp.zeros(m, dtype=wp.float64, device=d)]
        inputs = [self.wc, self.wr, wp.array(quads.astype(np.int32), dtype=wp.vec4i, device=d),
                  wp.array(p, dtype=wp.vec3d, device=d), wp.array(t, dtype=wp.float64, device=d),
                  float(jump_tol)] + outs + [0]
        _launch_parts(K.canonicalize_vertices, m, inputs, (), d, self.threads, per_worker=1,
                      base=len(inputs) - 1)
        qo, ro, po, to = (o.numpy() for o in outs)
        return qo.astype(np.int64), ro.astype(np.int64), po, to

    def entered(self, p, t, tol, first_new=0) -> np.ndarray:
        """:func:`K.vertices_entered`: mask of the spheres (p (m, 3), t (m,)) that an active ball of
        index >= ``first_new`` enters by more than ``tol`` x (r_max + |t|)."""
        m = len(t)
        if m == 0:
            return np.zeros(0, dtype=bool)
        d = self.device
        out = wp.zeros(m, dtype=int, device=d)
        _launch_parts(K.vertices_entered, m, [self.grid.struct, self.wc, self.wr, self.wactive, self.rmax,
                      first_new, wp.array(p, dtype=wp.vec3d, device=d), wp.array(t, dtype=wp.float64, device=d),
                      tol, out], (6, 7, 9), d, self.threads)
        return out.numpy() != 0

    def far_points(self, triples, tol):
        """:func:`K.locate_far_crossings` at the far radius: per triple (m, 3) its two crossings
        (rows 2i + side): points (2m, 3), empty mask (2m,) (to ``tol``; not tested when < 0),
        inward directions (2m,), trisector kinds (2m,)."""
        m = len(triples)
        d = self.device
        P = wp.zeros(2 * m, dtype=wp.vec3d, device=d)
        ok = wp.zeros(2 * m, dtype=int, device=d)
        dr = wp.zeros(2 * m, dtype=wp.float64, device=d)
        kind = wp.zeros(2 * m, dtype=int, device=d)
        if m:
            tw = wp.array(triples.astype(np.int32), dtype=wp.vec3i, device=d)
            _launch(K.locate_far_crossings, 2 * m, [self.grid.struct, self.wc, self.wr, self.wactive, self.rmax,
                                                    tw, self.t_far, tol, P, ok, dr, kind], d)
        return P.numpy(), ok.numpy() != 0, dr.numpy(), kind.numpy()

    def ellipse_points(self, triples, k):
        """:func:`K.ellipse_points`: (points (m, k, 3), radii (m, k); 1e300 where no ellipse)."""
        m = len(triples)
        d = self.device
        op = wp.zeros((m, k), dtype=wp.vec3d, device=d)
        ot = wp.zeros((m, k), dtype=wp.float64, device=d)
        if m:
            tw = wp.array(triples.astype(np.int32), dtype=wp.vec3i, device=d)
            wp.launch(K.ellipse_points, m, inputs=[self.wc, self.wr, tw], outputs=[op, ot], device=d)
        return op.numpy(), ot.numpy()

    def tangent_sets(self, p, t, tol, kmax):
        """:func:`K.list_tangent_balls`: (counts (m,), balls (m, kmax), -1 past the count) of the
        active balls tangent to the spheres (p, t) to ``tol`` x (r_max + |t|)."""
        m = len(t)
        d = self.device
        cnt = wp.zeros(m, dtype=int, device=d)
        out = wp.full((m, kmax), -1, dtype=int, device=d)
        if m:
            wp.launch(K.list_tangent_balls, m, inputs=[self.grid.struct, self.wactive, self.rmax,
                      wp.array(p, dtype=wp.vec3d, device=d), wp.array(t, dtype=wp.float64, device=d), tol],
                      outputs=[out, cnt], device=d)
        return cnt.numpy().astype(np.int64), out.numpy().astype(np.int64)

    def add_hits(self, table, triples, e, p, t, f):
        """Canonicalise the vertices the traces of ``triples`` met (ball e >= 0) and add them to
        ``table``. Returns (hit mask, sorted quadruples, ids, is_new)."""
        hit = e >= 0
        quads = np.column_stack([_masked(triples, hit), e[hit]])
        qc, root, pc, tc = self.canonical(quads, _masked(p, hit), t[hit])
        ids, is_new = table.lookup_or_add(qc, np.maximum(root, 0), pc, tc, (f[hit] & 1) != 0)
        return hit, qc, ids, is_new

    # -- seeds ---------------------------------------------------------------------------------
    def seeds(self, seed_ids=None):
        """Nearest-gap pairs of all balls, and seed edge points of the balls ``seed_ids``."""
        d = self.device
        n = self.n
        all_ids = wp.array(np.arange(n, dtype=np.int32), dtype=int, device=d)
        nearest = wp.zeros(n, dtype=int, device=d)
        gap = wp.zeros(n, dtype=wp.float64, device=d)
        _launch_parts(K.find_nearest, n, self.common()[:-1] + [self.grid.r_all, all_ids, nearest, gap],
                      (6,), d, self.threads)
        if seed_ids is None:
            sid = all_ids
        else:
            sid = wp.array(np.asarray(seed_ids, dtype=np.int32), dtype=int, device=d)
        out_c = wp.full(n, -1, dtype=int, device=d)
        out_p = wp.zeros(n, dtype=wp.vec3d, device=d)
        out_t = wp.zeros(n, dtype=wp.float64, device=d)
        if len(sid):
            _launch_parts(K.seed_edges, len(sid), self.common() + [sid, nearest, gap, out_c, out_p, out_t], (6,), d,
                          self.threads, split_min=256)
        nb = nearest.numpy().astype(np.int64)
        cc = out_c.numpy().astype(np.int64)
        i = np.nonzero(cc >= 0)[0]
        triples = np.column_stack([i, nb[i], cc[i]])
        p = _rows(out_p.numpy(), i)
        t = out_t.numpy()[i]
        # a seed must be an empty sphere (the slide's first contact): in near-singular cuts (a
        # two-radius lattice jittered by 1e-6) a slide could pass a ball whose root round-off
        # spoilt, and traces from the seed ran on through spheres that balls entered. Such a seed
        # is dropped (its pair stays a face; the other seeds and the traces find the rest)
        if len(t):
            keep = ~self.entered(p, t, 1.0e-9)
            if not keep.all():
                triples, p, t = triples[keep], p[keep], t[keep]
        seed_pairs = np.column_stack([np.nonzero(nb >= 0)[0], nb[nb >= 0]])
        return seed_pairs, triples, p, t


def _frame(c: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float] | None:
    """The local frame the kernels work in, (origin o, power-of-two scale s), or None for the
    caller's own: balls far from the origin compared with their extent are moved to it (at 3e9
    from the origin, unit balls kept ~6 digits and the diagram had 8-71 entered vertices), and an
    extent far from 1 is scaled by an exact power of two (1e-22: no vertex; 1e160: squares
    overflow). A set already near the origin at a moderate scale is left as it is (results do not
    change bitwise). Applied alike by build, update and insert (the frame is a function of the
    balls, so update and build of one set share it)."""
    if len(r) == 0:
        return None
    lo, hi = c.min(axis=0), c.max(axis=0)
    ext = float(max((hi - lo).max(), 2.0 * r.max()))
    mid = 0.5 * (lo + hi)
    if not ext > 0.0:
        ext = float(max(np.abs(mid).max(), 1.0))
    k = int(np.round(np.log2(ext)))
    s = 2.0 ** k if (k < -20 or k > 40) else 1.0
    o = mid if float(np.abs(mid).max()) > 1024.0 * ext else np.zeros(3)
    if s == 1.0 and not o.any():
        return None
    return o, s


def _to_frame(d: Diagram, o: np.ndarray, s: float) -> Diagram:
    """A view of ``d`` (its topology shared) with the geometry moved by ``x -> (x - o) / s``."""
    return replace(d, centers=(d.centers - o) / s, radii=d.radii / s,
                   vertex_centers=(d.vertex_centers - o) / s, vertex_radii=d.vertex_radii / s)


def _in_frame(c: np.ndarray, r: np.ndarray, t_start: float, run) -> Diagram | None:
    """``run(o, s)`` (the work on the balls moved into their local frame, :func:`_frame`) with
    the result put back in the caller's coordinates (balls ``c, r``); None when the balls need
    no frame (the caller works on them as they are)."""
    fr = _frame(c, r)
    if fr is None:
        return None
    o, s = fr
    d = run(o, s)
    d.centers = c
    d.radii = r
    d.vertex_centers = d.vertex_centers * s + o
    d.vertex_radii = d.vertex_radii * s
    d.seconds = time.perf_counter() - t_start
    return d


def build(centers, radii, *, device: str | None = "cpu", threads: int | None = None, progress=None) -> Diagram:
    """Build the Voronoi diagram of balls.

    Args:
        centers: ball centres [length], shape (n, 3).
        radii: ball radii [length], shape (n,), >= 0.
        device: Warp device for the kernels ("cpu" by default; "cuda:0" when available).
        threads: CPU threads for the tracing kernels (None: ``VDSWARP_THREADS`` or all the CPUs
            this process may use). The diagram does not depend on it. Kept by the diagram for
            ``update`` and ``insert``.
        progress: optional callable taking one text line, called after each tracing round with the
            vertices found, their rate and an ETA (from ~6.2 vertices per visible ball, the
            density of random and protein sets: an estimate, not a bound).

    Returns:
        The :class:`Diagram`.
    """
    c, r = validate_balls(centers, radii)
    device = _warp.resolve_device(device)
    t_start = time.perf_counter()
    n = len(r)
    if n == 0:
        return _finish_empty(c, r, t_start, device)
    d = _in_frame(c, r, t_start, lambda o, s: build((c - o) / s, r / s, device=device, threads=threads,
                                                    progress=progress))
    if d is not None:
        return d
    threads = _resolve_threads(threads, device)
    # work on the balls sorted along the grid (cache locality), report in the caller's order
    perm = _spatial_order(c) if n >= _BUILD_PERM_MIN else np.arange(n)
    identity = bool((perm == np.arange(n)).all())
    # a run-away (_Runaway: a trace started in a sphere a ball is inside, a root missed in a
    # near-degenerate system -- balls of a packing touching many others -- and tracing on from the
    # spheres it met never ended: a box packing less a tenth of its balls gave a million
    # "vertices") restarts keeping only hits that are empty spheres; that ends, but the diagram
    # can lack the vertices and edges of those traces (``stats["runaway_restart"]``; README limits)
    for restart in (False, True):
        b = _Builder(c[perm], r[perm], device, threads=threads, progress=progress, rank=perm)
        b.filter_hits = restart
        seed_pairs, triples, p, t = b.seeds()
        try:
            d = _trace_all(b, seed_pairs, triples, p, t, None, t_start, sort=identity)
        except _Runaway:
            continue
        if restart:
            d.stats["runaway_restart"] = True
        break
    if not identity:
        d = _unpermute(d, perm, c, r)
    d.threads = threads
    d.seconds = time.perf_counter() - t_start
    return d


def _spatial_order(c: np.ndarray) -> np.ndarray:
    """Order of the balls along a coarse Morton-like sweep of cells (keeps neighbours close in memory).

    ``build`` uses it from ``_BUILD_PERM_MIN`` balls: below, the hot loops read the balls from the
    grid's own cell-ordered copy, and the permutation and its undoing cost more than the locality
    saves (one thread: 10k random 0.87 -> 0.85 s, 3dlb 0.90 -> 0.86, 30k even; 100k 11.8 -> 10.2 s
    with it)."""
    n = len(c)
    if n < 2:
        return np.arange(n)
    lo = c.min(axis=0)
    ext = np.maximum(c.max(axis=0) - lo, 1e-300)
    k = max(int(round((n / 8.0) ** (1.0 / 3.0))), 1)
    ijk = np.minimum((((c - lo) / ext) * k).astype(np.int64), k - 1)
    return np.lexsort((ijk[:, 0], ijk[:, 1], ijk[:, 2]))


def _vertex_order(vb: np.ndarray, vt: np.ndarray, n: int, vp: np.ndarray) -> np.ndarray:
    """Order of vertices by quadruple (one packed-key sort), then radius, then centre x, y, z (the
    two vertices of a quadruple with coplanar centres have one radius)."""
    n = max(n, 1)
    k1, k0 = vb[:, 2] * n + vb[:, 3], vb[:, 0] * n + vb[:, 1]
    o = _key_order(k0, k1, n * n)
    if len(o) > 1:
        a, b = o[:-1], o[1:]
        i = np.nonzero((k0[a] == k0[b]) & (k1[a] == k1[b]))[0]
        if len(i):
            # the few quadruples with two vertices: by radius, then centre, within the quadruple
            sel = np.unique(np.concatenate([i, i + 1]))
            sub = o[sel]
            o[sel] = sub[np.lexsort((vp[sub, 2], vp[sub, 1], vp[sub, 0], vt[sub], k1[sub], k0[sub]))]
    return o


def _edge_order(eb: np.ndarray, v0: np.ndarray, v1: np.ndarray, n: int, V: int) -> np.ndarray:
    """Order of edges by triple, then end vertices (v0, v1 >= -1)."""
    n = max(n, 1)
    if n >= 2_000_000:
        return np.lexsort((v1, eb[:, 2] * (V + 2) + (v0 + 1), eb[:, 0] * n + eb[:, 1]))
    # one packed key for the triple; the few triples with several edges are ordered by vertices
    tk = (eb[:, 0] * n + eb[:, 1]) * n + eb[:, 2]
    o = np.argsort(tk)
    ts = tk[o]
    tie = np.zeros(len(o), dtype=bool)
    if len(o) > 1:
        eq = ts[1:] == ts[:-1]
        tie[1:] |= eq
        tie[:-1] |= eq
    if tie.any():
        sub = o[tie]
        o[tie] = sub[np.lexsort((v1[sub], v0[sub], tk[sub]))]
    return o


def _unpermute(d: Diagram, perm: np.ndarray, c: np.ndarray, r: np.ndarray) -> Diagram:
    """Map a diagram built on ``c[perm]`` back to the original ball indices."""
    if (perm == np.arange(len(perm))).all():
        return d
    n = len(perm)
    V = len(d.vertex_radii)
    # vertices: generators mapped, rows re-sorted by quadruple then radius
    deg = d.vertex_degree
    gv = np.repeat(np.arange(V), deg)
    gb = perm[d.vertex_gen_indices]
    o = np.argsort(gv * n + gb)
    gb = gb[o]
    goff = d.vertex_gen_offsets
    vb = gb[goff[:-1, None] + np.arange(4)[None, :]] if V else np.zeros((0, 4), dtype=np.int64)
    order = _vertex_order(vb, d.vertex_radii, n, d.vertex_centers)
    newid = np.empty(V, dtype=np.int64)
    newid[order] = np.arange(V)
    deg_n = deg[order]
    goff_n = np.zeros(V + 1, dtype=np.int64)
    np.cumsum(deg_n, out=goff_n[1:])
    gsel = (goff[order][:, None] + np.arange(deg.max() if V else 0)[None, :])
    gmask = np.arange(deg.max() if V else 0)[None, :] < deg_n[:, None]
    gen_n = gb[gsel[gmask]] if V else np.zeros(0, np.int64)
    # edges: triples mapped and sorted; the parameter orientation flips with an odd permutation
    eb = perm[d.edge_balls]
    oe = np.argsort(eb, axis=1, kind="stable")
    ebs = np.take_along_axis(eb, oe, axis=1)
    inv = (oe[:, 0] > oe[:, 1]).astype(int) + (oe[:, 0] > oe[:, 2]) + (oe[:, 1] > oe[:, 2])
    dirs = np.where(inv % 2 == 1, -d.edge_dirs, d.edge_dirs)
    ev = np.where(d.edge_vertices >= 0, newid[np.maximum(d.edge_vertices, 0)], -1)
    sw = (ev[:, 1] >= 0) & (ev[:, 1] < ev[:, 0])  # lower vertex id first, as _assemble does
    ev = np.where(sw[:, None], ev[:, ::-1], ev)
    dirs = np.where(sw, -dirs, dirs)
    dirs[ev[:, 0] < 0] = 1.0  # an infinite edge with no vertex: +1, as _assemble gives it
    eo = _edge_order(ebs, ev[:, 0], ev[:, 1], n, V)
    es, vs, ds = _rows(ebs, eo), _rows(ev, eo), dirs[eo]
    if len(eo) > 1:
        # the unsorted assembly may list an edge twice (traced from both ends)
        first = np.ones(len(eo), dtype=bool)
        first[1:] = (es[1:] != es[:-1]).any(axis=1) | (vs[1:] != vs[:-1]).any(axis=1)
        if not first.all():
            es, vs, ds = _masked(es, first), _masked(vs, first), ds[first]
    ce = np.sort(perm[d.closed_edges], axis=1)
    if len(ce):
        ce = ce[np.lexsort((ce[:, 2], ce[:, 1], ce[:, 0]))]
    # neighbours
    i = np.repeat(perm, np.diff(d.neighbor_offsets))
    noff, nidx = _csr_from_keys(n, i * n + perm[d.neighbor_indices])
    hb = np.empty(n, dtype=np.int64)
    hb[perm] = np.where(d.hidden_by >= 0, perm[np.maximum(d.hidden_by, 0)], -1)
    out = Diagram(
        centers=c,
        radii=r,
        hidden_by=hb,
        vertex_balls=_rows(vb, order),
        vertex_centers=_rows(d.vertex_centers, order),
        vertex_radii=d.vertex_radii[order],
        vertex_degree=deg_n,
        vertex_gen_offsets=goff_n,
        vertex_gen_indices=gen_n,
        edge_balls=es,
        edge_vertices=vs,
        edge_dirs=ds,
        closed_edges=ce,
        neighbor_offsets=noff,
        neighbor_indices=nidx,
        seconds=d.seconds,
        device=d.device,
    )
    out.stats = d.stats
    return out


def _finish_empty(c, r, t_start, device):
    n = len(r)
    z4 = np.zeros((0, 4), dtype=np.int64)
    z3 = np.zeros((0, 3), dtype=np.int64)
    return Diagram(
        centers=c,
        radii=r,
        hidden_by=np.full(n, -1, dtype=np.int64),
        vertex_balls=z4,
        vertex_centers=np.zeros((0, 3)),
        vertex_radii=np.zeros(0),
        vertex_degree=np.zeros(0, dtype=np.int64),
        vertex_gen_offsets=np.zeros(1, dtype=np.int64),
        vertex_gen_indices=np.zeros(0, dtype=np.int64),
        edge_balls=z3,
        edge_vertices=np.zeros((0, 2), dtype=np.int64),
        edge_dirs=np.zeros(0),
        closed_edges=z3,
        neighbor_offsets=np.zeros(n + 1, dtype=np.int64),
        neighbor_indices=np.zeros(0, dtype=np.int64),
        seconds=time.perf_counter() - t_start,
        device=device,
    )


def _triple_key(t3: np.ndarray, n: int) -> np.ndarray:
    t3 = np.sort(t3, axis=1).astype(np.int64)
    return (t3[:, 0] * n + t3[:, 1]) * n + t3[:, 2]


CHUNK_MIN = 2000
_UPDATE_PERM_MIN = 50_000  # update works in grid order from this many balls
_BUILD_PERM_MIN = 32_768  # and build (see _spatial_order)
CHUNK_K = 8


class _Runaway(Exception):
    """The vertex table outgrew any diagram of these balls (see :func:`_trace_all`)."""


#: table rows per ball beyond which tracing has run away (random sets ~7, a cubic lattice ~30)
_RUNAWAY_PER_BALL = 64


def _entered_hits(b: _Builder, e, p, t, count: str) -> np.ndarray:
    """Rows of the traces that met a ball (e >= 0) whose sphere (p, t) another ball enters by more
    than 1e-7 x (r_max + |t|): not a vertex. A trace assumes an empty start; one that started in a
    sphere a ball is inside (a root missed in a near-degenerate system) meets such spheres. Their
    number is added to ``b.work[count]``."""
    h = np.nonzero(e >= 0)[0]
    drop = h[b.entered(p[h], t[h], 1.0e-7)]
    if len(drop):
        b.work[count] = b.work.get(count, 0) + len(drop)
    return drop


def _record_traces(b: _Builder, table: _VertexTable, edge_rec: list, vq, triples, e, p, t, f, known=None):
    """Add the traces of the half-edges (vertex ``vq``, ``triples``): the vertices met and the edges.
    ``known`` = (rows, slots): per half-edge the row of its expected end and the slot there of its
    left-out ball (:func:`_known_ends`, -1: none); a trace that confirmed it (flag 64) met that
    row, with no canonical form, lookup or slot search to compute.
    With ``b.filter_hits`` (a build restarted after a run-away) a trace that met a non-vertex
    (:func:`_entered_hits`) adds neither vertex nor edge."""
    if b.filter_hits:
        drop = _entered_hits(b, e, p, t, "entered_hits")
        if len(drop):
            b.failed_closed.append(np.column_stack([triples[drop], vq[drop]]))
            keep = np.ones(len(e), dtype=bool)
            keep[drop] = False
            vq, triples, e, p, t, f = vq[keep], triples[keep], e[keep], p[keep], t[keep], f[keep]
            if known is not None:
                known = (known[0][keep], known[1][keep])
    # a half-edge from a vertex that met nothing on a closed curve, or found no curve at all (the
    # vertex lies on it): the trisector of a (nearly) collinear triple failed (_close_collinear)
    lost = (e < 0) & (((f & 8) != 0) | (((f & 4) != 0) & ((f & 32) == 0)))
    if lost.any():
        b.failed_closed.append(np.column_stack([triples[lost], vq[lost]]))
    hit = e >= 0
    w = np.full(len(vq), -1, dtype=np.int64)
    if known is None:
        _, qc, ids, _ = b.add_hits(table, triples, e, p, t, f)
        # the arc is also the edge of w that leaves out e: mark it traced
        eslot = np.argmax(qc == e[hit][:, None], axis=1)
        w[hit] = ids
    else:
        conf = hit & ((f & 64) != 0) & (known[0] >= 0)
        rest = hit & ~conf
        _, qc, ids_r, _ = b.add_hits(table, triples, np.where(conf, -1, e), p, t, f)
        w[rest] = ids_r
        w[conf] = known[0][conf]
        es = np.empty(len(vq), dtype=np.int64)
        es[rest] = np.argmax(qc == e[rest][:, None], axis=1)
        es[conf] = known[1][conf]
        ids, eslot = w[hit], es[hit]
    table.queued[ids, eslot] = True
    edge_rec.append(np.column_stack([triples, vq, w, np.where((f & 16) != 0, -1, 1)]))
    return ids


#: a degenerate sphere (radius up to ``_HULL_TMAX`` x the largest ball) with at least this many
#: generators (tangent to ``_HULL_TOL`` x (r_max + |t|)) is left along the facets of the hull of
#: its tangency directions (:class:`_HullVertices`); with fewer its quadruples are joined by
#: zero-length arcs as before (a cubic lattice's 8: 70 of them)
_HULL_MIN = 9
_HULL_MAX = 160
_HULL_TOL = 1.0e-8
_HULL_TMAX = 2.0  # only spheres of radius up to this x the largest ball


def _hull_facets(u: np.ndarray, tol: float = 1e-9):
    """Facets of the convex hull of the unit vectors u (k, 3), by brute force over the triples:
    (triples (F, 3) of row indices, outward unit normals (F, 3)); all triangles of a facet with
    more than three (co-circular) points are listed. None when the points lie in one plane."""
    k = len(u)
    i, j, m = _combinations3(k)
    nrm = np.cross(u[j] - u[i], u[m] - u[i])
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > 1e-12
    i, j, m, nrm = i[ok], j[ok], m[ok], nrm[ok] / ln[ok, None]
    up = np.zeros(len(i), dtype=bool)
    dn = np.zeros(len(i), dtype=bool)
    step = max(1, 2_000_000 // max(k, 1))  # (k, step) heights at a time: ~16 MB
    for a in range(0, len(i), step):
        sl = slice(a, a + step)
        s = u @ nrm[sl].T - (nrm[sl] * u[i[sl]]).sum(axis=1)  # signed heights above each plane
        up[sl] = (s > tol).any(axis=0)
        dn[sl] = (s < -tol).any(axis=0)
    if not (up | dn).any() or (~up & ~dn).any():
        return None  # flat: every point in one plane
    facet = ~(up & dn)
    nrm = np.where(up[:, None], -nrm, nrm)  # outward: every other point below the plane
    return np.column_stack([i, j, m])[facet], nrm[facet]


_COMB3 = {}


def _combinations3(k: int) -> tuple:
    """The index triples i < j < m of range(k), as three arrays (cached per k)."""
    if k not in _COMB3:
        import itertools

        t = np.array(list(itertools.combinations(range(k), 3)), dtype=np.int64).reshape(-1, 3)
        _COMB3[k] = (t[:, 0], t[:, 1], t[:, 2])
    return _COMB3[k]


class _HullVertices:
    """Degenerate vertices with many generators, left along the facets of the hull of their
    tangency directions only.

    Where k >= ``_HULL_MIN`` balls are tangent to one empty sphere (a ball removed from a dense
    packing leaves a hole tangent to its 10-110 contacts, to ~1e-8), joining its quadruples by
    zero-length arcs visits up to C(k, 4) of them (27,405 for k = 30), each traced four times.
    Near the sphere's centre x the distance to ball j falls at the rate u . n_j along a direction
    u (n_j: the unit vector from x to c_j), so the cells around x are the normal cones of the
    convex hull of the n_j and the edges leaving x are its facets. A row of such a sphere traces
    only those of its four half-edges whose triple is a facet (the others would be zero-length
    arcs to more quadruples of the sphere). The rows of one generator set (tangent to
    ``_HULL_TOL`` x (r_max + |t|): the holes' contacts are accurate to ~1e-8, not to the 1e-9 of
    :func:`_merge_degenerate`) are one vertex with all those generators. A flat set (all n_j in one
    plane: balls on one circle around x) keeps every half-edge and the merging of
    :func:`_merge_degenerate`."""

    def __init__(self):
        # generator set (bytes of the sorted indices) -> (sorted facet triple keys, the first row
        # found with it: the merged vertex's row); no keys for a flat set
        self.sets = {}
        self.seen = np.zeros(0, dtype=bool)  # rows examined
        self.rows, self.reps, self.gens = [], [], []

    def examine(self, b: _Builder, table: _VertexTable, ids: np.ndarray) -> None:
        if len(ids) == 0:
            return
        if len(self.seen) < len(table.t):
            self.seen = np.concatenate([self.seen, np.zeros(max(len(table.t), 2 * len(self.seen)), bool)])
        rows = np.unique(ids[table.degenerate[ids]])
        rows = rows[~self.seen[rows]]
        # holes only: a sphere larger than the balls (under a bed resting on a plane, |t| up to
        # 1e4 x the extent) is nearly tangent to many of them at 1e-8 x |t| without being one
        # vertex (a granular cup: such merged vertices made every update a build, 3.5 x slower)
        rows = rows[np.abs(table.t[rows]) <= _HULL_TMAX * b.rmax]
        if len(rows) == 0:
            return
        self.seen[rows] = True
        # most flagged rows (~10% of a random set's) have two or three extra tangent balls: count
        # first, list the few with many
        cnt, _ = b.tangent_sets(table.p[rows], table.t[rows], _HULL_TOL, 1)
        rows = rows[(cnt >= _HULL_MIN) & (cnt <= _HULL_MAX)]
        if len(rows) == 0:
            return
        cnt, balls = b.tangent_sets(table.p[rows], table.t[rows], _HULL_TOL, _HULL_MAX)  # (same counts)
        n = b.n
        for k in range(len(rows)):
            row = int(rows[k])
            q = table.quads[row]
            G = np.union1d(balls[k, : cnt[k]], q)
            key = G.tobytes()
            known = self.sets.get(key)
            if known is None:
                dv = b.c[G] - table.p[row]
                dn = np.linalg.norm(dv, axis=1)
                hull = None
                if (dn > 1e-12 * (1.0 + abs(table.t[row]))).all():
                    hull = _hull_facets(dv / dn[:, None])
                fk = np.zeros(0, np.int64)
                if hull is not None:
                    fk = np.sort(_triple_key(np.sort(G[hull[0]], axis=1), n))
                    self.gens.append((row, G))
                known = self.sets[key] = (fk, row)
            fk, rep = known
            if len(fk) == 0:
                continue  # flat
            self.rows.append(row)
            self.reps.append(rep)
            tri = np.stack([np.delete(q, s_, axis=0) for s_ in range(4)])
            table.queued[row] |= ~_in_sorted(fk, _triple_key(tri, n))

    def groups(self):
        """For :func:`_assemble`: None, or ((rows, their merged row), (row, generator) of every
        generator of each hull vertex): rows of one generator set are one vertex."""
        if not self.rows:
            return None
        return ((np.asarray(self.rows, np.int64), np.asarray(self.reps, np.int64)),
                (np.concatenate([np.full(len(G), r_, np.int64) for r_, G in self.gens]),
                 np.concatenate([G for _, G in self.gens])))


_LOOP_POINTS = 4  # trace starts tried per candidate ellipse (:func:`K.ellipse_points`)
_LOOP_NEAR = 8  # nearest balls by gap added as partners of a ball with no edge at all
_LOOP_NEAR_WORK = 20_000_000  # ... while (such balls) x (balls) stays below this (brute force)


def _loop_pass(b: _Builder, table: _VertexTable, closed: list, open_free: list, seed_pairs, checked: list):
    """Vertex-less edges that no seed met: returns (ids of the vertices found on the way, triples
    whose far crossings start a walk at infinity that no traced edge reached).

    A seed finds one edge per ball, so a ball on two closed edges (a small ball in the groove of
    two large overlapping ones: its loops with them and with a neighbour) lost one in ~1% of such
    sets. Every ball of a known closed edge, and every visible ball without a vertex, has its
    neighbour pairs tried: each triple (x, a, b) of it and two of its known neighbours -- for a
    ball with no edge at all also its ``_LOOP_NEAR`` nearest balls by gap -- with no vertex and
    no known edge. On an elliptic trisector the triple is traced from the first empty one of
    ``_LOOP_POINTS`` spheres on the ellipse (any empty sphere of a closed edge is a trace start):
    a trace that meets nothing is a closed edge (its balls are tried in turn), one that meets a
    ball found a vertex. On an open one, an empty crossing of the far sphere not yet walked is
    returned: small balls on a big one whose cells meet only at infinity (edges infinite at both
    ends, in a part of the far graph that no traced edge reaches; the far pass walks it).
    ``checked``: a list of the triple keys tried so far (updated). Where no ball qualifies (the
    protein sets) this costs one pass over the vertex table.
    """
    n = b.n
    found = []
    none = np.zeros((0, 3), dtype=np.int64)
    while True:
        cl = [x for x in closed if len(x)]
        known = np.unique(np.sort(np.concatenate(cl), axis=1), axis=0) if cl else none
        flag = np.ones(n, dtype=bool)
        flag[table.quads.ravel()] = False
        flag &= b.hidden_by < 0
        tris = [known] + [x for x in open_free if len(x)]
        lone = flag.copy()  # no vertex, no edge
        for t in tris:
            lone[t.ravel()] = False
        flag[known.ravel()] = True
        if not flag.any():
            return _ids(found), none
        rows = _masked(table.quads, flag[table.quads].any(axis=1))
        pa = [rows[:, [i, j]] for i in range(4) for j in range(i + 1, 4)]
        pa += [t[:, [i, j]] for t in tris for i, j in ((0, 1), (0, 2), (1, 2))]
        pa.append(np.asarray(seed_pairs, dtype=np.int64).reshape(-1, 2))
        pa.append(_nearest_by_gap(b, np.nonzero(lone)[0], _LOOP_NEAR))
        pr = np.concatenate(pa).astype(np.int64)
        pr = np.concatenate([pr, pr[:, ::-1]])
        pr = pr[flag[pr[:, 0]] & (pr[:, 0] != pr[:, 1])]
        key = _unique_sorted(pr[:, 0] * n + pr[:, 1])
        x, y = key // n, key % n
        # pairs of neighbours of each flagged ball x: rows i < j of one group
        off = np.searchsorted(x, x, side="left")
        cnt = np.bincount(x, minlength=n)[x]
        rep = cnt - (np.arange(len(x)) - off) - 1  # later rows of the group
        i = np.repeat(np.arange(len(x)), rep)
        j = i + 1 + (np.arange(len(i)) - np.repeat(np.cumsum(rep) - rep, rep))
        # the triple's key (as _triple_key) of its sorted balls: x and y[i] < y[j] in some order
        a0, a2 = np.minimum(x[i], y[i]), np.maximum(x[i], y[j])
        a1 = x[i] + y[i] + y[j] - a0 - a2
        ck = _unique_sorted((a0 * n + a1) * n + a2)
        # not a triple with a vertex, a known edge, or one tried before
        have = [_triple_key(rows[:, [a for a in range(4) if a != s]], n) for s in range(4)]
        have += [_triple_key(t, n) for t in tris] + checked
        have = _unique_sorted(np.concatenate(have)) if have else np.zeros(0, np.int64)
        ck = ck[~_in_sorted(have, ck)]
        if len(ck) == 0:
            return _ids(found), none
        checked.append(ck)
        tri = np.column_stack([ck // (n * n), (ck // n) % n, ck % n])
        pts, ts = b.ellipse_points(tri, _LOOP_POINTS)
        ell = ts[:, 0] < 1.0e299
        # far crossings only for triples of a ball with no edge (an emptiness test of a far
        # sphere reads every grid block it reaches: ~40 us in random 10k, whose 20k candidates
        # of the balls on its 62 closed edges took 0.9 s)
        ft = tri[~ell & lone[tri].any(axis=1)]
        _, far_ok, _, kind = b.far_points(ft, 1.0e-9 * b.grid.r_all)
        far = ft[(far_ok & (kind == K.TRI_OPEN)).reshape(-1, 2).any(axis=1)]
        tri, pts, ts = tri[ell], pts[ell], ts[ell]
        empty = ~b.entered(pts.reshape(-1, 3), ts.ravel(), 1.0e-9).reshape(len(tri), _LOOP_POINTS)
        ok = empty.any(axis=1)
        if not ok.any():
            return _ids(found), far
        k = np.argmax(empty, axis=1)[ok]
        tri = tri[ok]
        rr = np.nonzero(ok)[0]
        e, p, t, f = b.trace(tri, -np.ones(len(tri), np.int64), pts[rr, k], ts[rr, k], np.ones(len(tri)))
        loop = (e < 0) & ((f & 4) != 0) & ((f & 32) == 0)
        closed.append(tri[loop])
        hit = e >= 0
        if hit.any():
            found.append(b.add_hits(table, tri[hit], e[hit], p[hit], t[hit], f[hit])[2])
        if len(far) or not loop.any():  # no ball newly flagged: the rest are tried after the frontier
            return _ids(found), far


def _nearest_by_gap(b: _Builder, ids: np.ndarray, k: int) -> np.ndarray:
    """Pairs (i, j) (m, 2): for each ball i of ``ids``, its ``k`` nearest active balls j by gap
    |c_i - c_j| - r_i - r_j (brute force; none past ``_LOOP_NEAR_WORK``)."""
    act = np.nonzero(b.hidden_by < 0)[0]
    if len(ids) == 0 or len(ids) * len(act) > _LOOP_NEAR_WORK:
        return np.zeros((0, 2), dtype=np.int64)
    k = min(k, len(act) - 1)
    out = []
    step = max(1, 1_000_000 // len(act))  # gaps a chunk: ~24 MB of differences
    for s in range(0, len(ids), step):
        ii = ids[s:s + step]
        g = np.linalg.norm(b.c[ii][:, None] - b.c[act][None], axis=2) - b.r[ii][:, None] - b.r[act][None]
        g[act[None, :] == ii[:, None]] = np.inf
        jj = np.argpartition(g, k - 1, axis=1)[:, :k] if k > 0 else np.zeros((len(ii), 0), np.int64)
        out.append(np.column_stack([np.repeat(ii, jj.shape[1]), act[jj.ravel()]]))
    return np.concatenate(out)


def _ids(parts: list) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)


def _trace_all(
    b: _Builder, seed_pairs, seed_triples, seed_p, seed_t, prior, t_start, *, kept_edges=None, first_new=None,
    pretraced=None, hints=None, sort=True, chunk=True,
) -> Diagram:
    """Seed vertices (from seed edge points and/or prior vertices), then trace all edges.

    ``prior`` = (quads, p, t, queued (m, 4) bool[, root]): vertices known to be in the diagram,
    with the half-edges that need no tracing marked queued; with ``root`` (the root key of
    :meth:`_Builder.canonical`) they are canonical already (sorted quadruples, solved spheres).
    ``kept_edges`` = rows (triple, i, j, dir) in prior order, known edges. With ``first_new`` (insertion), every kept half-edge whose
    triple gains a vertex with a new ball is traced again and its old edges are dropped.
    ``pretraced`` = (rows, slots, triples, e, p, t, flags): traces of prior half-edges already done
    (by the caller; those half-edges must be queued). ``hints`` = (rows, slots, p (h, 3), t (h,)):
    the expected far end of some prior half-edges, used to bound their first trace segment.
    ``chunk``: trace a large frontier an eighth at a time (build: the two half-edges of one edge
    are seldom traced in one round, -18% traces); an update's frontier, mostly half-edges of new
    vertices next to known ones, is traced whole (fewer rounds, 3% more traces: 0.53 -> 0.50 s).
    """
    n = b.n
    # expected ends (_known_ends) on the CPU only: in a warp of CUDA threads the confirmed arcs
    # wait for the traced ones, and the table's serial inserts cost the host ~20 s at 1M balls
    # (an H200: 1M 117 s with them against 96 s without)
    # sized for the vertices expected: the prior ones (an update's, an insertion's) and a few more,
    # else 7 a visible ball (random sets have 6.0-6.2, proteins 6.6-6.8, the landing bed 5.8;
    # at 6.5 the 3dlb rows outgrew the tables once); more only cost the tables' growth
    expect = (len(prior[0]) * 17 // 16 + 1024 if prior is not None
              else 7 * int(np.count_nonzero(b.hidden_by < 0)))
    table = _VertexTable(n, triples=b.device == "cpu", expect=expect)
    edge_rec = []  # (triple a,b,c as traced, v, w, dir)
    closed = []
    open_free = []
    rounds = 0
    prior_ids = None
    if prior is not None:
        pq, pp, pt, pqueued = prior[:4]
        if len(prior) > 4:
            proot = prior[4]
        else:
            pq, proot, pp, pt = b.canonical(pq, pp, pt)
        # a vertex whose four systems are all ill-conditioned keeps its traced coordinates (as in
        # tracing itself) and root key 0
        prior_ids, _ = table.lookup_or_add(pq, np.maximum(proot, 0), pp, pt, np.zeros(len(pq), bool))
        table.queued[prior_ids] = pqueued
        if hints is not None:
            # expected ends by table row and slot; the quadruple of a row may be sorted
            # differently from the prior's (the same set), so slots are mapped by ball
            h_rows, h_slots, h_p, h_t = hints
            hint_p = np.zeros((len(table.t), 4, 3))
            hint_t = np.full((len(table.t), 4), 1.0e300)  # F64_INF: no hint
            ball = prior[0][h_rows, h_slots]
            trow = prior_ids[h_rows]
            tslot = np.argmax(table.quads[trow] == ball[:, None], axis=1)
            hint_p[trow, tslot] = h_p
            hint_t[trow, tslot] = h_t
        if kept_edges is not None:
            # edge_rec[0] holds the kept edges, even none (the drop of re-traced triples below)
            ke = np.asarray(kept_edges, dtype=np.int64).reshape(-1, 6).copy()
            ke[:, 3] = prior_ids[ke[:, 3]]
            ke[:, 4] = np.where(ke[:, 4] >= 0, prior_ids[np.maximum(ke[:, 4], 0)], -1)
            edge_rec.append(ke)
    nv_prior = len(table.t)  # rows below: the prior vertices (update, insert)
    hulls = _HullVertices()
    touched = np.zeros(0, dtype=np.int64)
    if first_new is not None and prior_ids is not None and len(prior_ids):
        # kept half-edges by triple key, for re-tracing triples that gain a vertex with a new ball
        pq4 = table.quads[prior_ids]
        he_key = np.stack([_triple_key(np.delete(pq4, s, axis=1), n) for s in range(4)], axis=1)
        he_order = np.argsort(he_key.ravel())
        he_sorted = he_key.ravel()[he_order]
        retraced = np.zeros(len(prior_ids) * 4, dtype=bool)
    # --- seed edge points -> vertices
    if len(seed_triples):
        m = len(seed_triples)
        e, p, t, f = b.trace(seed_triples, -np.ones(m, np.int64), seed_p, seed_t, np.ones(m))
        miss = e < 0
        # open trisectors (and ellipses through the far radius) that met nothing: try the other
        # direction
        again = np.nonzero(miss & ((f & (2 | 32)) != 0))[0]
        if len(again):
            e2, p2, t2, f2 = b.trace(
                seed_triples[again], -np.ones(len(again), np.int64), seed_p[again], seed_t[again],
                -np.ones(len(again)),
            )
            e[again], p[again], t[again], f[again] = e2, p2, t2, f2
            open_free.append(seed_triples[again[e2 < 0]])
        closed.append(seed_triples[miss & ((f & 4) != 0) & ((f & 32) == 0) & (e < 0)])
        if b.filter_hits:
            drop = _entered_hits(b, e, p, t, "entered_hits")
            if len(drop):
                e = e.copy()
                e[drop] = -1  # a seed from a non-empty start: no vertex (the seed pair stays a face)
        hulls.examine(b, table, b.add_hits(table, seed_triples, e, p, t, f)[2])
    if pretraced is not None and len(pretraced[0]):
        rows, slots, ptri, pe, pp2, pt2, pf = pretraced
        hulls.examine(b, table, _record_traces(b, table, edge_rec, prior_ids[rows], ptri, pe, pp2, pt2, pf))
    # --- frontier rounds; ``dirty`` marks the vertices that may have an untraced half-edge (all
    # new ones and those whose half-edges are re-opened), so a round does not scan the whole table
    nv_before = len(table.t)
    dirty = np.ones(max(2 * len(table.t), 1024), dtype=bool)
    far_done = False
    loops_checked = []
    while True:
        if len(dirty) < len(table.t):
            dirty = np.concatenate([dirty, np.ones(max(len(table.t), len(dirty)), dtype=bool)])
        if first_new is not None and prior_ids is not None and len(prior_ids):
            newv = np.arange(nv_before, len(table.t))
            nv_before = len(table.t)
            q4 = table.quads[newv]
            isnew = q4 >= first_new
            one = isnew.sum(axis=1) == 1
            if one.any():
                q1 = q4[one]
                sub = q1[~isnew[one]].reshape(-1, 3)
                tk = np.unique(_triple_key(sub, n))
                touched = np.union1d(touched, tk)
                lo_i = np.searchsorted(he_sorted, tk, side="left")
                hi_i = np.searchsorted(he_sorted, tk, side="right")
                sel = np.concatenate([he_order[a:c] for a, c in zip(lo_i, hi_i)]) if len(tk) else []
                sel = np.asarray(sel, dtype=np.int64)
                sel = sel[~retraced[sel]]
                retraced[sel] = True
                table.queued[prior_ids[sel // 4], sel % 4] = False
                dirty[prior_ids[sel // 4]] = True
        # every vertex with an untraced half-edge is dirty, so the frontier's size is the table's
        # count of untraced half-edges (one count, no gather)
        n_open = table.queued.size - np.count_nonzero(table.queued)
        if n_open == 0:
            if far_done:
                # vertex-less edges the seeds missed (and vertices found on the way)
                ids, far = _loop_pass(b, table, closed, open_free, seed_pairs, loops_checked)
                if len(far):
                    ids = np.concatenate([ids, _far_pass(b, table, edge_rec, open_free, extra=far)])
                elif len(ids) == 0:
                    break
            else:
                # the walk at infinity: vertices that no finite edge joins to the rest
                far_done = True
                ids = _far_pass(b, table, edge_rec, open_free)
            if len(dirty) < len(table.t):
                dirty = np.concatenate([dirty, np.ones(len(table.t), dtype=bool)])
            dirty[ids] = True
            continue
        rounds += 1
        _report_progress(b, rounds, len(table.t), t_start)
        cand = np.nonzero(dirty[: len(table.t)])[0]
        if chunk and n_open > CHUNK_MIN:
            # this round's eighth of the frontier: the dirty vertices of one hash class (only
            # their half-edges are gathered)
            cand = cand[((cand * 2654435761) >> 7) % CHUNK_K == (rounds % CHUNK_K)]
        open_he = ~table.queued[cand]
        busy = open_he.any(axis=1)
        dirty[cand[~busy]] = False
        rq, slot = np.nonzero(open_he[busy])
        vq = cand[busy][rq]
        if len(vq) == 0:
            continue
        table.queued[vq, slot] = True
        quads = _rows(table.quads, vq)
        keep = np.ones((len(vq), 4), dtype=bool)
        keep[np.arange(len(vq)), slot] = False
        triples = quads[keep].reshape(-1, 3)
        excl = np.take(quads.ravel(), 4 * np.arange(len(vq)) + slot)
        hp = ht = None
        if hints is not None:
            inr = vq < len(hint_t)
            hp = np.zeros((len(vq), 3))
            ht = np.full(len(vq), 1.0e300)
            hp[inr] = hint_p[vq[inr], slot[inr]]
            ht[inr] = hint_t[vq[inr], slot[inr]]
        (kw, ks), kp, kt, ve = _known_ends(b, table, vq, slot)
        if hints is None:
            hp, ht = kp, kt
        else:
            # an update's own hints (old ends, expected unbounded edges) first
            known = (ht >= 1.0e300) & (kt < 1.0e300)
            hp[known], ht[known] = kp[known], kt[known]
            ve[~known] = kw[~known] = -1
        e, p, t, f = b.trace(triples, excl, _rows(table.p, vq), table.t[vq], np.ones(len(vq)), hp, ht,
                             verify_end=ve)
        hulls.examine(b, table, _record_traces(b, table, edge_rec, vq, triples, e, p, t, f, known=(kw, ks)))
        if not b.filter_hits and len(table.t) > _RUNAWAY_PER_BALL * b.n + 4096:
            raise _Runaway()
    b.rounds = rounds
    # every vertex the tracing found must be an empty sphere, else _Runaway: a build restarts
    # keeping only empty spheres (a near-singular cut missed a root: two-radius lattices moved by
    # 1e-6, 21 of 104 vertices in one set; one pass over the vertices, ~2% of a build); an update
    # or insertion becomes a build (it checks only the vertices it traced anew, a few %: a vertex
    # kept to round-off -- four nearly collinear equal balls, a sphere of ~1e5 known to 2e-3, a
    # fifth ball on it to 1e-10 -- can be a start that a ball is already inside, and a 6^3
    # lattice moved by 1e-5 got 6 vertices that ball entered, one by 2.0)
    first = 0 if prior is None else nv_prior
    if not b.filter_hits and first < len(table.t):
        if b.entered(table.p[first:], table.t[first:], 1.0e-7).any():
            raise _Runaway()
    if len(touched):
        # old edges of re-traced triples are replaced by the traced ones (before the collinear
        # joins, which read the edges and merge the batches): edge_rec[0] is the kept
        # edges (insertion passes them; when there were none and nothing held its place, the first
        # traced batch was taken for them and an insertion that cut two closed ellipses lost the
        # new edges on them: vertices ending 3 edges, unlike build)
        ke = edge_rec[0]
        drop = np.isin(_triple_key(ke[:, :3], n), touched)
        edge_rec[0] = ke[~drop]
    if b.failed_closed:
        _close_collinear(b, table, edge_rec)
    return _assemble(b, table, seed_pairs, edge_rec, closed, open_free, t_start, sort=sort,
                     hulls=hulls.groups())


def _known_ends(b: _Builder, table: _VertexTable, vq: np.ndarray, slot: np.ndarray):
    """Expected ends of the half-edges (rows ``vq``, ``slot``) about to be traced: where exactly one
    other known vertex w holds the triple, its sphere and its left-out ball. The trace then
    certifies the arc up to w at once (``verify_end``: the one-piece hull test of an update, else
    one search segment up to w) and traces as usual only if a ball comes first (the result is the
    same either way; a 3dlb build's traces solve half as many balls). None for (nearly) degenerate
    starts and ends, whose arcs may end at other quadruples of one sphere, nor for big spheres
    (past 4 x (r_guess + r_max), the tracing's big pieces: under a bed resting on a plane the
    spheres are nearly flat and which way a ball enters is round-off).
    Returns ((row (m,), its slot (m,)), hint_p (m, 3), hint_t (m,) (1e300: none), verify_end
    (m,)); -1: none."""
    m = len(vq)
    kw = np.full(m, -1, dtype=np.int64)
    ks = np.full(m, -1, dtype=np.int64)
    hp = np.zeros((m, 3))
    ht = np.full(m, 1.0e300)  # F64_INF: no hint
    ve = np.full(m, -1, dtype=np.int64)
    if not table.triples:
        return (kw, ks), hp, ht, ve
    w, ws = table.other_ends(vq, slot, b.threads)
    deg = table.degenerate
    i = np.nonzero(w >= 0)[0]
    big = 4.0 * (b.r_guess + b.rmax)
    i = i[~deg[w[i]] & ~deg[vq[i]] & (table.t[w[i]] <= big) & (table.t[vq[i]] <= big)]
    if len(i):
        wi, si = w[i], ws[i]
        kw[i], ks[i] = wi, si
        hp[i] = _rows(table.p, wi)
        ht[i] = table.t[wi]
        ve[i] = np.take(table.quads.ravel(), 4 * wi + si)
    return (kw, ks), hp, ht, ve


def _close_collinear(b: _Builder, table: _VertexTable, edge_rec: list) -> None:
    """Join the vertices of (nearly) collinear triples of balls of different radii.

    Their trisector is a circle around the centres' line (exactly collinear: the kernels find no
    curve, ``make_trisector`` needs the centres' plane) or an ellipse so thin (sin of the triangle's
    angle ~1e-5) that its cuts lose the fourth ball's roots; a half-edge traced from a vertex on it
    met nothing, and was an unbounded edge (the closed curve has no such end) or no edge. Here the
    curve is taken as the circle around the line: the vertices on the triple are ordered by their
    angle about it, a lost half-edge runs from its vertex away from the left-out ball to the next
    vertex in that sense, and is kept if the sphere at the middle of that arc is empty (tangent to
    the nearest of the three balls; no ball enters it by more than 1e-7 x (r_max + |t|)) and the
    other end's half-edge on the triple was lost too or ends here. Otherwise it stays as it was.
    """
    F = np.unique(np.concatenate(b.failed_closed), axis=0)
    b.failed_closed = []
    c, r, n = b.c, b.r, b.n
    A, B, C = c[F[:, 0]], c[F[:, 1]], c[F[:, 2]]
    L2 = np.maximum(np.maximum(np.sum((B - A) ** 2, 1), np.sum((C - A) ** 2, 1)), np.sum((C - B) ** 2, 1))
    near = np.sum(np.cross(B - A, C - A) ** 2, axis=1) <= 1.0e-6 * L2 * L2
    F = F[near]
    if len(F) == 0 or len(table.t) == 0:
        return
    quads = table.quads
    # sorted indexes (no scan of the table or the edges per triple: a large two-radius lattice
    # has thousands of such triples)
    tkeys = np.stack([_triple_key(np.delete(quads, s, axis=1), n) for s in range(4)], axis=1).ravel()
    t_order = np.argsort(tkeys, kind="stable")
    t_sorted = tkeys[t_order]
    fkeys = _triple_key(F[:, :3], n)
    f_order = np.argsort(fkeys, kind="stable")
    F, fkeys = F[f_order], fkeys[f_order]
    er = np.concatenate(edge_rec) if edge_rec else np.zeros((0, 6), dtype=np.int64)
    erkeys = _triple_key(np.sort(er[:, :3], axis=1), n)
    e_order = np.argsort(erkeys, kind="stable")
    e_sorted = erkeys[e_order]

    def edge_rows(key):
        return e_order[np.searchsorted(e_sorted, key, "left"):np.searchsorted(e_sorted, key, "right")]

    cands, mid_p, mid_t = [], [], []  # candidate joins (tri, key, v, w) and their middle spheres
    keys, starts, counts = np.unique(fkeys, return_index=True, return_counts=True)
    for key, f0, fc in zip(keys, starts, counts, strict=True):
        tri = F[f0, :3]
        lo_, hi_ = np.searchsorted(t_sorted, key, "left"), np.searchsorted(t_sorted, key, "right")
        rows = np.unique(t_order[lo_:hi_] // 4)
        if len(rows) < 2:
            continue
        ct, rt = c[tri], r[tri]
        d2 = [np.sum((ct[i] - ct[j]) ** 2) for i, j in ((0, 1), (0, 2), (1, 2))]
        i, j = ((0, 1), (0, 2), (1, 2))[int(np.argmax(d2))]
        u = (ct[j] - ct[i]) / np.sqrt(max(d2))
        e1 = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u, e1)
        rel = table.p[rows] - ct[0]
        th = np.arctan2(rel @ e2, rel @ e1)
        axial = rel @ u
        rho = np.linalg.norm(rel - axial[:, None] * u, axis=1)
        mine = er[edge_rows(key)]
        for v in F[f0:f0 + fc, 3]:
            iv = int(np.nonzero(rows == v)[0][0]) if (rows == v).any() else -1
            if iv < 0:
                continue
            x = np.setdiff1d(quads[v], tri)
            if len(x) != 1:
                continue
            tau = -np.sin(th[iv]) * e1 + np.cos(th[iv]) * e2
            sgn = np.sign((table.p[v] - c[x[0]]) @ tau)
            if sgn == 0:
                continue
            off = np.mod(sgn * (th - th[iv]), 2.0 * np.pi)
            off[iv] = np.inf
            jw = int(np.argmin(off))
            if not np.isfinite(off[jw]) or off[jw] <= 1e-12:
                continue
            w = int(rows[jw])
            # the other end: its half-edge on this triple lost too, or ending here
            ends = mine[mine[:, 3] == w, 4]
            if ((ends >= 0) & (ends != v)).any():
                continue
            tm_ = th[iv] + 0.5 * sgn * off[jw]
            pm = ct[0] + 0.5 * (axial[iv] + axial[jw]) * u + 0.5 * (rho[iv] + rho[jw]) * (
                np.cos(tm_) * e1 + np.sin(tm_) * e2)
            tm = float(np.min(np.linalg.norm(ct - pm, axis=1) - rt))
            cands.append((tri, key, v, w))
            mid_p.append(pm)
            mid_t.append(tm)
    if not cands:
        return
    # the middle spheres' emptiness in one launch
    empty = ~b.entered(np.array(mid_p), np.array(mid_t), 1.0e-7)
    joined = [x for x, ok in zip(cands, empty, strict=True) if ok]
    if not joined:
        return
    out = [er]
    for tri, key, v, w in joined:
        cand = edge_rows(key)
        hit = cand[(er[cand, 3] == v) & (er[cand, 4] < 0)]
        if len(hit):
            er[hit, 4] = w
        else:
            out.append(np.array([[*np.sort(tri), v, w, 1]], dtype=er.dtype))
    b.work["collinear_joined"] = b.work.get("collinear_joined", 0) + len(joined)
    edge_rec[:] = [np.concatenate(out)]


def _report_progress(b: _Builder, rounds: int, nv: int, t_start: float) -> None:
    """One progress line for ``b.progress`` (see :func:`build`)."""
    if b.progress is None:
        return
    el = time.perf_counter() - t_start
    est = max(6.2 * int((b.hidden_by < 0).sum()), nv, 1)
    rate = nv / el if el > 0 else 0.0
    eta = (est - nv) / rate if rate > 0 else float("inf")
    b.progress(f"round {rounds}: {nv:,} vertices (~{100.0 * nv / est:.0f}% of ~{est:,.0f} expected), "
           f"{rate:,.0f} vertices/s, ETA ~{eta:.0f} s")


def _far_pass(b: _Builder, table: _VertexTable, edge_rec, open_free, extra=None) -> np.ndarray:
    """Walk the crossings of the far sphere (:func:`K.walk_far_arcs`) from those of the traced edges
    that reach infinity, and trace every crossing inwards. Adds the vertices met (returns the ids
    of the new ones) and the edges infinite at both ends (to ``open_free``). ``extra``: triples
    (m, 3) whose empty crossings start the walk too (:func:`_loop_pass`: a part of the far graph
    that no traced edge reaches)."""
    n = b.n
    er = [_masked(x, x[:, 4] < 0) for x in edge_rec if len(x)]
    er = np.concatenate(er) if er else np.zeros((0, 6), np.int64)
    free = [np.sort(x, axis=1) for x in open_free if len(x)]
    T = b.t_far
    tol = 1.0e-9 * b.grid.r_all
    d = b.device

    def points(tri, tol=tol):
        return b.far_points(tri, tol)

    if not len(er) and not free:
        # nothing traced reaches infinity: every seed met a closed edge or no third ball (balls
        # nearly inside others, whose nearest by gap is their container: 9 balls of the stress
        # regime near_hidden lost their one vertex and a face). The crossings of the far sphere
        # are joined by its arcs, so one found directly starts the walk; all of them are new
        # (traced inwards below)
        hull = _hull_crossings(b, points)
        if hull is None:
            if extra is None:
                return np.zeros(0, dtype=np.int64)
            hull = (np.zeros((0, 3), np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64))
        known = np.zeros(0, dtype=np.int64)
        rows_t, rows_p, rows_d, seen = hull
        front = np.arange(len(rows_t))
        kt = np.unique(rows_t, axis=0)
    else:
        start = np.unique(np.concatenate([np.sort(er[:, :3], axis=1)] + free), axis=0)
        key = _triple_key(start, n)
        P, _, dr, kind = points(start, -1.0)
        # crossings whose edge is traced already: a free edge has both; an edge (v, -1) traced with
        # parameter direction dir (along the sorted triple) ends at mu -> sign(dir) inf on an open
        # branch, and enters t > T at mu of sign -dir on an ellipse
        # crossing keys: triple key * 2 + side
        kparts = [np.repeat(_triple_key(x, n), 2) * 2 + np.tile([0, 1], len(x)) for x in free]
        if len(er):
            ek = _triple_key(er[:, :3], n)
            row = np.searchsorted(key, ek)
            is_open = kind[2 * row] == K.TRI_OPEN
            side = np.where(is_open, er[:, 5] > 0, er[:, 5] < 0).astype(np.int64)
            kparts.append(ek * 2 + side)
        known = np.unique(np.concatenate(kparts)) if kparts else np.zeros(0, np.int64)
        kk_arr = known // 2
        # the walk starts from the known crossings (empty: their edges were traced up to them); rows
        # of every crossing reached so far: (triples, points, inward directions), the known ones first
        i0 = 2 * np.searchsorted(key, kk_arr) + known % 2
        rows_t, rows_p, rows_d = start[i0 // 2], P[i0], dr[i0]
        seen = known  # sorted keys of the rows
        front = np.arange(len(known))
        kt = start[np.unique(np.searchsorted(key, kk_arr))] if len(kk_arr) else start[:0]
    if extra is not None and len(extra):
        et = np.unique(np.sort(extra, axis=1), axis=0)
        P, ok, dr, _ = points(et)
        idx = np.nonzero(ok)[0]
        keys = _triple_key(et[idx // 2], n) * 2 + idx % 2
        fresh = ~_in_sorted(seen, keys)
        idx, keys = idx[fresh], keys[fresh]
        front = np.concatenate([front, len(rows_t) + np.arange(len(idx))])
        rows_t = np.concatenate([rows_t, et[idx // 2]])
        rows_p = np.concatenate([rows_p, P[idx]])
        rows_d = np.concatenate([rows_d, dr[idx]])
        seen = np.union1d(seen, keys)
        kt = np.unique(np.concatenate([kt, et[idx // 2]]), axis=0)
    # (ridge pair, third ball) of every known crossing, sorted by pair: walk candidates
    pairs3 = np.concatenate([kt[:, [0, 1]], kt[:, [0, 2]], kt[:, [1, 2]]])
    thirds = np.concatenate([kt[:, 2], kt[:, 1], kt[:, 0]])
    pk = pairs3[:, 0] * n + pairs3[:, 1]
    o = np.argsort(pk, kind="stable")
    pk_sorted, pth_sorted = pk[o], thirds[o]
    while len(front):
        ft, fp = rows_t[front], rows_p[front]
        m = len(front)
        ox = wp.zeros(3 * m, dtype=int, device=d)
        op = wp.zeros(3 * m, dtype=wp.vec3d, device=d)
        # candidates: the third balls of the known crossings on the same far circle
        arc_pair = np.repeat(ft, 3, axis=0)
        arc_pair = np.take_along_axis(arc_pair, np.tile(np.array([[0, 1], [0, 2], [1, 2]]), (m, 1)), axis=1)
        ak = arc_pair[:, 0] * n + arc_pair[:, 1]
        lo_i = np.searchsorted(pk_sorted, ak, side="left")
        hi_i = np.searchsorted(pk_sorted, ak, side="right")
        cnt = hi_i - lo_i
        coff = np.zeros(3 * m + 1, dtype=np.int64)
        np.cumsum(cnt, out=coff[1:])
        cidx = np.zeros(1, np.int64)
        if coff[-1]:
            cidx = pth_sorted[np.repeat(lo_i - coff[:-1], cnt) + np.arange(coff[-1])]
        w_ft = wp.array(ft.astype(np.int32), dtype=wp.vec3i, device=d)
        w_fp = wp.array(fp, dtype=wp.vec3d, device=d)
        w_coff = wp.array(coff.astype(np.int32), dtype=int, device=d)
        w_cidx = wp.array(cidx.astype(np.int32), dtype=int, device=d)

        def walk(sl, w_ft=w_ft, w_fp=w_fp, w_coff=w_coff, w_cidx=w_cidx, ox=ox, op=op):
            a, z = sl.start, sl.stop
            _launch(K.walk_far_arcs, 3 * (z - a), [b.grid.struct, b.wc, b.wr, b.wactive, b.rmax, w_ft[a:z],
                                                   w_fp[a:z], T, w_coff[3 * a:3 * z + 1], w_cidx,
                                                   ox[3 * a:3 * z], op[3 * a:3 * z]], d)

        _map_parts(walk, m, b.threads, split_min=16)
        x = ox.numpy().astype(np.int64)
        good = x >= 0
        k = (np.arange(3 * m) % 3)[good]
        base = np.repeat(ft, 3, axis=0)[good]
        keep_cols = np.array([[0, 1], [0, 2], [1, 2]])[k]
        pair = np.take_along_axis(base, keep_cols, axis=1)
        nt = np.sort(np.column_stack([pair, x[good]]), axis=1)
        p1 = op.numpy()[good]
        front = np.zeros(0, dtype=np.int64)
        if not len(nt):
            break
        side = wp.zeros(len(nt), dtype=int, device=d)
        _launch(K.classify_far_side, len(nt), [b.wc, b.wr,
                                               wp.array(nt.astype(np.int32), dtype=wp.vec3i, device=d),
                                      wp.array(p1, dtype=wp.vec3d, device=d), side], d)
        nk = _triple_key(nt, n) * 2 + side.numpy()
        nk, first = np.unique(nk, return_index=True)
        fresh = ~_in_sorted(seen, nk)
        if not fresh.any():
            break
        nt, nk = nt[first[fresh]], nk[fresh]
        P, ok, dr, _ = points(nt)
        j = 2 * np.arange(len(nt)) + nk % 2
        # a round-off disagreement at a degenerate crossing (not ok): not walked further
        g = ok[j]
        front = len(rows_t) + np.arange(int(g.sum()))
        rows_t = np.concatenate([rows_t, nt[g]])
        rows_p = np.concatenate([rows_p, P[j[g]]])
        rows_d = np.concatenate([rows_d, dr[j[g]]])
        seen = np.union1d(seen, nk[g])
    b.work["far_crossings"] = len(rows_t)
    if len(rows_t) == len(known):
        return np.zeros(0, dtype=np.int64)
    # every crossing the walk reached beyond the known ones is traced inwards
    ft = rows_t[len(known):]
    e, p, t, f = b.trace(ft, -np.ones(len(ft), np.int64), rows_p[len(known):], np.full(len(ft), T),
                         rows_d[len(known):])
    # a crossing can be spurious: a ball tangent to the far sphere to round-off whose tangency
    # with the triple lies beyond the far radius covers the arc inwards at once (balls resting on
    # one plane and touching each other: their common tangent spheres are "at infinity"); the
    # trace, which assumes an empty start, then meets a sphere that ball is inside. Such a
    # crossing has no edge: its hit is dropped (it seeded a run-away of non-empty vertices)
    if (e >= 0).any():
        drop = _entered_hits(b, e, p, t, "far_spurious")
        if len(drop):
            keep = np.ones(len(ft), dtype=bool)
            keep[drop] = False
            ft, e, p, t, f = ft[keep], e[keep], p[keep], t[keep], f[keep]
    hit, _, ids, is_new = b.add_hits(table, ft, e, p, t, f)
    b.work["far_traced"] = len(ft)
    b.work["far_new_vertices"] = int(is_new.sum())
    open_free.append(ft[~hit & ((f & 8) == 0)])
    return np.unique(ids[is_new])


#: directions whose extreme balls are hull candidates for :func:`_hull_crossings` (the 6 axes,
#: the 8 diagonals and the 12 face diagonals of a cube)
_HULL_DIRS = np.array([v for v in np.ndindex(3, 3, 3) if v != (1, 1, 1)], dtype=float) - 1.0
_HULL_ALL = 40  # up to this many active balls every triple is a candidate


def _hull_crossings(b: _Builder, points):
    """Crossings of the far sphere found without a traced edge, for :func:`_far_pass`: the empty
    spheres of radius t_far tangent to three balls (an edge's end at infinity, on the hull of the
    balls). Candidates: every triple of active balls when there are at most ``_HULL_ALL`` (so
    none is missed), else the triples of the balls extreme along 26 directions (a hull facet's
    balls are extreme near its normal). Returns (triples (k, 3) sorted, points (k, 3), inward
    parameter directions (k,), sorted crossing keys (k,)), or None when no candidate is empty."""
    n = b.n
    ids = np.nonzero(b.hidden_by < 0)[0]
    if len(ids) < 3:
        return None
    if len(ids) > _HULL_ALL:
        u = _HULL_DIRS / np.linalg.norm(_HULL_DIRS, axis=1, keepdims=True)
        ext = np.argmax(b.c[ids] @ u.T + b.r[ids, None], axis=0)
        ids = np.unique(ids[ext])
        if len(ids) < 3:
            return None
    i, j, k = _combinations3(len(ids))
    tri = np.sort(np.column_stack([ids[i], ids[j], ids[k]]), axis=1)
    P, ok, dr, _ = points(tri)
    idx = np.nonzero(ok)[0]
    if not len(idx):
        return None
    keys = _triple_key(tri[idx // 2], n) * 2 + idx % 2  # distinct (distinct triples)
    o = np.argsort(keys)
    idx = idx[o]
    return tri[idx // 2], P[idx], dr[idx], keys[o]


def _merge_degenerate(table: _VertexTable, n: int, rref: float):
    """Group vertices that are the same empty sphere (centre and radius within ~1e-9 x (|t| +
    ``rref``, the largest ball radius)); returns the group id (a member row) per vertex."""
    V = len(table.t)
    gid = np.arange(V)
    cand = np.nonzero(table.degenerate)[0]
    if len(cand) == 0:
        return gid
    # include every vertex sharing a (rounded) sphere with a degenerate one. The length floor is
    # the balls' scale, not the largest sphere's: a far sphere of 1e4 x the extent once made the
    # tolerance ~1e-6 and merged two distinct vertices 2.5e-6 apart (random 100k set)
    tol = 1e-9 * (np.abs(table.t) + rref) + 1e-13 * np.abs(table.p).max(axis=1)
    scale = tol * 4.0 + 1e-300
    # only vertices whose rounded sphere's hash another vertex shares can share a rounded sphere
    kall = np.round(np.column_stack([table.p, table.t]) / scale[:, None]).astype(np.int64)
    hsh = kall[:, 0] * np.int64(-7046029254386353131)
    for j in (1, 2, 3):
        hsh = (hsh ^ kall[:, j]) * np.int64(-7046029254386353131)  # wraps: a hash, not a key
    o = np.argsort(hsh, kind="stable")
    eq = hsh[o][1:] == hsh[o][:-1]
    dup = np.zeros(V, dtype=bool)
    dup[1:] |= eq
    dup[:-1] |= eq
    sel = o[dup]
    if len(sel) == 0:
        return gid
    key = kall[sel]
    # group by exact rounded key
    order = np.lexsort(key.T[::-1])
    ks = key[order]
    first = np.ones(len(sel), dtype=bool)
    first[1:] = (ks[1:] != ks[:-1]).any(axis=1)
    rep = sel[order[first]]
    grp = np.cumsum(first) - 1
    gid[sel[order]] = rep[grp]
    return gid


def _join_groups(gid: np.ndarray, rows: np.ndarray, reps: np.ndarray) -> np.ndarray:
    """Group ids (a member row per row) with each row of ``rows`` joined to its ``reps`` row:
    connected components by label propagation (the smallest member row labels a group)."""
    lab = np.minimum(gid, np.arange(len(gid)))
    lab[gid] = np.minimum(lab[gid], np.arange(len(gid)))
    while True:
        old = lab.copy()
        np.minimum.at(lab, gid, lab)
        lab = lab[gid]
        m = np.minimum(lab[rows], lab[reps])
        np.minimum.at(lab, rows, m)
        np.minimum.at(lab, reps, m)
        lab = lab[lab]
        if np.array_equal(lab, old):
            return lab


def _assemble(b, table, seed_pairs, edge_rec, closed, open_free, t_start, sort=True, hulls=None) -> Diagram:
    """The diagram from the traced table. With ``sort=False`` (when :func:`_unpermute` follows,
    which sorts and deduplicates anyway) vertices stay in table order and duplicate edges remain.
    ``hulls``: :meth:`_HullVertices.groups`."""
    n = b.n
    gid = _merge_degenerate(table, n, max(b.rmax, 1e-3 * b.grid.spacing))
    if hulls is not None:  # rows of one hull vertex's generator set (_HullVertices) are one vertex
        gid = _join_groups(gid, *hulls[0])
    if (gid == np.arange(len(gid))).all():
        reps, vid = gid, gid
    else:
        reps, vid = np.unique(gid, return_inverse=True)
    V = len(reps)
    # generators of each merged vertex
    gv = np.repeat(vid, 4)
    gb = table.quads.ravel()
    if hulls is not None:  # every generator of the hull vertices (_HullVertices)
        gv = np.concatenate([gv, vid[hulls[1][0]]])
        gb = np.concatenate([gb, hulls[1][1]])
    if hulls is None and V == len(gid):
        gv_u, gb_u = gv, gb  # no merge: rows already distinct, each quadruple sorted
    else:
        key = _unique_sorted(gv * max(n, 1) + gb)
        gv_u = key // max(n, 1)
        gb_u = key % max(n, 1)
    deg = np.bincount(gv_u, minlength=V)
    goff = np.zeros(V + 1, dtype=np.int64)
    np.cumsum(deg, out=goff[1:])
    if V and deg.max() > 4:
        vb = gb_u[goff[:-1, None] + np.arange(4)[None, :]]
    else:
        vb = gb_u.reshape(V, 4) if V else np.zeros((0, 4), dtype=np.int64)
    vp = _rows(table.p, reps)
    vt = table.t[reps]
    if sort:
        # vertex order: by quadruple then radius (Voronota's layout)
        order = _vertex_order(vb, vt, n, vp)
        newid = np.empty(V, dtype=np.int64)
        newid[order] = np.arange(V)
        vb, vp, vt, deg = _rows(vb, order), _rows(vp, order), vt[order], deg[order]
        # regroup generator CSR in the new order (four generators each: the sorted rows)
        if V and deg.max() > 4:
            gvn = newid[gv_u]
            gb_s = gb_u[np.argsort(gvn * max(n, 1) + gb_u)]
        else:
            gb_s = vb.ravel()
        goff = np.zeros(V + 1, dtype=np.int64)
        np.cumsum(deg, out=goff[1:])
    else:
        newid = np.arange(V)
        gb_s = gb_u  # already grouped by vertex, balls ascending
    # edges
    if edge_rec:
        er = np.concatenate(edge_rec)
        # the direction is along the parameter of the trisector of the *sorted* triple, which
        # is the orientation the kernels use for the traced (sorted) triple as well
        tri = er[:, :3]
        v0 = newid[vid[er[:, 3]]]
        w = er[:, 4]
        dr = er[:, 5]
        v1 = np.where(w >= 0, newid[vid[np.maximum(w, 0)]], -1)
        # an arc from a degenerate vertex back to it joins two quadruples of one empty sphere
        # (zero length): not an edge, whichever quadruple it was traced from
        nondeg = ~((v0 == v1) & (w >= 0) & (table.degenerate[er[:, 3]] | (deg[v0] > 4)))
        sw = (v1 >= 0) & (v1 < v0)
        lo = np.where(sw, v1, v0)
        hi = np.where(sw, v0, v1)
        dr = np.where(sw, -dr, dr)
        if not sort:
            # unsorted (see the docstring): no packed copy of the edge rows
            if not nondeg.all():
                tri, lo, hi, dr = tri[nondeg], lo[nondeg], hi[nondeg], dr[nondeg]
            edge_balls, edge_vertices, edge_dirs = tri, np.column_stack([lo, hi]), dr.astype(np.float64)
        else:
            er[:, 3], er[:, 4], er[:, 5] = lo, hi, dr  # er is a fresh array: reuse it as the edge rows
            ek = er if nondeg.all() else _masked(er, nondeg)
            if len(ek):
                # ordered and deduplicated (by triple and ends) with one gather of the rows
                o = _edge_order(ek[:, :3], ek[:, 3], ek[:, 4], n, V)
                first = np.ones(len(ek), dtype=bool)
                if n < 2_000_000:
                    # a row can repeat only its predecessor of the same triple (one packed key),
                    # and such pairs are few: their ends are compared
                    tk = ((ek[:, 0] * n + ek[:, 1]) * n + ek[:, 2])[o]
                    i = np.nonzero(tk[1:] == tk[:-1])[0] + 1
                    if len(i):
                        a, c2 = o[i], o[i - 1]
                        first[i] = (ek[a, 3] != ek[c2, 3]) | (ek[a, 4] != ek[c2, 4])
                else:  # (the packed key overflows: the five key columns one by one)
                    first[1:] = False
                    for k in range(5):
                        col = ek[o, k]
                        first[1:] |= col[1:] != col[:-1]
                ek = _rows(ek, o[first])
            else:
                ek = np.zeros((0, 6), dtype=np.int64)
            edge_balls, edge_vertices, edge_dirs = ek[:, :3], ek[:, 3:5], ek[:, 5].astype(np.float64)
    else:
        edge_balls = np.zeros((0, 3), dtype=np.int64)
        edge_vertices = np.zeros((0, 2), dtype=np.int64)
        edge_dirs = np.zeros(0)
    of = [x for x in open_free if len(x)]
    if of:
        ofe = np.unique(np.sort(np.concatenate(of), axis=1), axis=0)
        if sort and n < 2_000_000:
            # among the others (sorted by triple, then ends), as :func:`_unpermute` orders them:
            # each before the edges of its triple (its ends, -1, come first); few, so inserted
            tk = (edge_balls[:, 0] * n + edge_balls[:, 1]) * n + edge_balls[:, 2]
            at = np.searchsorted(tk, (ofe[:, 0] * n + ofe[:, 1]) * n + ofe[:, 2], side="left")
            # np.insert at the (ascending) positions ``at``, one placement for the three arrays
            new = at + np.arange(len(at))
            old_rows = np.ones(len(tk) + len(at), dtype=bool)
            old_rows[new] = False
            eb = np.empty((len(old_rows), 3), dtype=edge_balls.dtype)
            eb[old_rows], eb[new] = edge_balls, ofe
            ev = np.full((len(old_rows), 2), -1, dtype=edge_vertices.dtype)
            ev[old_rows] = edge_vertices
            ed = np.ones(len(old_rows))
            ed[old_rows] = edge_dirs
            edge_balls, edge_vertices, edge_dirs = eb, ev, ed
        else:
            edge_balls = np.concatenate([edge_balls, ofe])
            edge_vertices = np.concatenate([edge_vertices, -np.ones((len(ofe), 2), dtype=np.int64)])
            edge_dirs = np.concatenate([edge_dirs, np.ones(len(ofe))])
            if sort:
                eo = _edge_order(edge_balls, edge_vertices[:, 0], edge_vertices[:, 1], n, V)
                edge_balls, edge_vertices, edge_dirs = edge_balls[eo], edge_vertices[eo], edge_dirs[eo]
    cl = [x for x in closed if len(x)]
    closed_edges = (
        np.unique(np.sort(np.concatenate(cl), axis=1), axis=0) if cl else np.zeros((0, 3), dtype=np.int64)
    )
    # neighbours
    sp = seed_pairs.reshape(-1, 2)
    pairs = [(sp[:, 0], sp[:, 1])]
    if V:
        # all pairs of each vertex's generator set
        cnt = deg
        for a in range(int(cnt.max())):
            for c2 in range(a + 1, int(cnt.max())):
                m = cnt > c2
                pairs.append((gb_s[goff[:-1][m] + a], gb_s[goff[:-1][m] + c2]))
    # an edge with a vertex adds no pair its vertex lacks: only vertex-less edges count
    for arr in (edge_balls[(edge_vertices < 0).all(axis=1)], closed_edges):
        if len(arr):
            pairs += [(arr[:, 0], arr[:, 1]), (arr[:, 0], arr[:, 2]), (arr[:, 1], arr[:, 2])]
    pairs.append(_edgeless_faces(b, sp, gb_s))
    noff, nidx = _pairs_to_csr(n, pairs)
    d = Diagram(
        centers=b.c,
        radii=b.r,
        hidden_by=b.hidden_by,
        vertex_balls=vb.astype(np.int64),
        vertex_centers=vp,
        vertex_radii=vt,
        vertex_degree=deg.astype(np.int64),
        vertex_gen_offsets=goff,
        vertex_gen_indices=gb_s.astype(np.int64),
        edge_balls=edge_balls.astype(np.int64),
        edge_vertices=edge_vertices.astype(np.int64),
        edge_dirs=edge_dirs,
        closed_edges=closed_edges.astype(np.int64),
        neighbor_offsets=noff,
        neighbor_indices=nidx,
        seconds=time.perf_counter() - t_start,
        device=b.device,
        threads=b.threads,
    )
    d.stats = {"rounds": getattr(b, "rounds", 0), **b.work}
    return d


# the remaining helpers (edge geometry, update) live in _voronoi_geom to keep this module short
from ._voronoi_geom import _edge_bezier, _edge_curves, _edge_points_at_radius  # noqa: E402


def _edgeless_faces(b: _Builder, seed_pairs: np.ndarray, vertex_balls: np.ndarray) -> tuple:
    """Faces with no edge of balls whose cell has no vertex, beyond the seeds' pairs.

    A face with no edge (within the far radius) is a whole bisector sheet, so it holds the point
    of the segment between the two centres where their distances are equal: the sphere there is
    empty. Seeds find only each ball's nearest-gap face; along a (nearly) collinear row of balls
    the face to the neighbour on the other side has no edge either and no seed reaches it (balls
    at x = 0, 1, 3, 4: face (1, 2)). For each visible ball without a vertex, the nearest-gap ball
    on the side away from its seed neighbour is tested that way."""
    n = b.n
    has = np.zeros(n, dtype=bool)
    has[vertex_balls] = True
    nb = np.full(n, -1, dtype=np.int64)
    nb[seed_pairs[:, 0]] = seed_pairs[:, 1]
    ids = np.nonzero(~has & (b.hidden_by < 0) & (nb >= 0))[0]
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    if len(ids) == 0:
        return empty
    d = b.device
    away = b.c[ids] - b.c[nb[ids]]
    out = wp.zeros(len(ids), dtype=int, device=d)
    _launch_parts(K.find_nearest_beyond, len(ids), b.common() + [
        wp.array(ids.astype(np.int32), dtype=int, device=d), wp.array(away, dtype=wp.vec3d, device=d), out],
        (6, 7, 8), d, b.threads)
    k = out.numpy().astype(np.int64)
    i = ids[k >= 0]
    k = k[k >= 0]
    if len(i) == 0:
        return empty
    u = b.c[k] - b.c[i]
    dist = np.linalg.norm(u, axis=1)
    gap = dist - b.r[i] - b.r[k]
    p = b.c[i] + ((b.r[i] + 0.5 * gap) / np.maximum(dist, 1e-300))[:, None] * u
    ok = ~b.entered(p, 0.5 * gap, 1.0e-12)
    return i[ok], k[ok]


def _half_edges(d: Diagram) -> np.ndarray:
    """(V, 4) far vertex of each half-edge (vertex, left-out slot): -1 unbounded, -2 none known."""
    V = len(d.vertex_radii)
    he = np.full((V, 4), -2, dtype=np.int64)
    if V == 0 or len(d.edge_balls) == 0:
        return he
    for end in (0, 1):
        v = d.edge_vertices[:, end]
        w = d.edge_vertices[:, 1 - end]
        ok = v >= 0
        vb = d.vertex_balls[v[ok]]
        inT = (vb[:, :, None] == d.edge_balls[ok][:, None, :]).any(axis=2)
        slot = np.argmin(inT, axis=1)
        he[v[ok], slot] = w[ok]
    return he


def insert(d: Diagram, new_centers, new_radii) -> Diagram:
    """The diagram with balls added (indices ``n .. n + m - 1``), repaired locally.

    Vertices whose empty sphere a new ball enters are removed; the kept vertices seed the tracing,
    which re-traces only the half-edges that lost their far vertex, went to infinity, or lie on a
    triple that gains a vertex with a new ball; the new balls get seeds of their own. Equal to
    ``build`` of the union (tested).
    """
    nc, nr = validate_balls(new_centers, new_radii, source="insert")
    t_start = time.perf_counter()
    c = np.concatenate([d.centers, nc])
    r = np.concatenate([d.radii, nr])
    n0 = d.num_balls
    if len(nr) == 0:
        return d
    out = _in_frame(c, r, t_start, lambda o, s: insert(_to_frame(d, o, s), (nc - o) / s, nr / s))
    if out is not None:
        return out
    if n0 == 0 or len(d.vertex_radii) == 0 or (d.vertex_degree > 4).any():
        return build(c, r, device=d.device, threads=d.threads)
    b = _Builder(c, r, d.device, threads=d.threads)
    hid = b.hidden_by >= 0
    removed = b.entered(d.vertex_centers, d.vertex_radii, 1.0e-12, first_new=n0) | hid[d.vertex_balls].any(axis=1)
    kept = ~removed
    he = _half_edges(d)
    far_ok = np.where(he >= 0, kept[np.maximum(he, 0)], False)
    queued = far_ok[kept]
    newid = np.cumsum(kept) - 1
    # edges with both ends kept stay (unless their triple is re-traced)
    ev = d.edge_vertices
    both = (ev[:, 0] >= 0) & (ev[:, 1] >= 0)
    keep_e = both & kept[np.maximum(ev[:, 0], 0)] & kept[np.maximum(ev[:, 1], 0)]
    kept_edges = np.column_stack(
        [d.edge_balls[keep_e], newid[ev[keep_e, 0]], newid[ev[keep_e, 1]], d.edge_dirs[keep_e].astype(np.int64)]
    )
    # seeds: new balls, balls of vertex-less edges, old balls left without a kept vertex
    has_v = np.zeros(len(r), dtype=bool)
    has_v[d.vertex_balls[kept].ravel()] = True
    vl = np.concatenate([d.closed_edges.ravel(), d.edge_balls[(ev[:, 0] < 0) & (ev[:, 1] < 0)].ravel()])
    seed_mask = ~has_v
    seed_mask[vl.astype(np.int64)] = True
    seed_mask[n0:] = True
    seed_mask &= ~hid
    seed_pairs, st, sp, stt = b.seeds(np.nonzero(seed_mask)[0])
    prior = (d.vertex_balls[kept], d.vertex_centers[kept], d.vertex_radii[kept], queued)
    try:
        return _trace_all(b, seed_pairs, st, sp, stt, prior, t_start, kept_edges=kept_edges, first_new=n0)
    except _Runaway:
        return build(c, r, device=d.device, threads=d.threads)  # (see build)


def _update(d: Diagram, new_centers, new_radii) -> Diagram:
    """Diagram of moved balls, exactly that of ``build``.

    1. Every old vertex is re-solved at the new positions (the root nearest the old sphere moved
       with its generators) and kept if it is still a tangent sphere and still empty.
    2. Every old edge between two kept vertices is traced from one end with the other as the
       expected end (one certified search segment). If the trace meets the other end's fourth
       ball there, the edge is unchanged: both half-edges are done, the vertex met is known.
       Otherwise the trace is an ordinary one (its hit is a new vertex or another known one).
    3. Every other half-edge (of a failed edge, to infinity, of a vertex met anew) is traced as in
       ``build`` (an old edge to infinity with the tail test from its first climbing segment on,
       ``early_tail`` in ``trace_edge``); every ball is seeded as in a build (seeds find the
       vertex-less closed and infinite edges), except that a seed on the triple of a confirmed edge is not traced, and
       the walk at infinity runs.
    """
    nc = np.asarray(new_centers)
    if nc.shape != d.centers.shape:
        raise ValueError(f"update: new_centers has shape {nc.shape}, the diagram has {d.centers.shape}")
    r = d.radii if new_radii is None else new_radii
    c, r = validate_balls(new_centers, r, source="update")
    t_start = time.perf_counter()
    out = _in_frame(c, r, t_start, lambda o, s: _update(_to_frame(d, o, s), (c - o) / s, r / s))
    if out is not None:
        return out
    # degenerate vertices (five or more balls on one empty sphere): which of their quadruples the
    # tracing reaches, and so their zero-length arcs and edges, depends on the order of the work;
    # update equals build there only by being one (before, and when the new diagram has one). A
    # motion that leaves few old vertices is a build too, a cheaper one (_mostly_changed)
    if len(d.vertex_radii) == 0 or (d.vertex_degree > 4).any() or _mostly_changed(d, c, r):
        return build(c, r, device=d.device, threads=d.threads)
    n = len(r)
    # large sets: work on the balls in grid order (cache locality, as build; 100k: 10.6 -> 10.0 s),
    # report in the caller's order; below that the permutation costs more than it saves
    perm = _spatial_order(c) if n >= _UPDATE_PERM_MIN else np.arange(n)
    try:
        out = _update_permuted(d, c, r, perm, t_start)
    except _Runaway:
        return build(c, r, device=d.device, threads=d.threads)  # (see build)
    if (out.vertex_degree > 4).any() or _near_twins(out):
        return build(c, r, device=d.device, threads=d.threads)
    out.threads = d.threads
    out.seconds = time.perf_counter() - t_start
    return out


def _near_twins(d: Diagram) -> bool:
    """Two vertices of one quadruple within 1e-5 x (|t| + r_max) of each other: one sphere that
    round-off split (four nearly collinear equal balls, a sphere of ~1e5 near the far radius, a
    traced copy 1.2e-6 away from the kept one), which a build reports once; ``update`` builds
    (a true near-double root that close costs only that build)."""
    vb = d.vertex_balls
    if len(vb) < 2:
        return False
    same = (vb[1:] == vb[:-1]).all(axis=1)
    if not same.any():
        return False
    i = np.nonzero(same)[0]
    tol = 1.0e-5 * (np.abs(d.vertex_radii[i]) + float(d.radii.max()))
    gap = np.abs(d.vertex_radii[i + 1] - d.vertex_radii[i]) + np.linalg.norm(
        d.vertex_centers[i + 1] - d.vertex_centers[i], axis=1)
    return bool((gap <= tol).any())


def _update_permuted(d: Diagram, c, r, perm, t_start) -> Diagram:
    """:func:`_update_sorted` on the balls in the order ``perm``, reported in the caller's order."""
    n = len(r)
    if (perm == np.arange(n)).all():
        out = _update_sorted(d, c, r, d.device, d.threads, t_start, sort=True)
    else:
        inv = np.empty(n, dtype=np.int64)
        inv[perm] = np.arange(n)
        old = SimpleNamespace(centers=d.centers[perm], vertex_balls=np.sort(inv[d.vertex_balls], axis=1),
                              vertex_centers=d.vertex_centers, vertex_radii=d.vertex_radii,
                              edge_balls=np.sort(inv[d.edge_balls], axis=1), edge_vertices=d.edge_vertices)
        out = _unpermute(_update_sorted(old, c[perm], r[perm], d.device, d.threads, t_start, sort=False, rank=perm),
                         perm, c, r)
    return out


def _mostly_changed(d: Diagram, c: np.ndarray, r: np.ndarray, keep_min: float = 0.2) -> bool:
    """True when the motion will leave less than ``keep_min`` of the old vertices, so that
    ``update`` would cost more than a build (it re-solves and verifies first): fewer than that
    share of vertices has its generators moved together to within 0.3 x (|t| + their smallest
    radius). A landing granular bed (balls 1-3 radii apart from step to step) keeps ~4% of its
    vertices, and there update took 1.55 s against 1.45 s for build at 10k (one thread); a
    falling column keeps ~85%. Only the cost depends on it: both ways give the same diagram."""
    # a cost estimate only: a stride sample of ~8k vertices is enough
    step = max(len(d.vertex_radii) // 8192, 1)
    q = d.vertex_balls[::step]
    dc = (c - d.centers)[q]
    rel = np.linalg.norm(dc - dc.mean(axis=1, keepdims=True), axis=2).max(axis=1)
    scale = np.abs(d.vertex_radii[::step]) + r[q].min(axis=1)
    return bool(np.count_nonzero(rel <= 0.3 * scale) < keep_min * len(q))


def _in_sorted(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Mask of ``keys`` found in ``sorted_keys`` (ascending): one search, cheaper than np.isin,
    which sorts both."""
    if len(sorted_keys) == 0:
        return np.zeros(len(keys), dtype=bool)
    i = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    return sorted_keys[i] == keys


def _left_out(quads: np.ndarray, triples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ball of each quadruple (m, 4) that its edge's triple (m, 3) leaves out, and its slot."""
    x = quads.sum(axis=1) - triples.sum(axis=1)
    return x, np.argmax(quads == x[:, None], axis=1)


def _update_sorted(d, c, r, device, threads, t_start, sort, rank=None):
    """:func:`_update` on balls in the order of ``c`` (``d``: the old diagram's vertex and edge
    arrays in that order; ``rank``: the caller's index of each ball, see :class:`_Builder`)."""
    n = len(r)
    b = _Builder(c, r, device, threads=threads, rank=rank)
    hid = b.hidden_by >= 0
    vis = ~hid[d.vertex_balls].any(axis=1)
    quads = _masked(d.vertex_balls, vis)
    # 1. re-solve each old vertex: the root nearest the old sphere moved with its generators (a
    # common translation moves it exactly; a jump of up to the triple's scale is allowed, the
    # emptiness test rejects what is no longer a vertex)
    moved = np.take(c - d.centers, quads, axis=0).mean(axis=1)
    pq, proot, pp, pt = b.canonical(quads, _masked(d.vertex_centers, vis) + moved, d.vertex_radii[vis],
                                    jump_tol=1.0)
    # two old vertices of one quadruple (its two tangent spheres) must not re-solve to the same
    # root: then neither is trusted (both are found again by tracing from their neighbours)
    hi, lo = _vertex_key(pq, np.maximum(proot, 0), max(n, 1))
    o = _vertex_key_order(hi, lo, n)
    same = (hi[o][1:] == hi[o][:-1]) & (lo[o][1:] == lo[o][:-1])
    dup = np.zeros(len(pq), dtype=bool)
    dup[o[1:][same]] = True
    dup[o[:-1][same]] = True
    # a sphere the motion took past the far radius is at infinity now, as in a build (the huge
    # spheres under a bed resting on a plane swing by ~1e5 x the motion). Emptiness to 1e-13 x
    # (r_max + |t|): at 1e-12 a sphere of 1.27e5 that a ball entered by 1.25e-7 was kept, which a
    # build drops (the same work on random 10k and 3dlb)
    ok = ~b.entered(pp, pt, 1.0e-13) & (proot >= 0) & ~dup & (pt <= b.t_far)
    # prior index of each old vertex row (-1: not kept)
    pos = np.full(len(d.vertex_radii), -1, dtype=np.int64)
    pos[np.nonzero(vis)[0][ok]] = np.arange(int(ok.sum()))
    kq, kp, kt, kroot = _masked(pq, ok), _masked(pp, ok), pt[ok], proot[ok]
    # 2. old edges between two kept vertices: one trace each, from v towards the expected end w
    ev = d.edge_vertices
    fin = (ev[:, 0] >= 0) & (ev[:, 1] >= 0) & (ev[:, 0] != ev[:, 1])
    fin[fin] = (pos[ev[fin, 0]] >= 0) & (pos[ev[fin, 1]] >= 0)
    ei = np.nonzero(fin)[0]
    tri = _rows(d.edge_balls, ei)
    vi, wi = pos[ev[ei, 0]], pos[ev[ei, 1]]
    # the ball left out at each end and its slot
    xa, sv = _left_out(_rows(kq, vi), tri)
    xb, sw = _left_out(_rows(kq, wi), tri)
    e, p, t, f = b.trace(tri, xa, _rows(kp, vi), kt[vi], np.ones(len(ei)), _rows(kp, wi), kt[wi],
                         verify_end=xb)
    # confirmed in the kernel (flag 64), or traced in full and arrived at w all the same
    same_end = (f & 64) != 0
    full = ~same_end & (e == xb) & ((f & 33) == 0)
    scale = 1.0 + np.abs(kt[wi[full]]) + np.linalg.norm(kp[wi[full]] - kp[vi[full]], axis=1)
    miss = np.linalg.norm(p[full] - kp[wi[full]], axis=1) + np.abs(t[full] - kt[wi[full]])
    same_end[full] = miss <= 1.0e-7 * scale
    queued = np.zeros((len(kt), 4), dtype=bool)
    queued[vi, sv] = True  # traced here, passed or not
    queued[wi[same_end], sw[same_end]] = True
    tri_same = _masked(tri, same_end)
    kept = np.column_stack([tri_same, vi[same_end], wi[same_end], np.where((f[same_end] & 16) != 0, -1, 1)])
    bad = ~same_end
    pretraced = (vi[bad], sv[bad], tri[bad], e[bad], p[bad], t[bad], f[bad])
    # seeds of every ball, as in a build (they are what finds vertex-less closed and infinite
    # edges); a seed on the triple of a confirmed edge would only find known vertices: not traced
    seed_pairs, st, sp, stt = b.seeds()
    need = ~_in_sorted(np.sort(_triple_key(tri_same, n)), _triple_key(st, n))
    st, sp, stt = _masked(st, need), _masked(sp, need), stt[need]
    # 3. the rest is traced; the other half-edge of a failed edge has the old end as a hint, and
    # an old edge to infinity from a kept vertex is expected to be one again (hint t = -inf: its
    # trace tests the tail to infinity from its first climbing segment on, not from 2 x the extent)
    hints = (wi[bad], sw[bad], kp[vi[bad]], kt[vi[bad]])
    inf_e = np.nonzero((ev[:, 0] >= 0) & (ev[:, 1] < 0))[0]
    inf_e = inf_e[pos[ev[inf_e, 0]] >= 0]
    if len(inf_e):
        ui = pos[ev[inf_e, 0]]
        _, us = _left_out(kq[ui], d.edge_balls[inf_e])
        hints = (np.concatenate([hints[0], ui]), np.concatenate([hints[1], us]),
                 np.concatenate([hints[2], np.zeros((len(ui), 3))]),
                 np.concatenate([hints[3], np.full(len(ui), -1.0e300)]))
    return _trace_all(b, seed_pairs, st, sp, stt, (kq, kp, kt, queued, kroot), t_start, kept_edges=kept,
                      pretraced=pretraced, hints=hints, sort=sort, chunk=False)
