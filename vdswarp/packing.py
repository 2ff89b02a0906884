"""Sphere packing into a box, a z-axis cylinder or a closed triangle mesh, guided by the Voronoi
diagram of balls (thesis section 6.1, chapter 7.1).

Placement is fixed: a box occupies [0, LX] x [0, LY] x [0, LZ]; a cylinder has the z axis as its
axis, its base at z = 0 and its top at z = H; a mesh keeps its own coordinates (times ``scale``).
Every accepted ball lies inside the container and overlaps no other ball (to 1e-11 of the container
size), with rmin <= radius <= rmax; scaffolding generators are never counted.

Algorithms (``algorithm=``):

- ``"V"`` (thesis Algorithms 6.1.1/6.1.2): each iteration builds the diagram of the scaffolding and
  the packed balls; candidates are its vertices (empty spheres tangent to four generators), largest
  void first. Each vertex is first moved the least into the region where a ball of radius r
  (different radii: rmin) fits the box or cylinder walls -- in a slab exactly 2r thick, or one
  thinner than 2 rmax, almost no vertex lies where a ball fits (box 40 x 8 x 8, rmin 3.9, rmax 4:
  1 ball before the move, 5 after). Equal radii: a moved vertex whose empty sphere holds a ball of
  radius r; different radii: the ball of radius min(empty radius, wall clearance, rmax) >= rmin at
  the moved vertex. In a cylinder at most 4 rmin wide the centres touching one ball and the wall
  are candidates too. Largest void first still leaves gaps in narrow cylinders (D = 2r, H = 20 D:
  15 balls, the default 20).
- ``"VE"``: vertices plus the exact points of Voronoi edges where the empty sphere has the wanted
  radius (r, or rmax and rmin), so the new ball touches three balls (the thesis sampled Bezier points).
- ``"dense"`` (default): tightest fit instead of largest void.
  Equal radii: sequential *lowest-first* deposition -- the candidate with the smallest (z, y, x) is
  accepted first. Candidates are the exact spheres of radius r tangent to three objects among balls,
  planes and the cylinder wall: for three balls they are exactly the points of Voronoi edges where
  the empty sphere has radius r (``Diagram.edge_points_at_radius``; a test cross-checks the two).
  They are generated locally around each new ball (its neighbours within 4r), kept in a heap and
  re-validated when popped, so one insertion costs O(neighbours^2), not a rebuild. In a cylinder
  with D <= 4r a ball may touch only the ball below and the wall (D = 2r: a stack on the axis), so
  the lowest such centre, across the axis, is a candidate too (``_cylinder_over_ball``).
  Lowest-first builds hexagonal rows, which in a box a small exact multiple of 2r hold fewer balls
  than the simple cubic lattice (12 x 12 x 4, r = 2: 8 against 9). Where the lattice alone holds at
  least as many as the lowest-first run, lowest-first is run again from the lattice (filling any
  room left) and the packing with more balls is kept (ties: the plain run). Large boxes never pay
  for the second run (60-cube, r = 3: lattice 1000 < 1169).
  Different radii: largest-first, with exact wall-tangent spheres added to the Voronoi candidates:
  sphere tangent to a plane and the three balls of a Voronoi edge, two planes and the two balls of a
  face, three planes and a ball (linear in (x, y, z, t, |x|^2 - t^2), one quadratic), and to the
  cylinder wall and three objects (thesis eq. 3.3-3.11 in another form: a root of the residual
  ``R - t - rho(x(t))`` in t, bracketed and bisected to round-off). Mesh walls: spheres tangent to
  the wall and to the balls of a Voronoi vertex or edge of scaffolding + balls. Each scaffold
  generator (a surface point) is replaced by the plane of its face, then moved to the tangent plane
  at the closest mesh point to the sphere's contact (``wp.Mesh`` queries), and the four rows are
  solved exactly after each move (``_mesh_wall_tangent``): vertices give spheres tangent to the wall
  and up to three balls, edges with a scaffold point the radius-rmin spheres tangent to the wall and
  one or two balls. Where the contact stays inside a face the sphere touches the mesh exactly
  (float32 mesh queries: to ~1e-6 of the size, inside the validity margin). ``mesh_push=True`` adds
  the older ProtoSphere-like push (no gain in coverage, 1.3-1.7x the time).
  Where the first, inscribed ball touches two opposite walls (a slab, a narrow or flat cylinder)
  no sphere tangent to it and three other objects exists; the first iteration therefore also
  takes the spheres touching the walls only (``_container_spheres``), and a cylinder adds spheres
  on its axis touching two objects (the wall touches them all round), rings beside axis stacks
  (two balls + wall + a meridian plane) and spheres at mid-height touching floor, top, wall and a
  ball. Radii are raised to rmin exactly where the fit reaches rmin only to round-off.
  Batched: per iteration all candidates are fitted, and a maximal set of non-conflicting ones within
  ``batch_ratio`` of the largest is accepted at once; the diagram is updated once per iteration.
  Candidates stay in a pool until something takes their room; the wall does not move, so each
  candidate's wall clearance is queried once and only its gap to the balls is refitted.

A run that places no ball is an error (``ValueError`` naming the radius and the container's
largest inscribed ball; for a mesh an estimate on a grid), as is ``max_balls`` < 1. The balls'
volume never exceeds the container's: a volume fraction above 1 raises ``RuntimeError``.

Units: every tolerance is relative to the container size or dimensionless (the tangent-sphere
systems are solved in units of their own length, see ``tangent_spheres``), so a container and radii
scaled by s give the same packing times s, to round-off (tested from 1e-8 to 1e9).

Meshes: inside is where the winding number exceeds 1/2. ``load_mesh`` orients each closed part by
the even-odd rule -- outward, or inward (a cavity) inside an odd number of other parts -- and
repairs mixed face winding; every repair is listed in ``stats["mesh_repairs"]`` (the CLI prints
each as a note). ``container_volume`` is then the enclosed volume (parts less their cavities).
Refused with an error: open or non-manifold meshes, parts with no consistent winding or no volume,
and self-intersecting meshes (parts crossing each other, or triangles crossing: an edge of one
through another that shares no vertex with it) -- their inside and volume are ambiguous.

Mesh scaffolding: zero-radius generators on the surface, half area-uniform and half drawn with
weight 1/thickness^2 (thickness along the inward normal by ``wp.mesh_query_ray``), so thin parts
(the bunny's ears) get denser generators. Zero-radius points on the surface never lie inside a
ball inside the mesh, so they never constrain validity.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import warp as wp

from . import _warp, voronoi
from ._progress import TimedLines

_warp.init()
from .kernels import packing as KP  # noqa: E402

__all__ = ["Box", "Cylinder", "MeshContainer", "PackResult", "pack", "ALGORITHMS"]

ALGORITHMS = ("V", "VE", "dense")
_TOL = 1e-11  # acceptance tolerance, relative to the container size
_Z_QUANTUM = 1e-7  # lowest-first: heights closer than this (times r) count as equal


# ----------------------------------------------------------------------------------------------
# containers


class _Container:
    planes: np.ndarray  # (k, 4): inward unit normal n and d, inside where n.x >= d
    cyl_radius: float | None = None
    size: float

    def clearance(self, p: np.ndarray) -> np.ndarray:
        """Distance from points (n, 3) to the boundary, positive inside."""
        p = np.atleast_2d(p)
        c = np.full(len(p), np.inf)
        if len(self.planes):
            c = (p @ self.planes[:, :3].T - self.planes[:, 3]).min(axis=1)
        if self.cyl_radius is not None:
            c = np.minimum(c, self.cyl_radius - np.hypot(p[:, 0], p[:, 1]))
        return c


@dataclass
class Box(_Container):
    """Box [0, lx] x [0, ly] x [0, lz] [length]."""

    lx: float
    ly: float
    lz: float

    def __post_init__(self):
        for n, v in (("LX", self.lx), ("LY", self.ly), ("LZ", self.lz)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"box side {n} must be positive and finite, got {v!r}")
        L = (self.lx, self.ly, self.lz)
        rows = []
        for a in range(3):
            n = np.zeros(3)
            n[a] = 1.0
            rows.append([*n, 0.0])
            rows.append([*(-n), -L[a]])
        self.planes = np.array(rows)
        self.size = max(L)
        self.volume = self.lx * self.ly * self.lz
        self.lo = np.zeros(3)
        self.hi = np.array(L, dtype=float)
        self.inradius = min(L) / 2

    def describe(self):
        return {"type": "box", "size": [self.lx, self.ly, self.lz]}

    def center(self):
        return self.hi / 2

    def first_lowest(self, r):
        return np.full(3, r)

    def _cubic_axes(self, r) -> list[int]:
        """Sites per axis of the simple cubic lattice of spacing 2r: floor(L / 2r)."""
        return [int(math.floor(L / (2 * r) * (1 + 1e-12))) for L in self.hi]

    def cubic_count(self, r) -> int:
        """Sites of :meth:`cubic_sites` (without building them)."""
        return math.prod(self._cubic_axes(r))

    def cubic_sites(self, r):
        """Centres (k, 3) of the simple cubic lattice of spacing 2r from the corner at the origin,
        lowest (z, y, x) first."""
        n = self._cubic_axes(r)
        z, y, x = np.meshgrid(*[r + 2 * r * np.arange(k) for k in n[::-1]], indexing="ij")
        return np.column_stack([x.ravel(), y.ravel(), z.ravel()])

    def clip_centres(self, p, r):
        """Points (n, 3) moved the least to where a ball of radius r fits: [r, L - r] per axis."""
        return np.clip(p, r, np.maximum(self.hi - r, r))


@dataclass
class Cylinder(_Container):
    """Cylinder with the z axis as axis, base at z = 0, top at z = height [length]."""

    diameter: float
    height: float

    def __post_init__(self):
        for n, v in (("diameter", self.diameter), ("height", self.height)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"cylinder {n} must be positive and finite, got {v!r}")
        self.cyl_radius = self.diameter / 2
        self.planes = np.array([[0, 0, 1.0, 0.0], [0, 0, -1.0, -self.height]])
        self.size = max(self.diameter, self.height)
        self.volume = math.pi * self.cyl_radius**2 * self.height
        R = self.cyl_radius
        self.lo = np.array([-R, -R, 0.0])
        self.hi = np.array([R, R, self.height])
        self.inradius = min(R, self.height / 2)

    def describe(self):
        return {"type": "cylinder", "diameter": self.diameter, "height": self.height}

    def center(self):
        return np.array([0.0, 0.0, self.height / 2])

    def first_lowest(self, r):
        return np.array([0.0, -(self.cyl_radius - r), r])

    def clip_centres(self, p, r):
        """Points (n, 3) moved the least to where a ball of radius r fits: z into [r, H - r] and
        the distance from the axis down to R - r."""
        q = np.array(p, dtype=np.float64)
        q[:, 2] = np.clip(q[:, 2], r, max(self.height - r, r))
        rho = np.hypot(q[:, 0], q[:, 1])
        s = np.where(rho > self.cyl_radius - r, max(self.cyl_radius - r, 0.0) / np.maximum(rho, 1e-300), 1.0)
        q[:, :2] *= s[:, None]
        return q


def _group_pairs(keys, vals):
    """All pairs (i, j), i < j, of ``vals`` that share a key (vectorised; keys (n,), vals (n,))."""
    o = np.argsort(keys, kind="stable")
    k, v = keys[o], vals[o]
    start = np.r_[0, np.nonzero(k[1:] != k[:-1])[0] + 1]
    size = np.diff(np.r_[start, len(k)])
    pos = np.arange(len(k)) - np.repeat(start, size)  # rank within the group
    left = np.repeat(size, size) - pos - 1  # partners after it in its group
    a = np.repeat(np.arange(len(k)), left)
    first = np.repeat(np.cumsum(left) - left, left)
    b = a + 1 + (np.arange(len(a)) - first)
    return v[a], v[b]


def _crossing_faces(v: np.ndarray, faces: np.ndarray):
    """Pairs of triangles of a mesh that cross each other (an edge of one passes through the
    other), sharing no vertex; (p, 2) face indices, empty if the surface does not cross itself.

    Candidate pairs share a cell of a uniform grid over the triangles' bounding boxes; each is
    tested up to round-off by signed volumes: an edge of one strictly crossing the plane of the
    other through the closed triangle (touching without crossing counts as not crossing). Adjacent
    triangles (sharing a vertex) are not tested, so a fold at a vertex goes undetected."""
    tri = v[faces]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    ext = (hi - lo).max(axis=1)
    span = float((v.max(axis=0) - v.min(axis=0)).max())
    if span == 0:
        return np.zeros((0, 2), dtype=np.int64)
    h = max(2.0 * float(np.median(ext)), float(ext.max()) / 16, span * 1e-9)
    c0 = np.floor((lo - v.min(axis=0)) / h).astype(np.int64)
    c1 = np.floor((hi - v.min(axis=0)) / h).astype(np.int64)
    n = c1 - c0 + 1
    cnt = n.prod(axis=1)
    f = np.repeat(np.arange(len(faces)), cnt)
    r = np.arange(len(f)) - np.repeat(np.cumsum(cnt) - cnt, cnt)  # index of the cell in its box
    nf = n[f]
    cell = c0[f] + np.column_stack([r % nf[:, 0], (r // nf[:, 0]) % nf[:, 1], r // (nf[:, 0] * nf[:, 1])])
    m = c1.max(axis=0) + 1
    key = (cell[:, 0] * m[1] + cell[:, 1]) * m[2] + cell[:, 2]
    i, j = _group_pairs(key, f)
    p = np.unique(np.minimum(i, j) * len(faces) + np.maximum(i, j))
    i, j = p // len(faces), p % len(faces)
    keep = (lo[i] <= hi[j]).all(axis=1) & (lo[j] <= hi[i]).all(axis=1)
    keep &= ~(faces[i][:, :, None] == faces[j][:, None, :]).any(axis=(1, 2))
    i, j = i[keep], j[keep]
    eps = 1e-12 * np.maximum(ext[i], ext[j]) ** 3  # relative to the pair's size

    def orient(a, b, c, d):
        return np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a))

    def edge_crosses(ti, tj):
        """Whether an edge of triangles ti crosses the triangles tj (both (p, 3, 3))."""
        a, b, c = tj[:, 0], tj[:, 1], tj[:, 2]
        hit = np.zeros(len(ti), dtype=bool)
        for e0, e1 in ((0, 1), (1, 2), (2, 0)):
            p, q = ti[:, e0], ti[:, e1]
            s1, s2 = orient(a, b, c, p), orient(a, b, c, q)
            o1, o2, o3 = orient(p, q, a, b), orient(p, q, b, c), orient(p, q, c, a)
            apart = ((s1 > eps) & (s2 < -eps)) | ((s1 < -eps) & (s2 > eps))
            # through the closed triangle: an edge piercing another's edge crosses the surface too
            same = ((o1 >= -eps) & (o2 >= -eps) & (o3 >= -eps)) | ((o1 <= eps) & (o2 <= eps) & (o3 <= eps))
            hit |= apart & same
        return hit

    x = edge_crosses(tri[i], tri[j]) | edge_crosses(tri[j], tri[i])
    return np.column_stack([i[x], j[x]])


class MeshContainer(_Container):
    """A closed triangle mesh (kept in its own coordinates, times ``scale``).

    Inside is where the winding number of the oriented mesh exceeds 1/2. ``load_mesh`` orients
    every closed part by the even-odd rule (outward, or inward inside an odd number of other parts:
    a cavity) and lists what it changed in ``repairs`` (also ``stats["mesh_repairs"]``; the CLI
    prints one note per repair). ``volume`` is the enclosed volume (the signed volume of the
    oriented mesh: parts plus their cavities).

    Raises:
        ValueError: if the file cannot be read, the mesh is not closed (inside undefined), has no
            consistent orientation (a part without consistent winding or volume, parts crossing
            each other: a self-intersecting mesh), or encloses no volume.
    """

    def __init__(self, path, *, scale: float = 1.0):
        from .sph import _edge_defects, load_mesh

        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"mesh scale must be positive and finite, got {scale!r}")
        # closedness checked here, not by load_mesh, for a message about packing
        self.mesh = load_mesh(path, require_closed=False, scale=scale)
        boundary, nonmanifold = _edge_defects(np.asarray(self.mesh.faces))
        if boundary or nonmanifold:
            raise ValueError(
                f"{path}: mesh is not closed ({boundary} boundary edges, {nonmanifold} non-manifold "
                "edges): packing needs a closed mesh (an open or non-manifold surface has no inside); "
                "repair it first, e.g. close the holes in MeshLab"
            )
        v = np.asarray(self.mesh.vertices, dtype=np.float64)
        crossing = _crossing_faces(v, np.asarray(self.mesh.faces))
        if len(crossing):
            i, j = (int(k) + 1 for k in crossing[0])
            raise ValueError(
                f"{path}: mesh is self-intersecting ({len(crossing)} pairs of triangles cross, e.g. faces "
                f"{i} and {j} after merging vertices): its inside and volume are ambiguous; repair it first "
                "(e.g. a boolean union in MeshLab or Blender)"
            )
        self.path = str(path)
        self.scale = float(scale)
        self.planes = np.zeros((0, 4))
        v = np.asarray(self.mesh.vertices, dtype=np.float64)
        self.lo, self.hi = v.min(0), v.max(0)
        self.size = float(np.linalg.norm(self.hi - self.lo))
        self.repairs = list(self.mesh.metadata.get("mesh_repairs", []))
        self.volume = float(self.mesh.volume)
        if not self.volume > 0:  # oriented by load_mesh: parts outward, cavities inward
            raise ValueError(f"{path}: the mesh encloses no volume ({self.volume:g}): nothing to pack")
        self._points = wp.array(v.astype(np.float32), dtype=wp.vec3, device="cpu")
        self._faces = wp.array(np.asarray(self.mesh.faces, dtype=np.int32).reshape(-1), dtype=int, device="cpu")
        self.wp_mesh = wp.Mesh(points=self._points, indices=self._faces, support_winding_number=True)
        # outward unit normals (load_mesh orients the mesh outward)
        self.face_normals = np.asarray(self.mesh.face_normals, dtype=np.float64)
        self.margin = 4e-6 * self.size  # float32 mesh queries
        self.inradius = None

    def describe(self):
        return {"type": "mesh", "path": self.path, "scale": self.scale}

    def query(self, p):
        p = np.ascontiguousarray(np.atleast_2d(p), dtype=np.float64)
        n = len(p)
        clr = wp.zeros(n, dtype=wp.float64, device="cpu")
        away = wp.zeros(n, dtype=wp.vec3d, device="cpu")
        if n:
            wp.launch(
                KP.mesh_clearance,
                n,
                inputs=[self.wp_mesh.id, wp.array(p, dtype=wp.vec3d, device="cpu"), float(2 * self.size)],
                outputs=[clr, away],
                device="cpu",
            )
        return clr.numpy() - self.margin, away.numpy()

    def clearance(self, p):
        return self.query(p)[0]

    def closest(self, p):
        """Closest surface point (unsigned query) and the inward unit normal of its face, (n, 3) each;
        points with no surface point within twice the size keep their position and a zero normal."""
        p = np.ascontiguousarray(np.atleast_2d(p), dtype=np.float64)
        n = len(p)
        q = wp.zeros(n, dtype=wp.vec3d, device="cpu")
        f = wp.zeros(n, dtype=int, device="cpu")
        if n:
            wp.launch(
                KP.mesh_closest,
                n,
                inputs=[self.wp_mesh.id, wp.array(p, dtype=wp.vec3d, device="cpu"), float(2 * self.size)],
                outputs=[q, f],
                device="cpu",
            )
        f = f.numpy()
        nin = np.where((f >= 0)[:, None], -self.face_normals[np.maximum(f, 0)], 0.0)
        return q.numpy(), nin

    def scaffold(self, n: int, rng) -> tuple[np.ndarray, np.ndarray]:
        """Surface generators: n/2 area-uniform, n/2 weighted by 1/thickness^2 (thin parts denser).

        Returns (points (k, 3), inward unit normals of their faces (k, 3))."""
        import trimesh

        m = 4 * n
        pts, fi = trimesh.sample.sample_surface(self.mesh, m, seed=int(rng.integers(2**31)))
        nrm = np.asarray(self.mesh.face_normals)[fi]
        th = wp.zeros(m, dtype=float, device="cpu")
        wp.launch(
            KP.inward_thickness,
            m,
            inputs=[
                self.wp_mesh.id,
                wp.array(pts.astype(np.float32), dtype=wp.vec3, device="cpu"),
                wp.array(nrm.astype(np.float32), dtype=wp.vec3, device="cpu"),
                float(self.size),
            ],
            outputs=[th],
            device="cpu",
        )
        t = np.maximum(th.numpy().astype(np.float64), 1e-3 * self.size)
        w = 1.0 / t**2
        k = n // 2
        a = rng.choice(m, size=k, replace=False)
        b = rng.choice(m, size=n - k, replace=False, p=w / w.sum())
        sel = np.unique(np.concatenate([a, b]))
        return np.asarray(pts, dtype=np.float64)[sel], -np.asarray(nrm, dtype=np.float64)[sel]


# ----------------------------------------------------------------------------------------------
# exact tangent spheres: unknowns u = (x, y, z, t, w = |x|^2 - t^2); balls and planes are linear


def _rows_ball(c, r):
    c = np.asarray(c, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    A = np.concatenate([-2.0 * c, -2.0 * r[:, None], np.ones((len(c), 1))], axis=1)
    return A, r * r - (c * c).sum(axis=1)


def _rows_plane(pl):
    pl = np.asarray(pl, dtype=np.float64).reshape(-1, 4)
    A = np.concatenate([pl[:, :3], -np.ones((len(pl), 1)), np.zeros((len(pl), 1))], axis=1)
    return A, pl[:, 3]


def _rows_fix(t, n):
    A = np.zeros((n, 5))
    A[:, 3] = 1.0
    return A, np.broadcast_to(np.asarray(t, dtype=np.float64), (n,)).copy()


#: a Gram matrix of a tangency system with a larger condition number is treated as singular
_GRAM_COND_MAX = 1e14


def _solve_gram(G, b, suspect=None):
    """Solve G y = b for a batch of Gram matrices G (N, 4, 4), b (N, 4).

    Systems whose condition number exceeds ``_GRAM_COND_MAX`` are reported unsolved -- their
    candidates are skipped. The condition is computed for the rows of the mask ``suspect`` (nearly
    rank-deficient systems: a batched solve need not raise on a matrix singular to round-off --
    OpenBLAS on an AMD EPYC returned a huge solution for the torus rows of
    test_singular_tangent_system_is_skipped), and for every row when the batched solve raises
    (dependent rows, e.g. two wall rows with the same face normal; the cofactor test in
    ``tangent_spheres`` passes matrices whose Gram determinant rounds to 0); then each system is
    solved on its own.

    Returns (y (N, 4), solved (N,) bool)."""
    solved = np.ones(len(G), dtype=bool)
    if suspect is not None and suspect.any():
        solved[suspect] = np.linalg.cond(G[suspect]) < _GRAM_COND_MAX
    y = np.zeros(b.shape)
    try:
        y[solved] = np.linalg.solve(G[solved], b[solved][:, :, None])[:, :, 0]
        return y, solved
    except np.linalg.LinAlgError:
        pass
    solved &= np.linalg.cond(G) < _GRAM_COND_MAX
    for i in np.nonzero(solved)[0]:
        try:
            y[i] = np.linalg.solve(G[i], b[i])
        except np.linalg.LinAlgError:
            solved[i] = False
    return y, solved


def tangent_spheres(A: np.ndarray, B: np.ndarray):
    """Spheres satisfying four linear constraints on (x, y, z, t, w) and w = |x|^2 - t^2.

    A ball (c, r) touched from outside gives ``w - 2 c.x - 2 r t = r^2 - |c|^2``; a plane
    ``n.x >= d`` touched from inside gives ``n.x - t = d``; a fixed radius gives ``t = t0``.

    The w column carries length^2 where x and t carry length, so a fixed threshold on the rows
    depends on the unit of length (at 1e-6 no root was found, at 1e6 one). Each system is therefore
    solved in units of its own length: w is replaced by w' = w / L, with L a power of two, which is
    exactly the system scaled by 1/L solved with L = 1; the thresholds below (null vector,
    conditioning, the vanishing quadratic term) are then relative, and the candidates of a system
    scaled by s are those of the unscaled one times s (tested over s = 1e-9 ... 1e9, offsets
    included). L = 2^(14 k) brings the largest length a ball row holds, ell = |(2c, 2r)|, into
    [2^-4, 2^10), where L = 1 is accurate: so the usual sizes keep L = 1 and their packings stay
    bit-identical (lowest-first is chaotic in round-off: L = the power of two nearest ell moves one
    ball of the 60-cube, r = 3, by 1e-4 and the count goes from 1169 to 1083), and a container
    scaled by 2^(14 k) packs bit-identically; other scale factors change the round-off, and with it
    equal-radii lowest-first counts by a few percent (60-cube at 1e-9: 1077), not its candidates.

    Args:
        A: (N, 4, 5) rows; B: (N, 4) right-hand sides.

    Returns:
        (centers (N, 2, 3), t (N, 2), ok (N, 2)): both roots; ``ok`` marks real roots with t >= 0.
    """
    N = len(A)
    cen = np.full((N, 2, 3), np.nan)
    tt = np.full((N, 2), np.nan)
    if N == 0:
        return cen, tt, np.zeros((N, 2), dtype=bool)
    aw = np.abs(A[:, :, 4])
    with np.errstate(divide="ignore", invalid="ignore"):
        ell = np.where(aw > 0, np.linalg.norm(A[:, :, :4], axis=2) / aw, 0.0).max(axis=1)
    ok_ell = (ell > 0) & np.isfinite(ell)
    L = np.exp2(14.0 * np.floor((np.log2(np.where(ok_ell, ell, 1.0)) + 4.0) / 14.0))
    A = A.copy()
    A[:, :, 4] *= L[:, None]  # unknown w' = w / L: all five columns in units of length
    scale = np.linalg.norm(A, axis=2)  # row norms
    An = A / scale[:, :, None]
    Bn = B / scale
    u1 = np.empty((N, 5))
    for k in range(5):
        cols = [j for j in range(5) if j != k]
        u1[:, k] = (-1) ** k * np.linalg.det(An[:, :, cols])
    nu = np.linalg.norm(u1, axis=1)
    good = nu > 1e-10
    u1[good] /= nu[good, None]
    AAT = An @ An.transpose(0, 2, 1)
    u0 = np.zeros((N, 5))
    if good.any():
        gi = np.nonzero(good)[0]
        y, solved = _solve_gram(AAT[gi], Bn[gi], suspect=nu[gi] < 1e-6)  # nearly rank 3
        good[gi[~solved]] = False
        gi = gi[solved]
        u0[gi] = np.einsum("nij,ni->nj", An[gi], y[solved])
    x0, t0, w0 = u0[:, :3], u0[:, 3], u0[:, 4]
    x1, t1, w1 = u1[:, :3], u1[:, 3], u1[:, 4]
    a = (x1 * x1).sum(1) - t1 * t1
    b = 2.0 * ((x0 * x1).sum(1) - t0 * t1) - L * w1  # |x|^2 - t^2 = L w' along u0 + s u1
    c = (x0 * x0).sum(1) - t0 * t0 - L * w0
    disc = b * b - 4 * a * c
    real = good & (disc >= 0)
    sq = np.sqrt(np.where(real, disc, 0.0))
    q = -0.5 * (b + np.where(b >= 0, sq, -sq))
    with np.errstate(divide="ignore", invalid="ignore"):
        # a is dimensionless, q a length: the root q / a is dropped beyond 1e14 L
        s = np.stack([np.where(np.abs(a) * L > 1e-14 * np.abs(q), q / a, np.nan), c / q], axis=1)
    s[~real] = np.nan
    cen = x0[:, None, :] + s[:, :, None] * x1[:, None, :]
    tt = t0[:, None] + s * t1[:, None]
    ok = np.isfinite(tt) & (tt >= 0) & np.isfinite(cen).all(axis=2)
    return cen, tt, ok


def _stack_rows(parts):
    A = np.stack([p[0] for p in parts], axis=1)
    B = np.stack([p[1] for p in parts], axis=1)
    return A, B


def _cylinder_fixed_t(circ_m, circ_n, circ_h, rho0, samples=72, iters=48):
    """Points of circles (centre m, unit normal n, radius h) at distance rho0 from the z axis.

    Returns (points (P, 3), circle index (P,)). Sign changes of rho^2 - rho0^2 over the angle are
    bracketed and bisected to round-off (tangential double roots are missed)."""
    N = len(circ_m)
    if N == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    ref = np.where(np.abs(circ_n[:, [0]]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    e1 = np.cross(circ_n, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(circ_n, e1)

    def g(i, th):
        p = circ_m[i] + circ_h[i, None] * (np.cos(th)[:, None] * e1[i] + np.sin(th)[:, None] * e2[i])
        return p, p[:, 0] ** 2 + p[:, 1] ** 2 - rho0 * rho0

    th = np.linspace(0, 2 * np.pi, samples + 1)
    ii = np.repeat(np.arange(N), samples + 1)
    _, gv = g(ii, np.tile(th, N))
    gv = gv.reshape(N, samples + 1)
    ci, k = np.nonzero((gv[:, :-1] < 0) != (gv[:, 1:] < 0))
    lo, hi = th[k].copy(), th[k + 1].copy()
    glo = gv[ci, k]
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        _, gm = g(ci, mid)
        same = (gm < 0) == (glo < 0)
        lo = np.where(same, mid, lo)
        glo = np.where(same, gm, glo)
        hi = np.where(same, hi, mid)
    p, _ = g(ci, 0.5 * (lo + hi))
    return p, ci


def _cylinder_over_ball(cb, rho0, r, rb=None):
    """Lowest centre above the ball at ``cb`` (3,) that touches it and the cylinder wall (centres at
    distance ``rho0`` = R - r from the z axis), or none (0, 3) where the wall is too far for that.
    The ball at ``cb`` has radius ``rb`` (default r).

    The centres at 2r from ``cb`` on the wall form a curve; its lowest point above the ball lies
    diametrically across the axis (horizontal distance rho0 + rho_b, largest). Narrow cylinders
    (D <= 4r) need it: a ball there touches only the ball below and the wall, no third object
    (D = 2r: a stack on the axis; D = 4r: the bottom layer's second ball, a tangential double root
    that ``_cylinder_fixed_t`` misses)."""
    rho_b = math.hypot(cb[0], cb[1])
    h2 = (4 * r * r if rb is None else (r + rb) ** 2) - (rho0 + rho_b) ** 2
    if h2 < 0:
        return np.zeros((0, 3))
    phi = math.atan2(cb[1], cb[0]) + math.pi
    return np.array([[rho0 * math.cos(phi), rho0 * math.sin(phi), cb[2] + math.sqrt(h2)]])


def _narrow_cylinder(container, r) -> bool:
    """A cylinder at most 4r wide (:func:`_cylinder_over_ball`)."""
    return isinstance(container, Cylinder) and container.cyl_radius <= 2 * r * (1 + 1e-12)


def _cylinder_stack_candidates(container, balls_c, r, balls_r=None):
    """Centres (k, 3) of balls of radius r touching one of the balls ``balls_c`` (k, 3) (radii
    ``balls_r``, default r) and the wall of a narrow cylinder, the lowest above and the highest
    below each (:func:`_cylinder_over_ball`)."""
    rho0 = max(container.cyl_radius - r, 0.0)
    out = []
    for i, cb in enumerate(balls_c):
        up = _cylinder_over_ball(cb, rho0, r, None if balls_r is None else float(balls_r[i]))
        if len(up):
            down = up.copy()
            down[:, 2] = 2 * cb[2] - up[:, 2]
            out += [up, down]
    return np.concatenate(out) if out else np.zeros((0, 3))


def _bisect(same_as_lo, lo, hi, iters):
    """Vectorised bisection: ``same_as_lo(mid)`` (bool array) tells which half keeps the change.

    Returns the final (lo, hi) arrays."""
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        same = same_as_lo(mid)
        lo = np.where(same, mid, lo)
        hi = np.where(same, hi, mid)
    return lo, hi


def _cylinder_variable_t(A3, B3, R, tlo, thi, samples=24, iters=50, ends=False):
    """Spheres tangent to three linear objects (rows A3 (N,3,5), B3) and inside the cylinder wall
    of radius R (rho = R - t), with t in [tlo, thi]: roots of R - t - rho(x(t)) per quadratic branch.

    Sign changes between samples are bisected; with ``ends`` so are those between a sample and the
    end of the interval where the branch is real (itself found by bisection: the two roots meet
    there), which holds the first wall-tangent spheres beside a big ball filling a narrow cylinder
    (used for the meridian families only: elsewhere it changes little and doubles the time).

    Returns (centers (P, 3), t (P,))."""
    N = len(A3)
    if N == 0 or thi <= tlo:
        return np.zeros((0, 3)), np.zeros(0)

    def resid(idx, t):
        Af, Bf = _rows_fix(t, len(idx))
        A = np.concatenate([A3[idx], Af[:, None, :]], axis=1)
        B = np.concatenate([B3[idx], Bf[:, None]], axis=1)
        c, tt, ok = tangent_spheres(A, B)
        f = R - t[:, None] - np.hypot(c[:, :, 0], c[:, :, 1])
        f[~ok] = np.nan
        return c, f

    ts = np.linspace(tlo, thi, samples)
    idx = np.repeat(np.arange(N), samples)
    _, f = resid(idx, np.tile(ts, N))
    f = f.reshape(N, samples, 2)
    out_c, out_t = [], []
    for br in range(2):
        fb = f[:, :, br]
        fin = np.isfinite(fb)
        ci, k = np.nonzero(fin[:, :-1] & fin[:, 1:] & ((fb[:, :-1] < 0) != (fb[:, 1:] < 0)))
        lo, hi = ts[k], ts[k + 1]
        # a real end between samples: bisect to it, keep it where f changes sign up to the sample
        ce, ke = np.nonzero(fin[:, :-1] != fin[:, 1:]) if ends else (ci[:0], k[:0])
        if len(ce):
            kf = np.where(fin[ce, ke], ke, ke + 1)  # the finite sample
            tf, tn = _bisect(lambda t, ce=ce, br=br: np.isfinite(resid(ce, t)[1][:, br]), ts[kf],
                             ts[np.where(kf == ke, ke + 1, ke)], iters)
            fe = resid(ce, tf)[1][:, br]
            ch = np.isfinite(fe) & ((fe < 0) != (fb[ce, kf] < 0))
            ci = np.concatenate([ci, ce[ch]])
            lo = np.concatenate([lo, tf[ch]])
            hi = np.concatenate([hi, ts[kf][ch]])
        if len(ci) == 0:
            continue
        flo_neg = resid(ci, lo)[1][:, br] < 0
        lo, hi = _bisect(lambda t, ci=ci, br=br, neg=flo_neg: (resid(ci, t)[1][:, br] < 0) == neg, lo, hi, iters)
        tm = 0.5 * (lo + hi)
        c, fm = resid(ci, tm)
        keep = np.isfinite(fm[:, br])
        out_c.append(c[keep, br])
        out_t.append(tm[keep])
    if not out_c:
        return np.zeros((0, 3)), np.zeros(0)
    return np.concatenate(out_c), np.concatenate(out_t)


# ----------------------------------------------------------------------------------------------
# results


@dataclass
class PackResult:
    """A packing: ``centers`` (n, 3) and ``radii`` (n,) [length] of the packed balls only (no
    scaffolding), ``scaffold`` (m, 3) zero-radius generators used, and ``stats`` (JSON-ready)."""

    centers: np.ndarray
    radii: np.ndarray
    scaffold: np.ndarray
    stats: dict = field(default_factory=dict)


class _Progress(TimedLines):
    """``[pack LABEL] seconds  message`` lines (:class:`vdswarp._progress.TimedLines`)."""

    def __init__(self, quiet, label):
        super().__init__(quiet)
        self.label = label

    def __call__(self, msg, force=False):
        self.show(f"[pack {self.label}] {self.elapsed():7.1f} s  {msg}", force)

    def done(self):
        self.close()


def _diagram(prev, centers, radii, n_old):
    """Diagram of all generators, from ``prev`` (first ``n_old`` of them) by incremental insertion
    where ``Diagram.insert`` is available, else by a full build."""
    if prev is not None and hasattr(prev, "insert") and n_old > 0:
        try:
            return prev.insert(centers[n_old:], radii[n_old:]), "insert"
        except NotImplementedError:
            pass
        except RuntimeError as e:  # an internal insert failure: rebuild from scratch (and say so)
            _report_insert_failure(centers, radii, n_old, e)
            return voronoi.build(centers, radii), "insert+rebuild"
    return voronoi.build(centers, radii), "build"


INSERT_FAILURE_DIR = None  # set to a folder to save reproducers (centers, radii, n_old) of failures


def _report_insert_failure(centers, radii, n_old, err):
    import warnings

    msg = f"Diagram.insert failed ({err}); rebuilt the diagram of {len(radii)} generators from scratch"
    if INSERT_FAILURE_DIR is not None:
        from pathlib import Path

        f = Path(INSERT_FAILURE_DIR) / f"insert_failure_{len(radii)}_{n_old}.npz"
        np.savez(f, centers=centers, radii=radii, n_old=n_old)
        msg += f"; reproducer {f}"
    warnings.warn(msg, RuntimeWarning, stacklevel=3)


# ----------------------------------------------------------------------------------------------
# validation of radii and sizes


_RMIN_REL = 1e-7  # the smallest radius, relative to the container size


def _check_radii(container, radius, rmin, rmax):
    if radius is not None:
        if rmin is not None or rmax is not None:
            raise ValueError("give either radius or rmin/rmax, not both")
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f"radius must be positive and finite, got {radius!r}")
        rmin = rmax = float(radius)
    else:
        if rmin is None:
            raise ValueError("give radius, or rmin (and optionally rmax)")
        if not (math.isfinite(rmin) and rmin > 0):
            raise ValueError(f"rmin must be positive and finite, got {rmin!r}")
        if rmax is None:
            rmax = math.inf
        if not rmax > 0:
            raise ValueError(f"rmax must be positive, got {rmax!r}")
        if rmin > rmax:
            raise ValueError(f"rmin = {rmin} is larger than rmax = {rmax}")
    if rmin < _RMIN_REL * container.size:
        # below the tolerance of the validity checks (1e-9 of the size) a ball is meaningless, and
        # grids of cells of the ball's size would overflow
        raise ValueError(
            f"radius {rmin:g} is below {_RMIN_REL:g} x the container size {container.size:g} "
            f"(= {_RMIN_REL * container.size:g}): scale the container or the radius"
        )
    if container.inradius is not None and rmin > container.inradius * (1 + 1e-12):
        raise ValueError(
            f"the container ({container.describe()}) is smaller than one ball of radius {rmin}: "
            f"its largest inscribed ball has radius {container.inradius}"
        )
    return float(rmin), float(rmax)


def _no_ball_message(container, rmin, algorithm):
    """One line on why no ball was placed: the radius against the container's largest inscribed
    ball (exact for a box or cylinder; for a mesh the best of a 33^3 grid of points in its
    bounding box, less the float32 query margin, and the bounding box)."""
    desc = container.describe()
    if container.inradius is not None:
        return (f"no ball of radius {rmin:g} was placed in the {desc['type']} ({algorithm}); its largest "
                f"inscribed ball has radius {container.inradius:g}")
    axes = [np.linspace(a, b, 33) for a, b in zip(container.lo, container.hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    best = max(float(container.clearance(grid).max()), 0.0)
    ext = " x ".join(f"{e:.4g}" for e in container.hi - container.lo)
    return (f"no ball of radius {rmin:g} fits in the mesh {container.path} (scale {container.scale:g}): its "
            f"largest inscribed ball has radius about {best:.6g} (bounding box {ext}; balls keep "
            f"{container.margin:.2g} from the surface for the float32 mesh queries)")


# ----------------------------------------------------------------------------------------------
# equal radii, lowest first (sequential, local exact candidates)


class _CellGrid:
    def __init__(self, h):
        self.h = h
        self.cells: dict = {}

    def add(self, i, p):
        self.cells.setdefault(tuple(np.floor(p / self.h).astype(int)), []).append(i)

    def near(self, p, radius):
        k = np.floor(p / self.h).astype(int)
        m = int(math.ceil(radius / self.h))
        out = []
        cells = self.cells
        for dx in range(-m, m + 1):
            for dy in range(-m, m + 1):
                for dz in range(-m, m + 1):
                    v = cells.get((k[0] + dx, k[1] + dy, k[2] + dz))
                    if v:
                        out.extend(v)
        return out


_CUBIC_MAX = 2_000_000  # the largest lattice tried as a seed (more would not fit in memory well)


def _pack_lowest_best(container, r, progress, max_balls):
    """Lowest-first, and for a box whose simple cubic lattice alone holds at least as many balls
    also lowest-first from that lattice (which then fills what room is left); the one with more
    balls (ties: the plain run). Lowest-first builds hexagonal rows, which lose to the cubic
    lattice in boxes a small exact multiple of 2r (12 x 12 x 4 with r = 2: 8 against 9); the
    second run costs nothing where the lattice holds fewer (the 60-cube with r = 3: 1000 < 1169).

    Returns (centres (n, 3), per-chunk counts)."""
    C, rows = _pack_lowest(container, r, progress, max_balls)
    if isinstance(container, Box) and len(C) < max_balls:  # capped: the lattice cannot do better
        k = container.cubic_count(r)  # counted first: the lattice is built only when it may win
        if len(C) <= k <= _CUBIC_MAX and k > 1:
            G = container.cubic_sites(r)
            C2, rows2 = _pack_lowest(container, r, progress, max_balls, seed=G)
            if len(C2) > len(C):
                return C2, rows2
    return C, rows


def _pack_lowest(container, r, progress, max_balls, seed=None):
    """Equal radii r, lowest first (see the module docstring). ``seed``: balls (k, 3) placed
    first instead of the container's lowest ball (candidates are generated around each).

    Returns (centres (n, 3), per-chunk counts)."""
    size = container.size
    tol = _TOL * size
    C = np.zeros((1024, 3))
    n = 0
    grid = _CellGrid(2 * r)
    planes = container.planes
    cylR = container.cyl_radius
    heap = []
    counter = itertools.count()
    q = 1e-7 * r
    qz = _Z_QUANTUM * r
    it_rows = []
    cur = {"found": 0, "outside": 0, "tested": 0, "accepted": 0}

    if cylR is None:

        def key(p):
            return (round(p[2] / qz), round(p[1] / q), round(p[0] / q))

    else:  # (z, nearest the axis first, angle): rings grow outwards (0.558 vs 0.541 wall-first)

        def key(p):
            return (round(p[2] / qz), -round((cylR - math.hypot(p[0], p[1])) / q), round(math.atan2(p[1], p[0]) / 1e-9))

    def add_ball(p):
        nonlocal n, C
        if n == len(C):
            C = np.concatenate([C, np.zeros_like(C)])
        C[n] = p
        grid.add(n, p)
        n += 1
        return n - 1

    def gen(b):
        cb = C[b]
        J = np.array([j for j in grid.near(cb, 4 * r + tol) if j != b], dtype=np.int64)
        if len(J):
            J = J[np.linalg.norm(C[J] - cb, axis=1) <= 4 * r + tol]
        CJ = C[J]
        parts_A, parts_B = [], []
        ball_b = _rows_ball(cb[None], [r])
        pg_b = cb @ planes[:, :3].T - planes[:, 3] if len(planes) else np.zeros(0)
        near_pl = np.nonzero(pg_b <= 3 * r + tol)[0]

        def add(rows):
            A, B = _stack_rows(rows)
            parts_A.append(A)
            parts_B.append(B)

        m = len(J)
        if m >= 2:
            D = np.linalg.norm(CJ[:, None] - CJ[None], axis=2)
            a, bb = np.triu_indices(m, 1)
            sel = D[a, bb] <= 4 * r + tol
            a, bb = a[sel], bb[sel]
            k = len(a)
            if k:
                add([
                    (np.repeat(ball_b[0], k, 0), np.repeat(ball_b[1], k)),
                    _rows_ball(CJ[a], np.full(k, r)),
                    _rows_ball(CJ[bb], np.full(k, r)),
                    _rows_fix(r, k),
                ])
        for p in near_pl:
            pg = CJ @ planes[p, :3] - planes[p, 3] if m else np.zeros(0)
            jj = np.nonzero(pg <= 3 * r + tol)[0]
            k = len(jj)
            if k:
                add([
                    (np.repeat(ball_b[0], k, 0), np.repeat(ball_b[1], k)),
                    _rows_ball(CJ[jj], np.full(k, r)),
                    _rows_plane(np.repeat(planes[p][None], k, 0)),
                    _rows_fix(r, k),
                ])
        for p1, p2 in itertools.combinations(near_pl, 2):
            add([ball_b, _rows_plane(planes[p1]), _rows_plane(planes[p2]), _rows_fix(r, 1)])
        pts = []
        if parts_A:
            c, t, ok = tangent_spheres(np.concatenate(parts_A), np.concatenate(parts_B))
            pts.append(c[ok])
        if cylR is not None and cylR - math.hypot(cb[0], cb[1]) <= 3 * r + tol:
            rho0 = cylR - r
            ms, ns, hs = [], [], []
            jl = np.nonzero(cylR - np.hypot(CJ[:, 0], CJ[:, 1]) <= 3 * r + tol)[0] if m else []
            for j in jl:  # circle of centres at 2r from b and j
                d = CJ[j] - cb
                L = np.linalg.norm(d)
                if 0 < L < 4 * r:
                    ms.append(cb + d / 2)
                    ns.append(d / L)
                    hs.append(math.sqrt(4 * r * r - L * L / 4))
            for p in near_pl:  # circle at 2r from b in the plane at distance r
                s = cb @ planes[p, :3] - planes[p, 3] - r
                if s < 2 * r:
                    ms.append(cb - s * planes[p, :3])
                    ns.append(planes[p, :3].copy())
                    hs.append(math.sqrt(4 * r * r - s * s))
            if ms:
                pc, _ = _cylinder_fixed_t(np.array(ms), np.array(ns), np.array(hs), rho0)
                pts.append(pc)
            pts.append(_cylinder_over_ball(cb, rho0, r))
        if not pts:
            return
        P = np.concatenate(pts)
        cur["found"] += len(P)
        inside = container.clearance(P) >= r - tol
        cur["outside"] += int((~inside).sum())
        P = P[inside]
        if len(P) == 0:
            return
        near = np.concatenate([CJ, cb[None]])
        gap = np.linalg.norm(P[:, None] - near[None], axis=2).min(axis=1) - 2 * r
        P = P[gap >= -tol]
        for p in P:
            heapq.heappush(heap, (key(p), next(counter), p))

    start = container.first_lowest(r)[None] if seed is None else seed[:max_balls]
    if (container.clearance(start) < r - tol).any():
        return np.zeros((0, 3)), it_rows
    for p in start:
        add_ball(p)
    for b in range(n):
        gen(b)
    cur["accepted"] += n
    chunk = 100
    while heap and n < max_balls:
        _, _, p = heapq.heappop(heap)
        cur["tested"] += 1
        J = grid.near(p, 2 * r + tol)
        if J and (np.linalg.norm(C[J] - p, axis=1) < 2 * r - tol).any():
            continue
        b = add_ball(p)
        cur["accepted"] += 1
        gen(b)
        if cur["accepted"] >= chunk:
            it_rows.append(dict(cur))
            cur = {k: 0 for k in cur}
        progress(f"{n} balls, {len(heap)} candidates queued")
    if cur["accepted"] or cur["found"]:
        it_rows.append(dict(cur))
    return C[:n].copy(), it_rows


# ----------------------------------------------------------------------------------------------
# batched largest-first (V, VE and dense with different radii)


class _BallIndex:
    """Gap from points to the packed balls, on a ``wp.HashGrid`` (float64 distances)."""

    def __init__(self, centers, radii):
        self.n = len(radii)
        self.rmax = float(radii.max()) if self.n else 0.0
        if self.n:
            self.c = wp.array(centers, dtype=wp.vec3d, device="cpu")
            self.r = wp.array(radii, dtype=wp.float64, device="cpu")
            self.grid = wp.HashGrid(64, 64, 64, device="cpu")
            self._pts = wp.array(centers.astype(np.float32), dtype=wp.vec3, device="cpu")  # the grid keeps a view
            self.grid.build(self._pts, self.rmax * 2)  # radii are positive (>= 1e-7 of the size)

    def gap(self, P, cap):
        """min_j |p - c_j| - r_j, capped at ``cap`` (array or scalar)."""
        P = np.ascontiguousarray(P, dtype=np.float64)
        cap = np.broadcast_to(np.asarray(cap, dtype=np.float64), (len(P),)).copy()
        if self.n == 0 or len(P) == 0:
            return cap
        out = wp.zeros(len(P), dtype=wp.float64, device="cpu")
        search = (cap + self.rmax) * 1.0001  # the float32 search radius, with room for its round-off
        wp.launch(
            KP.min_gap_to_balls,
            len(P),
            inputs=[
                self.grid.id,
                wp.array(P, dtype=wp.vec3d, device="cpu"),
                wp.zeros(len(P), dtype=wp.float64, device="cpu"),
                self.c,
                self.r,
                wp.array(search.astype(np.float32), dtype=float, device="cpu"),
                wp.array(cap, dtype=wp.float64, device="cpu"),
            ],
            outputs=[out],
            device="cpu",
        )
        return out.numpy()

    def nearest(self, P, cap):
        """(gap as ``gap``, index of the nearest ball or -1 where none is nearer than ``cap``)."""
        P = np.ascontiguousarray(P, dtype=np.float64)
        cap = np.broadcast_to(np.asarray(cap, dtype=np.float64), (len(P),)).copy()
        if self.n == 0 or len(P) == 0:
            return cap, np.full(len(P), -1, dtype=np.int64)
        out = wp.zeros(len(P), dtype=wp.float64, device="cpu")
        idx = wp.zeros(len(P), dtype=int, device="cpu")
        search = (cap + self.rmax) * 1.0001  # the float32 search radius, with room for its round-off
        wp.launch(
            KP.nearest_ball_gap,
            len(P),
            inputs=[
                self.grid.id,
                wp.array(P, dtype=wp.vec3d, device="cpu"),
                self.c,
                self.r,
                wp.array(search.astype(np.float32), dtype=float, device="cpu"),
                wp.array(cap, dtype=wp.float64, device="cpu"),
            ],
            outputs=[out, idx],
            device="cpu",
        )
        return out.numpy(), idx.numpy().astype(np.int64)


def _wall_candidates_linear(container, d, new_mask, rmin):
    """Exact spheres tangent to planes and balls of the diagram's edges/faces/balls that involve a
    new ball: plane + 3 balls, 2 planes + 2 balls, 3 planes + 1 ball; and cylinder + 3 objects."""
    planes = container.planes
    C, Rr = d.centers, d.radii
    out = []
    E = d.edge_balls
    E = E[new_mask[E].any(axis=1)] if len(E) else E
    F = d.faces
    F = F[new_mask[F].any(axis=1)] if len(F) else F
    S = np.nonzero(new_mask & (d.hidden_by < 0))[0]
    groups = []  # (rows list) per combination family
    for p in range(len(planes)):
        if len(E):
            groups.append([_rows_ball(C[E[:, k]], Rr[E[:, k]]) for k in range(3)] + [_rows_plane(np.repeat(planes[p][None], len(E), 0))])
    for p1, p2 in itertools.combinations(range(len(planes)), 2):
        if len(F):
            k = len(F)
            groups.append([_rows_ball(C[F[:, 0]], Rr[F[:, 0]]), _rows_ball(C[F[:, 1]], Rr[F[:, 1]]),
                           _rows_plane(np.repeat(planes[p1][None], k, 0)), _rows_plane(np.repeat(planes[p2][None], k, 0))])
    for trip in itertools.combinations(range(len(planes)), 3):
        if len(S):
            k = len(S)
            groups.append([_rows_ball(C[S], Rr[S])] + [_rows_plane(np.repeat(planes[p][None], k, 0)) for p in trip])
    for g in groups:
        c, t, ok = tangent_spheres(*_stack_rows(g))
        ok &= t >= rmin * (1 - 1e-9)
        out.append(c[ok])
    if container.cyl_radius is not None:
        groups = _cylinder_axis_groups(C, Rr, F, S, planes)
        for g in groups:
            c, t, ok = tangent_spheres(*_stack_rows(g))
            ok &= t >= rmin * (1 - 1e-9)  # larger than R: capped by the fit
            out.append(c[ok])
        out += _cylinder_wall_candidates(container, C, Rr, E, F, S, rmin)
    return np.concatenate(out) if out else np.zeros((0, 3))


def _plane_rows(pl, k):
    """Rows of plane ``pl`` (4,) repeated k times."""
    return _rows_plane(np.repeat(pl[None], k, 0))


def _cylinder_axis_groups(C, Rr, F, S, planes):
    """Row groups (N, 4, 5) of spheres centred on the cylinder axis (rows x = 0, y = 0) touching
    the two balls of a face, or a ball and a plane: in a cylinder not wider than the room between
    two objects the largest ball there sits on the axis (the wall touches it all round, t = R, a
    degenerate tangency that the wall root finder cannot see)."""
    def axis(k):
        A = np.zeros((2 * k, 5))
        A[:k, 0] = 1.0
        A[k:, 1] = 1.0
        return A[:k], np.zeros(k), A[k:], np.zeros(k)

    groups = []
    if len(F):
        ax, bx, ay, by = axis(len(F))
        groups.append([_rows_ball(C[F[:, 0]], Rr[F[:, 0]]), _rows_ball(C[F[:, 1]], Rr[F[:, 1]]), (ax, bx), (ay, by)])
    for p in range(len(planes)):
        if len(S):
            ax, bx, ay, by = axis(len(S))
            groups.append([_rows_ball(C[S], Rr[S]), _plane_rows(planes[p], len(S)), (ax, bx), (ay, by)])
    return groups


def _meridian_rows(c, dphi):
    """Rows (k, 5), (k,) of the planes through the z axis at the azimuths of centres ``c`` (k, 3)
    plus ``dphi`` (both half-planes: the wall root finder sees only rho)."""
    ph = np.arctan2(c[:, 1], c[:, 0]) + dphi
    A = np.zeros((len(c), 5))
    A[:, 0], A[:, 1] = -np.sin(ph), np.cos(ph)
    return A, np.zeros(len(c))


def _cylinder_wall_candidates(container, C, Rr, E, F, S, rmin, n_az=4):
    """Spheres inside and tangent to the cylinder wall (rho = R - t) and three objects: 3 balls
    (edges ``E``), 2 balls + a plane (faces ``F``), a ball (``S``) + a plane + a meridian half-plane
    (a one-parameter family otherwise: without it a lone ball -- the first, inscribed one -- has no
    candidate; near the axis, within R/4, the ends of the real t interval are searched too), 2 balls
    near the axis + a meridian (a stack on the axis of a narrow cylinder: the gaps beside it are
    rings, with no third ball to fix a point), and a ball + floor + top when those fix t = H/2 (a
    circle of the ball at distance r_b + H/2 in the mid-plane, cut by the ring rho = R - H/2).

    Returns a list of centre arrays (k, 3)."""
    R, planes = container.cyl_radius, container.planes
    tri = []
    Fa = F[(np.hypot(C[F, 0], C[F, 1]) < R / 4).all(axis=1)] if len(F) else F
    if len(E):
        tri.append(([_rows_ball(C[E[:, k]], Rr[E[:, k]]) for k in range(3)], False))
    for p in range(len(planes)):
        if len(F):
            tri.append(([_rows_ball(C[F[:, 0]], Rr[F[:, 0]]), _rows_ball(C[F[:, 1]], Rr[F[:, 1]]), _plane_rows(planes[p], len(F))], False))
    near = np.hypot(C[S, 0], C[S, 1]) < R / 4
    for j in range(n_az):
        for Sx, ends in ((S[near], True), (S[~near], False)):
            if len(Sx):
                mer = _meridian_rows(C[Sx], j * np.pi / n_az)
                for p in range(len(planes)):
                    tri.append(([_rows_ball(C[Sx], Rr[Sx]), _plane_rows(planes[p], len(Sx)), mer], ends))
        if len(Fa):
            tri.append(([_rows_ball(C[Fa[:, 0]], Rr[Fa[:, 0]]), _rows_ball(C[Fa[:, 1]], Rr[Fa[:, 1]]), _meridian_rows(C[Fa[:, 0]], j * np.pi / n_az)], True))
    out = []
    for g, ends in tri:  # ends: the meridian families near the axis (see _cylinder_variable_t)
        A3, B3 = _stack_rows(g)
        cc, _ = _cylinder_variable_t(A3, B3, R, rmin * (1 - 1e-9), container.inradius, ends=ends)
        out.append(cc)
    th = container.height / 2
    if len(S) and rmin * (1 - 1e-9) <= th < R * (1 - 1e-9):  # a ring, not the axis point (H = D)
        h2 = (Rr[S] + th) ** 2 - (C[S, 2] - th) ** 2
        s = S[h2 > 0]
        if len(s):
            m = np.column_stack([C[s, 0], C[s, 1], np.full(len(s), th)])
            n = np.tile([0.0, 0.0, 1.0], (len(s), 1))
            pc, _ = _cylinder_fixed_t(m, n, np.sqrt(h2[h2 > 0]), R - th)
            out.append(pc)
    return out


def _container_spheres(container, n_az=8):
    """Centres (k, 3) of the largest spheres that touch only the walls: for a box those tangent to
    four of its planes (in a slab thinner than the rest, the corners at half the thickness); for a
    cylinder the axis points touching the wall all round and the floor or the top (D <= H), and
    ``n_az`` points of the ring at mid-height touching floor, top and wall (H <= D).

    Dense with different radii starts from one inscribed ball; where that ball touches two opposite
    walls, no sphere tangent to it and three other objects exists, and these seed the packing."""
    if container.cyl_radius is None:
        combos = np.array(list(itertools.combinations(range(len(container.planes)), 4)))
        A, B = _rows_plane(container.planes[combos.reshape(-1)])
        c, t, ok = tangent_spheres(A.reshape(-1, 4, 5), B.reshape(-1, 4))
        return c[ok]
    R, H = container.cyl_radius, container.height
    out = []
    if 2 * R <= H:
        out.append([[0.0, 0.0, R], [0.0, 0.0, H - R]])
    if H <= 2 * R:
        a = np.arange(n_az) * (2 * np.pi / n_az)
        rho = R - H / 2
        out.append(np.column_stack([rho * np.cos(a), rho * np.sin(a), np.full(n_az, H / 2)]))
    return np.concatenate([np.asarray(o, dtype=np.float64) for o in out])


def _generator_rows(G, gens_c, gens_r, m, scaffold_nin):
    """Tangency rows for generator index sets ``G`` (N, k): a packed ball gives its ball row, a
    scaffold point (index < m, on the surface) the plane of its mesh face (inward normal), so that
    a sphere through the scaffold point becomes one tangent to the wall there.

    Returns (A (N, k, 5), B (N, k), wall (N, k) bool)."""
    c = gens_c[G]
    r = gens_r[G]
    A = np.empty(G.shape + (5,))
    A[..., :3] = -2.0 * c
    A[..., 3] = -2.0 * r
    A[..., 4] = 1.0
    B = r * r - (c * c).sum(-1)
    wall = G < m
    if wall.any():
        nin = scaffold_nin[G[wall]]
        A[wall] = np.concatenate([nin, -np.ones((len(nin), 1)), np.zeros((len(nin), 1))], axis=1)
        B[wall] = (nin * c[wall]).sum(-1)
    return A, B, wall


def _nearest_root(cen, t, ok, x):
    """Of the two roots per row, the one nearest ``x`` (N, 3); returns (centres, t, found)."""
    dist = np.where(ok, np.linalg.norm(cen - x[:, None, :], axis=2), np.inf)
    k = np.argmin(dist, axis=1)
    i = np.arange(len(x))
    return cen[i, k], t[i, k], np.isfinite(dist[i, k])


def _mesh_wall_tangent(container, A, B, wall, x0, iters=5):
    """Exact spheres tangent to the mesh wall and to the other rows (balls, a fixed radius).

    Each wall row is a plane; it starts as the plane of a scaffold point's face and is moved to the
    plane of the face at the closest surface point to the centre x (one wall row) or to the sphere's
    contact point on that plane, ``x - t n`` (several wall rows), ``iters`` times; after each move the
    four rows are solved exactly (``tangent_spheres``, the root nearest the previous centre). Where the contact stays on a face
    the result touches that face: tangent to the wall and to the balls of the other rows. Validity
    (inside, no overlap) is not assumed -- callers fit the ball at the returned centre.

    Args:
        A, B, wall: rows (N, 4, 5), right-hand sides (N, 4), which rows are wall planes (N, 4).
        x0: (N, 3) start (the root nearest it is taken first).

    Returns:
        (centres (N, 3), t (N,), found (N,) bool).
    """
    A = A.copy()
    B = B.copy()
    c, t, ok = tangent_spheres(A, B)
    x, tt, found = _nearest_root(c, t, ok, x0)
    wi, wj = np.nonzero(wall & found[:, None])
    single = (wall.sum(axis=1) == 1)[wi]
    for _ in range(iters):
        if len(wi) == 0:
            break
        n = A[wi, wj, :3]
        # one wall row: the closest point to the centre is the contact of a touching sphere;
        # several: each row follows its own contact (the closest point to x - t n)
        y = x[wi] - np.where(single, 0.0, tt[wi])[:, None] * n
        q, nin = container.closest(y)
        good = (nin != 0).any(axis=1)
        A[wi[good], wj[good], :3] = nin[good]
        B[wi[good], wj[good]] = (nin[good] * q[good]).sum(1)
        rows = np.unique(wi)
        c, t, ok = tangent_spheres(A[rows], B[rows])
        x2, t2, f2 = _nearest_root(c, t, ok, x[rows])
        x[rows[f2]] = x2[f2]
        tt[rows[f2]] = t2[f2]
        found[rows[~f2]] = False
        keep = found[wi]
        wi, wj, single = wi[keep], wj[keep], single[keep]
    return x, tt, found


def _mesh_candidates(container, d, new_mask, m, scaffold_nin, rmin, rcap):
    """Wall-tangent candidates in a mesh: every Voronoi vertex with a scaffold generator, with the
    scaffold points replaced by wall planes (tangent to the wall and the vertex's balls), and every
    edge with a scaffold generator at the fixed radius rmin (both roots); see ``_mesh_wall_tangent``."""
    out = []
    gens_c, gens_r = d.centers, d.radii
    if len(d.vertex_radii):
        vb = d.vertex_balls
        sel = new_mask[vb].any(1) & (vb < m).any(1) & (d.vertex_radii >= rmin)
        if sel.any():
            A, B, w = _generator_rows(vb[sel], gens_c, gens_r, m, scaffold_nin)
            x, t, f = _mesh_wall_tangent(container, A, B, w, d.vertex_centers[sel])
            out.append(x[f & (t >= rmin * (1 - 1e-9))])
    if len(d.edge_balls):
        eb = d.edge_balls
        sel = new_mask[eb].any(1) & (eb < m).any(1) & (eb >= m).any(1)
        if sel.any():
            A3, B3, w3 = _generator_rows(eb[sel], gens_c, gens_r, m, scaffold_nin)
            Af, Bf = _rows_fix(rmin, len(A3))
            A = np.concatenate([A3, Af[:, None]], axis=1)
            B = np.concatenate([B3, Bf[:, None]], axis=1)
            w = np.concatenate([w3, np.zeros((len(w3), 1), dtype=bool)], axis=1)
            c, t, ok = tangent_spheres(A, B)
            for k in range(2):  # start from each root
                if ok[:, k].any():
                    s = ok[:, k]
                    x, _, f = _mesh_wall_tangent(container, A[s], B[s], w[s], c[s, k])
                    out.append(x[f])
    return np.concatenate(out) if out else np.zeros((0, 3))


def _lap(phase, name, t0):
    t = time.perf_counter()
    phase[name] = phase.get(name, 0.0) + t - t0
    return t


def _pack_batched(
    container, rmin, rmax, algorithm, rng, progress, max_balls, batch_ratio, scaffold_n, mesh_push=False
):
    equal = rmin == rmax
    size = container.size
    tol = _TOL * size
    is_mesh = isinstance(container, MeshContainer)
    rcap = rmax if math.isfinite(rmax) else size
    if container.inradius is not None:
        rcap = min(rcap, container.inradius)
    scaffold_nin = None
    if is_mesh:
        scaffold, scaffold_nin = container.scaffold(scaffold_n, rng)
    elif algorithm == "dense":
        scaffold = np.zeros((0, 3))
    else:
        # about 12 generators across the largest side, and at least 4 across the smallest (a long
        # box 1 x 100 x 1 had 4 per long face: its diagram offered almost no candidate, and V
        # stopped at 18 balls filling 0.6%)
        thin = min(container.hi) if isinstance(container, Box) else min(container.diameter, container.height)
        scaffold = _boundary_scaffold(container, max(2 * rmin, min(size / 12, thin / 4)), rng)
    m = len(scaffold)
    balls_c = np.zeros((0, 3))
    balls_r = np.zeros(0)
    if m == 0:  # start from the largest inscribed ball
        # largest inscribed ball, moved off the symmetry centre by ~1e-3 of the size: exact mirror
        # symmetry makes five or more balls tangent to one empty sphere everywhere (degenerate
        # diagrams, many times slower to trace); the shift breaks it at a negligible cost
        r0 = rcap if not equal else rmin
        shift = rng.uniform(-1, 1, 3) * 1e-3 * size
        if container.cyl_radius is not None:
            shift[:2] *= 0.5
        c0 = container.center() + shift
        r_s = min(r0, float(container.clearance(c0[None])[0]) - tol)
        if r_s < rmin:
            # the shift costs up to 1e-3 of the size, more than rmin's margin when rmin is about
            # the inradius (cube 2, rmin 1 gave one ball of 0.998): the centre itself, and a ball
            # that fits rmin only to round-off raised to rmin, as the candidates below are
            c0 = container.center()
            clr0 = float(container.clearance(c0[None])[0])
            r_s = min(r0, clr0 - tol)
            if r_s < rmin and clr0 >= rmin - tol:
                r_s = rmin
        balls_c = c0[None]
        balls_r = np.array([r_s])
    d = None
    n_old = 0
    rows = []
    diag_mode = "build"
    pool = np.zeros((0, 3))
    pool_clr = np.zeros(0)
    phase = {}
    # the inscribed first ball counts in the first iteration (tested and accepted)
    first = len(balls_r)
    while len(balls_r) < max_balls:
        gens_c = np.concatenate([scaffold, balls_c])
        gens_r = np.concatenate([np.zeros(m), balls_r])
        cur = {"found": 0, "outside": 0, "tested": first, "accepted": first}
        first = 0
        tp = time.perf_counter()
        if len(gens_r) >= 1:
            d, mode_now = _diagram(d, gens_c, gens_r, n_old)
            diag_mode = mode_now if diag_mode != "insert+rebuild" else diag_mode
        tp = _lap(phase, "diagram", tp)
        new_mask = np.zeros(len(gens_r), dtype=bool)
        new_mask[n_old:] = True
        # candidates from the diagram: vertices involving new generators
        V = d.vertex_centers
        vnew = new_mask[d.vertex_balls].any(axis=1) if len(V) else np.zeros(0, dtype=bool)
        cand = [V[vnew]]
        cur["found"] += int(vnew.sum())
        if algorithm in ("VE", "dense") and len(d.edge_balls):
            enew = np.nonzero(new_mask[d.edge_balls].any(axis=1))[0]
            targets = [rmin] if equal else sorted({rmin, rcap})
            for tr in targets:
                if len(enew):
                    _, pts = d.edge_points_at_radius(tr, enew)
                    cand.append(pts)
                    cur["found"] += len(pts)
        if algorithm != "dense" and _narrow_cylinder(container, rmin):
            # a ball in a cylinder at most 4r wide may touch only the ball below (or above) and the
            # wall: no Voronoi vertex or edge point is such a centre (different radii: a ball of rmin)
            new_b = slice(max(n_old - m, 0), None)
            w = _cylinder_stack_candidates(container, balls_c[new_b], rmin, None if equal else balls_r[new_b])
            cand.append(w)
            cur["found"] += len(w)
        if algorithm == "dense" and not is_mesh:
            w = _wall_candidates_linear(container, d, new_mask, rmin)
            if not rows:
                w = np.concatenate([w, _container_spheres(container)])
            cand.append(w)
            cur["found"] += len(w)
        if algorithm == "dense" and is_mesh:
            w = _mesh_candidates(container, d, new_mask, m, scaffold_nin, rmin, rcap)
            cand.append(w)
            cur["found"] += len(w)
        Pn = np.concatenate([c.reshape(-1, 3) for c in cand])
        tp = _lap(phase, "candidates", tp)
        n_old = len(gens_r)
        if len(Pn) == 0 and len(pool) == 0:
            break
        if len(Pn) < 2_000_000:
            # duplicates to 1e-12 (as ever for sizes >= 1: finer than a float there from ~1e4 on), and
            # to 1e-12 of the size below 1 (1e-12 was 5e-5 of a 2e-8 cube)
            Pn = np.unique(np.round(Pn, max(12, 12 - math.floor(math.log10(size)))), axis=0)
        if not is_mesh and algorithm != "dense":
            # a vertex or edge point off the slab's mid-plane never fits a ball in a slab exactly 2r
            # thick (or 2 rmin thick, or less than 2 rmax): move each candidate the least to where a
            # ball of radius rmin fits the walls (those where it already fits stay where they are)
            Pn = container.clip_centres(Pn, rmin)
        index = _BallIndex(balls_c, balls_r)
        # the wall does not move: a candidate's clearance is queried once, when it is found
        if is_mesh:
            clr_n, away = container.query(Pn)
        else:
            clr_n = container.clearance(Pn)
        outside = clr_n <= 0
        cur["outside"] += int(outside.sum())
        Pn, clr_n = Pn[~outside], clr_n[~outside]
        if is_mesh and algorithm == "dense" and mesh_push and len(Pn):
            away = away[~outside]
            rho_n = np.minimum(np.minimum(index.gap(Pn, rcap), clr_n), rcap) - tol
            Pn, _, clr_n = _mesh_push(
                container, index, balls_c, Pn, rho_n, clr_n, away, rcap, tol, return_clearance=True
            )
        P = np.concatenate([pool, Pn])
        clr = np.concatenate([pool_clr, clr_n])
        gap = index.gap(P, rcap)
        rho = np.minimum(np.minimum(gap, clr), rcap) - tol
        keep = rho >= rmin * (1 - 1e-12) - tol
        if equal:
            keep = rho >= rmin - tol
        # the fit keeps tol in hand, so a ball that fits rmin only to round-off comes out a few
        # 1e-10 below it: radii are raised to rmin exactly (an overlap of at most 1e-12 rmin)
        P, rho = P[keep], np.maximum(rho[keep], rmin)
        pool, pool_clr = P, clr[keep]  # candidates stay candidates until something takes their room
        tp = _lap(phase, "fit", tp)
        cur["tested"] += len(P)
        if len(P) == 0:
            rows.append(cur)
            break
        if equal:
            rho = np.full(len(P), rmin)
            order = np.argsort(-np.minimum(gap[keep] if not is_mesh else rho, 1e300), kind="stable")
        else:
            order = np.argsort(-rho, kind="stable")
        lim = rho[order[0]] * batch_ratio
        acc_c, acc_r = [], []
        for i in order:
            if rho[i] < lim or len(balls_r) + len(acc_r) >= max_balls:
                break
            p = P[i]
            if acc_c:
                dd = np.linalg.norm(np.asarray(acc_c) - p, axis=1) - np.asarray(acc_r) - rho[i]
                if (dd < -tol).any():
                    continue
            acc_c.append(p)
            acc_r.append(rho[i])
        cur["accepted"] += len(acc_r)
        rows.append(cur)
        if not acc_r:
            break
        balls_c = np.concatenate([balls_c, np.asarray(acc_c)])
        balls_r = np.concatenate([balls_r, np.asarray(acc_r)])
        _lap(phase, "accept", tp)
        progress(f"iteration {len(rows)}: {len(balls_r)} balls (+{len(acc_r)}), {len(P)} candidates")
    if first:  # max_balls 1: the inscribed ball is the whole packing
        rows.append({"found": 0, "outside": 0, "tested": first, "accepted": first})
    return balls_c, balls_r, scaffold, rows, diag_mode, phase


def _mesh_push(container, index, balls_c, P, rho, clr, away, rcap, tol, steps=12, alpha=0.5, decay=0.75,
               return_clearance=False):
    """Local search for the largest ball around each candidate (ProtoSphere-like): move the centre
    away from its nearest obstacle -- the mesh wall (closest point by ``wp.Mesh``) or the nearest
    packed ball -- by ``alpha * fit`` with ``alpha`` shrinking by ``decay`` per step; keep the best
    fit seen. Voronoi vertices of surface points and balls underestimate the wall between surface
    samples; this recovers the ball that actually touches the wall.

    Returns (centres, fits) with fits = min(gap, clearance, rcap) - tol at the returned centres
    (never smaller than the input ``rho``)."""
    best_p, best_r, best_c = P.copy(), rho.copy(), clr.copy()
    cur = P.copy()
    gap, near = index.nearest(cur, rcap)
    a = alpha
    for _ in range(steps):
        fit = np.minimum(np.minimum(gap, clr), rcap)
        to_ball = (gap < clr) & (near >= 0)
        u = away.copy()
        if to_ball.any():
            dv = cur[to_ball] - balls_c[near[to_ball]]
            nv = np.linalg.norm(dv, axis=1, keepdims=True)
            u[to_ball] = np.where(nv > 0, dv / np.maximum(nv, 1e-300), 0.0)
        move = (gap < rcap) | (clr < rcap)  # capped ones are done
        if not move.any():
            break
        cur = cur + (a * np.maximum(fit, 0.0) * move)[:, None] * u
        clr, away = container.query(cur)
        gap, near = index.nearest(cur, rcap)
        r2 = np.minimum(np.minimum(gap, clr), rcap) - tol
        better = r2 > best_r
        best_p[better] = cur[better]
        best_r[better] = r2[better]
        best_c[better] = clr[better]
        a *= decay
    if return_clearance:
        return best_p, best_r, best_c
    return best_p, best_r


def _boundary_scaffold(container, h, rng):
    """Zero-radius start generators on the boundary of a box or cylinder, about one per h^2, drawn
    uniformly at random (a regular grid makes the diagram degenerate and slow to trace)."""
    if isinstance(container, Box):
        L = container.hi
        pts = []
        for a in range(3):
            b, c = [k for k in range(3) if k != a]
            k = max(4, int(round(L[b] * L[c] / h**2)))
            for side in (0.0, L[a]):
                p = np.empty((k, 3))
                p[:, a] = side
                p[:, b] = rng.uniform(0, L[b], k)
                p[:, c] = rng.uniform(0, L[c], k)
                pts.append(p)
        return np.concatenate(pts)
    R, H = container.cyl_radius, container.height
    k = max(8, int(round(2 * np.pi * R * H / h**2)))
    a = rng.uniform(0, 2 * np.pi, k)
    pts = [np.column_stack([R * np.cos(a), R * np.sin(a), rng.uniform(0, H, k)])]
    k = max(4, int(round(np.pi * R * R / h**2)))
    for z in (0.0, H):
        rr = R * np.sqrt(rng.uniform(0, 1, k))
        a = rng.uniform(0, 2 * np.pi, k)
        pts.append(np.column_stack([rr * np.cos(a), rr * np.sin(a), np.full(k, z)]))
    return np.concatenate(pts)


# ----------------------------------------------------------------------------------------------
# public entry point


def pack(
    container: Box | Cylinder | MeshContainer,
    *,
    radius: float | None = None,
    rmin: float | None = None,
    rmax: float | None = None,
    algorithm: Literal["V", "VE", "dense"] = "dense",
    seed: int = 0,
    max_balls: int = 10_000_000,
    batch_ratio: float = 0.7,
    scaffold_points: int = 1500,
    quiet: bool = True,
    histogram_bins: int = 20,
    mesh_push: bool = False,
) -> PackResult:
    """Pack balls into ``container``.

    Args:
        container: a ``Box``, ``Cylinder`` or ``MeshContainer``.
        radius: equal radii [length]; or ``rmin`` and ``rmax`` (default unbounded) for different radii.
        algorithm: ``"V"``, ``"VE"`` or ``"dense"`` (see the module docstring).
        seed: random seed (mesh scaffolding); the box and cylinder packings are deterministic.
        max_balls: stop after this many balls (at least 1).
        batch_ratio: in batched iterations, accept candidates with radius >= ratio * the largest.
        scaffold_points: number of surface generators for a mesh (1500: the bunny at diagonal 100
            with rmin 0.9 covers 0.786 with 1500, 0.785 with 3000 or 800; time ~ proportional).
        mesh_push: dense, mesh: also push each new candidate away from its nearest obstacle
            (``_mesh_push``, ProtoSphere-like). Off by default: the exact wall-tangent candidates
            give the same coverage (bunny 0.785 vs 0.783) in 0.8x the time.
        quiet: no progress line on stderr.

    Returns:
        PackResult with the packed balls and stats: count, volume_fraction, seconds, radius
        histogram and per-iteration counts (found, outside, tested, accepted; thesis Fig. 7.2).

    Raises:
        ValueError: for bad radii, an unknown algorithm, max_balls < 1, a negative seed, a
            container smaller than a ball, or a run that placed no ball (the message names the
            radius and the largest inscribed ball).
        RuntimeError: if the balls' volume exceeds the container's (a bug: never silently).
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
    if isinstance(max_balls, bool) or not isinstance(max_balls, (int, np.integer)) or max_balls < 1:
        raise ValueError(f"max_balls must be a whole number >= 1, got {max_balls!r}")
    if not isinstance(container, (Box, Cylinder, MeshContainer)):
        raise ValueError(f"container must be a Box, Cylinder or MeshContainer, got {type(container).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a whole number >= 0, got {seed!r}")
    rmin, rmax = _check_radii(container, radius, rmin, rmax)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    progress = _Progress(quiet, algorithm)
    mode = "sequential"
    if algorithm == "dense" and rmin == rmax and not isinstance(container, MeshContainer):
        C, rows = _pack_lowest_best(container, rmin, progress, max_balls)
        Rr = np.full(len(C), rmin)
        scaffold = np.zeros((0, 3))
        phase = {}
    else:
        C, Rr, scaffold, rows, mode, phase = _pack_batched(
            container, rmin, rmax, algorithm, rng, progress, max_balls, batch_ratio, scaffold_points,
            mesh_push,
        )
    progress.done()
    if len(Rr) == 0 and container.inradius is not None and container.inradius >= rmin * (1 - 1e-12):
        # V/VE: no Voronoi vertex of the boundary generators fits rmin when rmin is about the
        # inradius (cube 2, rmin 1): the one ball that fits is the inscribed one at the centre
        C = container.center()[None]
        Rr = np.array([max(rmin, min(rmax, container.inradius))])
        rows = list(rows) + [{"found": 0, "outside": 0, "tested": 1, "accepted": 1}]
    if len(Rr) == 0:
        raise ValueError(_no_ball_message(container, rmin, algorithm))
    secs = time.perf_counter() - t0
    vol = float((4.0 / 3.0) * np.pi * (Rr**3).sum())
    if not vol <= container.volume * (1 + 1e-9):
        # balls that are inside and do not overlap cannot fill more than the container: a broken
        # container volume (a mesh whose enclosed volume was misjudged) or a validity bug
        raise RuntimeError(
            f"volume fraction {vol / container.volume:.6g} > 1: {len(Rr)} balls of total volume {vol:.6g} in "
            f"a container of volume {container.volume:.6g} ({container.describe()}); please report this"
        )
    lo, hi = float(Rr.min()), float(Rr.max())  # at least one ball (checked above)
    counts, edges = np.histogram(Rr, bins=histogram_bins if hi > lo else 1, range=(lo, hi if hi > lo else lo + 1e-12))
    stats = {
        "container": container.describe(),
        "algorithm": algorithm,
        "radius": [rmin, rmax if math.isfinite(rmax) else None],
        "seed": seed,
        "count": int(len(Rr)),
        "volume_fraction": vol / container.volume,
        "ball_volume": vol,
        "container_volume": container.volume,
        "seconds": secs,
        "scaffold_count": int(len(scaffold)),
        "diagram_updates": mode,
        "phase_seconds": {k: round(v, 3) for k, v in phase.items()},
        "radius_histogram": {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]},
        "iterations": rows,
    }
    if isinstance(container, MeshContainer):
        stats["mesh_repairs"] = list(container.repairs)
    return PackResult(np.ascontiguousarray(C, dtype=np.float64), np.ascontiguousarray(Rr, dtype=np.float64), scaffold, stats)
