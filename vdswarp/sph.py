"""SPH simulation of polydisperse balls on Warp: model (static), state (per step), solver (launches).

Usage::

    from vdswarp.sph import SPHModel, SPHSolver, WATER, lattice_block

    x, r = lattice_block((0, 0, 0), (0.1, 0.02, 0.2), radius=0.005)
    model = SPHModel(WATER, box=((0, 0, 0), (0.5, 0.02, 0.3)), device="cpu")
    state = model.state(x, radii=r)
    solver = SPHSolver(model)
    for _ in range(100):
        solver.step(state, state, WATER.dt)      # in place; or ping-pong two states
    positions = state.positions.numpy()          # (n, 3) [m]

Units are SI throughout, z is up (gravity ``(0, 0, -9.81)`` m/s^2 by default).

Smoothing length of polydisperse balls: ``h_i = kappa r_i`` with ``kappa = smoothing_length /
particle_radius`` of the parameters, and a pair uses ``h_ij = (h_i + h_j) / 2`` (symmetric, so pair
forces are equal and opposite). Default masses: ``m_i = particle_mass (r_i / particle_radius)^3``,
i.e. proportional to volume; ``particle_mass = None`` means ``rest_density (2 r)^3 / f`` (the mass of the
cube a ball fills on a simple cubic lattice of spacing ``2 r``, divided by the Poly6 lattice sum so
that such a lattice starts at rest density: see :attr:`SPHParams.reference_mass`).

Presets (:class:`SPHParams`):

=====================  =====================  ============================  ===============================
parameter              ``FLUIDS_V2``          Code 5.3 / Fluids v.2 source  ``WATER``
=====================  =====================  ============================  ===============================
smoothing_length [m]   0.01                   SPH_SMOOTHRADIUS 0.01 m       4 x 0.85 r
particle_radius [m]    0.00295 (= PDIST / 2)  SPH_PRADIUS 0.04 (see note)   0.005
particle_mass [kg]     2.0543e-4              SPH_PMASS 0.205 (see note)    lattice at rest_density
rest_density [kg/m^3]  600                    SPH_RESTDENSITY 600           1000
viscosity [Pa s]       1e-4                   SPH_VISC 0.0001               2.0 (numerical)
eos                    linear                 p = INTSTIFF (rho - rho0)     tait, gamma 7
stiffness [m^2/s^2]    1.0                    SPH_INTSTIFF 1.0              (unused)
sound_speed [m/s]      (unused)                                             20
accel_limit [m/s^2]    200                    SPH_LIMIT 200                 0 (off)
dt [s]                 0.003                  Fluids m_DT 0.003             2e-4
spacing [m]            0.0059                 SPH_PDIST 0.0059 m            2 r
=====================  =====================  ============================  ===============================

Notes on Code 5.3: its ``SPH_SIMSCALE = 0.004`` converts Fluids' world units to metres; every value
above is already in metres, so positions here are SI and no scale is applied. ``SPH_PMASS = 0.205``
is labelled kg in the thesis but Fluids v.2's source sets 0.00020543 kg, which with
``SPH_PDIST = 0.0059`` m gives a lattice density of 1000 kg/m^3: we read it as 0.205 g. The thesis's
``SPH_PRADIUS = 0.04`` is four times the smoothing radius, impossible for an SPH particle (Fluids'
source has 0.004 m, used only for its wall penalty); the ball radius of the preset is therefore half
the particle spacing, so a lattice at ``PDIST`` spacing has touching balls. ``INTSTIFF``, ``LIMIT`` and
``DT`` are not in Code 5.3 and come from Fluids v.2's defaults. Fluids' walls are penalty springs
(``EXTSTIFF``/``EXTDAMP``); ours are the projection-and-reflection walls of ``kernels/collide.py``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import warp as wp

from . import _warp
from .kernels import collide as _collide
from .kernels import integrate as _integrate
from .kernels import sph as _sph

__all__ = [
    "SPHParams",
    "FLUIDS_V2",
    "WATER",
    "PRESETS",
    "Cylinder",
    "SPHModel",
    "SPHState",
    "SPHSolver",
    "Emitter",
    "apply_boundaries",
    "load_mesh",
    "lattice_block",
    "random_block",
    "sample_radii",
]

MeshSide = Literal["outside", "inside", "two-sided"]
_MESH_MODES = {"outside": 1, "inside": 2, "two-sided": 3}

#: a radius specification: a float [m], ``(r_min, r_max)`` uniform [m], or ``f(rng, n) -> radii``
RadiusSpec = float | tuple[float, float] | Callable[[np.random.Generator, int], np.ndarray]


# --------------------------------------------------------------------------------------------------
# parameters
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SPHParams:
    """SPH material and integration parameters (SI units); see the module docstring's table.

    Attributes:
        smoothing_length: kernel support ``h`` [m] of a ball of radius ``particle_radius``.
        particle_radius: reference ball radius [m]; ``kappa = smoothing_length / particle_radius``.
        particle_mass: mass [kg] of a reference ball, or None for ``rest_density (2 r)^3``.
        rest_density: ``rho0`` [kg/m^3].
        viscosity: dynamic viscosity ``mu`` [Pa s] of the Müller viscosity term.
        eos: ``"linear"`` (Fluids: ``p = stiffness (rho - rho0)``) or ``"tait"``
            (``p = rho0 c^2 / gamma ((rho / rho0)^gamma - 1)``).
        stiffness: linear EOS constant [m^2/s^2] (Fluids' INTSTIFF).
        sound_speed: Tait ``c`` [m/s].
        tait_gamma: Tait exponent.
        clamp_negative_pressure: clamp pressures at 0 (no tension at a free surface).
        gravity: [m/s^2].
        accel_limit: clamp of |SPH acceleration| [m/s^2] (Fluids' SPH_LIMIT); 0 = off.
        speed_limit: clamp of |velocity| [m/s]; 0 = off.
        restitution: wall restitution coefficient in [0, 1].
        resting_factor: resting-contact threshold in units of ``|a| dt`` (``a``: a ball's total
            acceleration, SPH plus gravity): a ball approaching a wall slower than
            ``resting_factor |a| dt`` (the speed a resting ball gains in a step) gets restitution
            0, so a ball at rest on a wall keeps no bounce velocity; 0 disables it.
        friction: wall Coulomb friction coefficient >= 0.
        dt: suggested time step [s].
        spacing: suggested initial lattice spacing [m] (None: ``2 particle_radius``).
    """

    smoothing_length: float = 0.017
    particle_radius: float = 0.005
    particle_mass: float | None = None
    rest_density: float = 1000.0
    viscosity: float = 0.01
    eos: Literal["linear", "tait"] = "tait"
    stiffness: float = 1.0
    sound_speed: float = 20.0
    tait_gamma: float = 7.0
    clamp_negative_pressure: bool = True
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    accel_limit: float = 0.0
    speed_limit: float = 0.0
    restitution: float = 0.0
    friction: float = 0.0
    resting_factor: float = 2.0
    dt: float = 2.0e-4
    spacing: float | None = None

    def __post_init__(self):
        for name in ("smoothing_length", "particle_radius", "rest_density", "dt"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"SPHParams.{name} must be a positive number, got {v!r}")
        nonneg = ("viscosity", "stiffness", "sound_speed", "accel_limit", "speed_limit", "friction")
        for name in (*nonneg, "resting_factor"):
            v = getattr(self, name)
            if not (v >= 0.0):
                raise ValueError(f"SPHParams.{name} must be >= 0, got {v!r}")
        if self.eos not in ("linear", "tait"):
            raise ValueError(f"SPHParams.eos must be 'linear' or 'tait', got {self.eos!r}")
        if not 0.0 <= self.restitution <= 1.0:
            raise ValueError(f"SPHParams.restitution must be in [0, 1], got {self.restitution!r}")
        if self.particle_mass is not None and not self.particle_mass > 0.0:
            raise ValueError(f"SPHParams.particle_mass must be positive or None, got {self.particle_mass!r}")
        if len(self.gravity) != 3:
            raise ValueError(f"SPHParams.gravity must have 3 components, got {self.gravity!r}")

    @property
    def kappa(self) -> float:
        """Smoothing length over ball radius (dimensionless)."""
        return self.smoothing_length / self.particle_radius

    @property
    def lattice_spacing(self) -> float:
        """Initial lattice spacing [m]."""
        return self.spacing if self.spacing is not None else 2.0 * self.particle_radius

    @property
    def reference_mass(self) -> float:
        """Mass [kg] of a ball of radius ``particle_radius``.

        Default (``particle_mass=None``): ``rest_density (2 r)^3 / f`` where ``f`` is the Poly6
        lattice sum ``sum_k (2 r)^3 W(|k| 2 r, h)`` over a simple cubic lattice of spacing ``2 r``,
        so that the interior of such a lattice of touching balls starts exactly at rest density.
        """
        if self.particle_mass is not None:
            return self.particle_mass
        return self.rest_density * (2.0 * self.particle_radius) ** 3 / _lattice_sum(self.kappa)

    def replace(self, **changes) -> SPHParams:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


def _lattice_sum(kappa: float) -> float:
    """``sum_k d^3 W_poly6(|k| d, h)`` over the cubic lattice of spacing ``d = 2`` with ``h = kappa``."""
    m = int(math.ceil(kappa / 2.0))
    k = np.arange(-m, m + 1, dtype=np.float64)
    g = np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3) * 2.0
    r2 = (g * g).sum(axis=1)
    h2 = kappa * kappa
    w = np.where(r2 < h2, 315.0 / (64.0 * math.pi * kappa**9) * (h2 - r2) ** 3, 0.0)
    return float(8.0 * w.sum())


#: Fluids v.2 as the thesis set it up (Code 5.3), in SI units; see the module docstring.
FLUIDS_V2 = SPHParams(
    smoothing_length=0.01,
    particle_radius=0.0059 / 2.0,
    particle_mass=2.0543e-4,
    rest_density=600.0,
    viscosity=1.0e-4,
    eos="linear",
    stiffness=1.0,
    clamp_negative_pressure=False,
    gravity=(0.0, 0.0, -9.8),
    accel_limit=200.0,
    dt=0.003,
    spacing=0.0059,
)

#: weakly compressible water (Tait, c = 20 m/s) for 5 mm balls; dt = 0.24 h / c. The viscosity is
#: numerical, not water's 1e-3 Pa s: weakly compressible SPH needs dissipation of the order of
#: Monaghan's artificial viscosity (``nu ~ alpha h c / 8``, alpha ~ 0.05) to stay stable; scale it
#: with ``h`` when changing the resolution.
WATER = SPHParams(
    smoothing_length=4.0 * 0.85 * 0.005,
    particle_radius=0.005,
    rest_density=1000.0,
    viscosity=2.0,
    eos="tait",
    sound_speed=20.0,
    clamp_negative_pressure=True,
    dt=2.0e-4,
)

PRESETS: dict[str, SPHParams] = {"fluids_v2": FLUIDS_V2, "water": WATER}


# --------------------------------------------------------------------------------------------------
# meshes
# --------------------------------------------------------------------------------------------------
def _edge_defects(faces: np.ndarray) -> tuple[int, int]:
    """(boundary edges, non-manifold edges) of a triangle list (n, 3)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts == 1).sum()), int((counts > 2).sum())


def _edge_pairs(faces: np.ndarray):
    """The two faces of every edge of a closed manifold triangle list (n, 3).

    Returns (fa, fb, same), each (n * 3 / 2,): the faces on either side of each edge and whether
    they run it in the same direction (windings that disagree)."""
    d = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)  # directed edges, 3 per face
    s = np.sort(d, axis=1)
    o = np.lexsort((s[:, 1], s[:, 0])).reshape(-1, 2)  # each edge exactly twice (closed, manifold)
    i, j = o[:, 0], o[:, 1]
    return i // 3, j // 3, d[i, 0] == d[j, 0]


def _orient_parts(n: int, fa, fb, same):
    """Connected parts and a consistent winding of each: union-find with parity over the face
    adjacency, vectorised (each round hooks every root to its smallest neighbouring root, then
    pointer jumping), so a mixed winding is repaired without a Python loop over faces.

    Returns (part (n,) a root face per face, flip (n,) bool faces to reverse so that every part is
    wound consistently, orientable: False if some part admits no consistent winding)."""
    parent = np.arange(n)
    par = np.zeros(n, dtype=bool)  # flip of a face relative to its parent
    while True:
        while True:  # pointer jumping: parent becomes the root, par the flip relative to it
            pp = parent[parent]
            if np.array_equal(pp, parent):
                break
            par = par ^ par[parent]
            parent = pp
        ra, rb = parent[fa], parent[fb]
        m = ra != rb
        if not m.any():
            break
        p = same[m] ^ par[fa[m]] ^ par[fb[m]]  # relative flip of the two roots
        hi, lo = np.maximum(ra[m], rb[m]), np.minimum(ra[m], rb[m])
        o = np.lexsort((lo, hi))
        hi, lo, p = hi[o], lo[o], p[o]
        first = np.r_[True, hi[1:] != hi[:-1]]
        parent[hi[first]] = lo[first]
        par[hi[first]] = p[first]
    return parent, par, bool(np.all((par[fa] ^ par[fb]) == same))


def _winding_numbers(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Generalised winding numbers of points (p, 3) about a closed triangle surface (t, 3, 3):
    solid angles of van Oosterom and Strackee (1983); 1 inside an outward surface, 0 outside."""
    w = np.zeros(len(points))
    step = max(1, 400_000 // max(len(tri), 1))
    for s in range(0, len(points), step):
        p = points[s : s + step, None, :]
        a, b, c = tri[None, :, 0] - p, tri[None, :, 1] - p, tri[None, :, 2] - p
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        det = np.einsum("ijk,ijk->ij", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ijk,ijk->ij", a, b) * lc + np.einsum("ijk,ijk->ij", b, c) * la
               + np.einsum("ijk,ijk->ij", c, a) * lb)
        w[s : s + step] = np.arctan2(det, den).sum(axis=1) / (2 * np.pi)
    return w


def _orient_closed(v: np.ndarray, faces: np.ndarray, name: str):
    """Orient a closed manifold mesh so that its winding number is 1 inside and 0 outside.

    Each connected part is wound consistently, then made to face outward if it lies inside an
    even number of other parts and inward (a cavity) if odd: the even-odd rule of the parts,
    whatever their orientation in the file (a box holding an inward box stays hollow; a box holding
    an outward box becomes hollow too). Refused: a part with no consistent winding or no volume,
    and parts that cross each other (points of one both inside and outside another: sample
    vertices and face centroids, so a crossing none of them sees goes undetected).

    Args:
        v: vertices (m, 3); faces: (n, 3) of a closed manifold mesh; name: for the messages.

    Returns:
        (faces (n, 3), repairs: one line per repair, empty if the mesh was already oriented so).

    Raises:
        ValueError: naming the file, when no consistent orientation exists.
    """
    n = len(faces)
    fa, fb, same = _edge_pairs(faces)
    root, flip, orientable = _orient_parts(n, fa, fb, same)
    if not orientable:
        raise ValueError(f"{name}: mesh is not orientable (no consistent face winding exists, as on a "
                         "Klein bottle): it has no inside")
    _, part = np.unique(root, return_inverse=True)
    k = int(part.max()) + 1
    size = np.bincount(part, minlength=k)
    of = np.where(flip[:, None], faces[:, ::-1], faces)  # consistent within each part
    tri = v[of]
    cen = np.zeros((k, 3))
    np.add.at(cen, part, tri.mean(axis=1))
    cen /= size[:, None]
    t = tri - cen[part][:, None, :]
    vol = np.bincount(part, weights=np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])) / 6.0,
                      minlength=k)
    lo = np.full((k, 3), np.inf)
    hi = np.full((k, 3), -np.inf)
    np.minimum.at(lo, part, tri.min(axis=1))
    np.maximum.at(hi, part, tri.max(axis=1))
    ext = (hi - lo).max(axis=1)
    flat = np.nonzero(np.abs(vol) <= 1e-12 * ext**3)[0]
    if len(flat):
        raise ValueError(f"{name}: a closed part of the mesh ({size[flat[0]]} faces) encloses no volume: "
                         "its inside is undefined")
    depth = np.zeros(k, dtype=int)  # the number of other parts that hold a part
    for i in range(k if k > 1 else 0):
        fi = np.nonzero(part == i)[0]
        fs = fi[:: max(1, len(fi) // 2000)]  # vertices and centroids of at most ~2000 faces
        pts = np.concatenate([v[np.unique(of[fs])], tri[fs].mean(axis=1)])
        near = ~((hi[i] < lo).any(axis=1) | (hi < lo[i]).any(axis=1))  # bounding boxes that meet
        near[i] = False
        for j in np.nonzero(near)[0]:
            w = np.sign(vol[j]) * _winding_numbers(pts, tri[part == j])
            inside, outside = int((w > 0.75).sum()), int((w < 0.25).sum())
            if inside and outside:
                raise ValueError(
                    f"{name}: mesh is self-intersecting (two of its {k} closed parts cross each other): "
                    "its inside is undefined; repair it first (e.g. a boolean union in MeshLab or Blender)"
                )
            depth[i] += inside > 0
    turn = np.sign(vol) != np.where(depth % 2 == 0, 1.0, -1.0)  # parts to reverse as a whole
    final = flip ^ turn[part]
    c = np.bincount(part, weights=flip, minlength=k).astype(int)
    mixed = (c > 0) & (c < size)  # parts whose faces disagreed in the file
    r = np.bincount(part, weights=final, minlength=k).astype(int)
    repairs = []
    if mixed.any():
        repairs.append(f"reversed {int(r[mixed].sum())} of {n} faces whose winding disagreed with their "
                       "neighbours'")
    t_out, t_in = int((turn & ~mixed & (depth % 2 == 0)).sum()), int((turn & ~mixed & (depth % 2 == 1)).sum())
    if t_out:
        repairs.append("turned the inside-out mesh outward" if k == 1
                       else f"turned {t_out} inside-out closed part(s) of {k} outward")
    if t_in:
        repairs.append(f"turned {t_in} closed part(s) lying inside another to face inward (cavities: "
                       "even-odd rule)")
    return np.where(final[:, None], faces[:, ::-1], faces), repairs


def load_mesh(
    source,
    *,
    require_closed: bool = True,
    scale: float = 1.0,
    translate: Sequence[float] = (0.0, 0.0, 0.0),
    up_axis: Literal["z", "y"] = "z",
):
    """Load and validate a triangle mesh (OBJ/PLY/STL/OFF via trimesh, or a ``trimesh.Trimesh``).

    Vertices are merged by position (OBJ files split them by normal), degenerate faces dropped, and
    a closed mesh is oriented so that its winding number is 1 inside and 0 outside: each connected
    part wound consistently and facing outward, or inward where it lies inside an odd number of
    other parts (a cavity; the even-odd rule, see ``_orient_closed``). What was changed is listed,
    one line per repair, in ``mesh.metadata["mesh_repairs"]`` (empty when nothing was).

    Args:
        source: a path or a ``trimesh.Trimesh``.
        require_closed: raise if the mesh is not closed (watertight, manifold).
        scale: uniform scale applied to the vertices (after the up-axis rotation).
        translate: translation [m] applied last.
        up_axis: ``"y"`` rotates a y-up file to z-up (x, y, z) -> (x, -z, y).

    Returns:
        A ``trimesh.Trimesh``.

    Raises:
        ValueError: naming the file when it cannot be read, has no triangles, (with
            ``require_closed``) has boundary or non-manifold edges, or is closed but cannot be
            oriented (a part with no consistent winding or no volume, parts crossing each other).
    """
    import trimesh

    name = str(source) if not isinstance(source, trimesh.Trimesh) else "<trimesh.Trimesh>"
    if isinstance(source, trimesh.Trimesh):
        mesh = trimesh.Trimesh(np.asarray(source.vertices), np.asarray(source.faces), process=False)
    else:
        path = Path(source)
        if not path.is_file():
            raise ValueError(f"{path}: no such mesh file")
        try:
            loaded = trimesh.load(str(path), process=False, skip_materials=True)
        except Exception as e:  # trimesh raises many types for bad files
            raise ValueError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
        if isinstance(loaded, trimesh.Scene):
            verts, faces, off = [], [], 0
            for node in loaded.graph.nodes_geometry:
                transform, gname = loaded.graph[node]
                g = loaded.geometry[gname]
                if not hasattr(g, "faces"):
                    continue
                verts.append(trimesh.transform_points(np.asarray(g.vertices), transform))
                faces.append(np.asarray(g.faces) + off)
                off += len(g.vertices)
            if not verts:
                raise ValueError(f"{path}: mesh file holds no triangles")
            mesh = trimesh.Trimesh(np.vstack(verts), np.vstack(faces), process=False)
        elif isinstance(loaded, trimesh.Trimesh):
            mesh = trimesh.Trimesh(np.asarray(loaded.vertices), np.asarray(loaded.faces), process=False)
        else:
            raise ValueError(f"{path}: not a triangle mesh ({type(loaded).__name__})")
    if len(mesh.faces) == 0:
        raise ValueError(f"{name}: mesh has no triangles")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        k = int(np.nonzero(bad)[0][0])
        raise ValueError(f"{name}: vertex {k + 1} has a non-finite coordinate {v[k].tolist()} "
                         f"({int(bad.sum())} such vertices)")
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if up_axis == "y":
        v = np.asarray(mesh.vertices)
        mesh.vertices = np.column_stack([v[:, 0], -v[:, 2], v[:, 1]])
    elif up_axis != "z":
        raise ValueError(f"up_axis must be 'z' or 'y', got {up_axis!r}")
    mesh.vertices = np.asarray(mesh.vertices) * float(scale) + np.asarray(translate, dtype=np.float64)
    boundary, nonmanifold = _edge_defects(np.asarray(mesh.faces))
    closed = boundary == 0 and nonmanifold == 0
    if require_closed and not closed:
        raise ValueError(
            f"{name}: mesh is not closed ({boundary} boundary edges, {nonmanifold} non-manifold edges); "
            "inside/outside is undefined, so mesh_side 'outside'/'inside' cannot use it "
            "(repair it, or use mesh_side='two-sided' for an open shell)"
        )
    repairs = []
    if closed:
        v = np.asarray(mesh.vertices, dtype=np.float64)
        faces, repairs = _orient_closed(v, np.asarray(mesh.faces), name)
        if repairs:
            mesh = trimesh.Trimesh(np.asarray(mesh.vertices), faces, process=False)
    mesh.metadata["mesh_repairs"] = repairs
    return mesh


# --------------------------------------------------------------------------------------------------
# model and state
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Cylinder:
    """A z-axis cylinder wall with a floor: centre ``(cx, cy)`` [m], radius [m], z range [m]."""

    center: tuple[float, float]
    radius: float
    z_min: float
    z_max: float
    closed_top: bool = False


def _vec3(v, name) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ValueError(f"{name} must be 3 finite numbers, got {v!r}")
    return a


class SPHModel:
    """Static description of an SPH scene: parameters, boundaries, device.

    Args:
        params: :class:`SPHParams` (e.g. :data:`WATER`, :data:`FLUIDS_V2`).
        ground: height [m] of a ground plane ``z >= ground`` (None: no ground).
        planes: extra half-spaces ``(normal, offset)``: balls keep ``normal . x >= offset + r``.
        box: ``(lo, hi)`` corners [m] of an axis-aligned container box.
        cylinder: a :class:`Cylinder` container.
        mesh: a mesh path or ``trimesh.Trimesh`` (loaded through :func:`load_mesh`; pass a mesh you
            loaded yourself to transform it).
        mesh_side: ``"outside"`` (solid obstacle), ``"inside"`` (closed container) or
            ``"two-sided"`` (open shell); the first two require a closed mesh.
        domain: ``(lo, hi)`` [m] of the region balls move in, to size the hash grid (default: the
            union of box, cylinder and mesh bounds).
        device: Warp device (``"cpu"``, ``"cuda:0"``; None: CUDA when present).
    """

    def __init__(
        self,
        params: SPHParams = WATER,
        *,
        ground: float | None = None,
        planes: Sequence[tuple[Sequence[float], float]] = (),
        box: tuple[Sequence[float], Sequence[float]] | None = None,
        cylinder: Cylinder | None = None,
        mesh=None,
        mesh_side: MeshSide = "outside",
        domain: tuple[Sequence[float], Sequence[float]] | None = None,
        device: str | None = None,
    ):
        if not isinstance(params, SPHParams):
            raise ValueError(f"params must be an SPHParams, got {type(params).__name__}")
        self.params = params
        self.device = _warp.resolve_device(device)
        self.kappa = params.kappa
        bounds = []

        plane_rows = []
        if ground is not None:
            plane_rows.append((0.0, 0.0, 1.0, float(ground)))
        for k, pl in enumerate(planes):
            try:
                n, d = pl
            except (TypeError, ValueError):
                raise ValueError(f"planes[{k}] must be (normal, offset), got {pl!r}") from None
            n = _vec3(n, f"planes[{k}] normal")
            ln = np.linalg.norm(n)
            if ln == 0.0:
                raise ValueError(f"planes[{k}] normal is zero")
            plane_rows.append((*(n / ln), float(d) / ln))
        self.planes = np.asarray(plane_rows, dtype=np.float64).reshape(-1, 4)

        self.box = None
        if box is not None:
            lo, hi = _vec3(box[0], "box lo"), _vec3(box[1], "box hi")
            if not (hi > lo).all():
                raise ValueError(f"box hi must exceed lo on every axis, got lo={lo}, hi={hi}")
            self.box = (lo, hi)
            bounds.append((lo, hi))

        self.cylinder = cylinder
        if cylinder is not None:
            if not cylinder.radius > 0 or not cylinder.z_max > cylinder.z_min:
                raise ValueError(f"cylinder needs radius > 0 and z_max > z_min, got {cylinder!r}")
            c = np.asarray(cylinder.center, dtype=np.float64)
            bounds.append(
                (
                    np.array([c[0] - cylinder.radius, c[1] - cylinder.radius, cylinder.z_min]),
                    np.array([c[0] + cylinder.radius, c[1] + cylinder.radius, cylinder.z_max]),
                )
            )

        if mesh_side not in _MESH_MODES:
            raise ValueError(f"mesh_side must be one of {sorted(_MESH_MODES)}, got {mesh_side!r}")
        self.mesh_side = mesh_side
        self.mesh = None  # trimesh.Trimesh
        self.wp_mesh = None
        if mesh is not None:
            self.mesh = load_mesh(mesh, require_closed=(mesh_side != "two-sided"))
            self.wp_mesh = wp.Mesh(
                points=wp.array(
                    np.asarray(self.mesh.vertices, dtype=np.float32), dtype=wp.vec3, device=self.device
                ),
                indices=wp.array(
                    np.asarray(self.mesh.faces, dtype=np.int32).reshape(-1), dtype=int, device=self.device
                ),
            )
            bounds.append((np.asarray(self.mesh.bounds[0]), np.asarray(self.mesh.bounds[1])))

        if domain is not None:
            lo, hi = _vec3(domain[0], "domain lo"), _vec3(domain[1], "domain hi")
            if not (hi > lo).all():
                raise ValueError(f"domain hi must exceed lo on every axis, got lo={lo}, hi={hi}")
            self.domain = (lo, hi)
        elif bounds:
            self.domain = (np.min([b[0] for b in bounds], axis=0), np.max([b[1] for b in bounds], axis=0))
        else:
            self.domain = None

        self.boundaries = self._make_boundaries()

    def _make_boundaries(self) -> _collide.Boundaries:
        b = _collide.Boundaries()
        rows = self.planes if len(self.planes) else np.zeros((1, 4))
        b.planes = wp.array(rows.astype(np.float32), dtype=wp.vec4, device=self.device)
        b.num_planes = len(self.planes)
        b.box_enabled = 0 if self.box is None else 1
        lo, hi = self.box if self.box is not None else (np.zeros(3), np.ones(3))
        b.box_lo = wp.vec3(*lo)
        b.box_hi = wp.vec3(*hi)
        cy = self.cylinder
        b.cyl_enabled = 0 if cy is None else 1
        b.cyl_center = wp.vec2(*(cy.center if cy else (0.0, 0.0)))
        b.cyl_radius = float(cy.radius) if cy else 1.0
        b.cyl_z0 = float(cy.z_min) if cy else 0.0
        b.cyl_z1 = float(cy.z_max) if cy else 1.0
        b.cyl_closed_top = int(bool(cy.closed_top)) if cy else 0
        b.mesh = self.wp_mesh.id if self.wp_mesh is not None else wp.uint64(0)
        b.mesh_mode = _MESH_MODES[self.mesh_side] if self.wp_mesh is not None else 0
        b.restitution = float(self.params.restitution)
        b.friction = float(self.params.friction)
        b.rest_speed = 0.0  # SPHSolver.step sets resting_factor |g| dt
        return b

    def default_masses(self, radii) -> np.ndarray:
        """Masses [kg] (n,) proportional to volume: ``particle_mass (r / particle_radius)^3``."""
        r = np.asarray(radii, dtype=np.float64)
        return self.params.reference_mass * (r / self.params.particle_radius) ** 3

    def state(
        self, positions, *, velocities=None, radii=None, masses=None, capacity: int | None = None
    ) -> SPHState:
        """A new :class:`SPHState` on the model's device.

        Args:
            positions: [m], shape (n, 3).
            velocities: [m/s], shape (n, 3) (default zero).
            radii: [m], shape (n,) or a scalar (default ``params.particle_radius``).
            masses: [kg], shape (n,) (default :meth:`default_masses`).
            capacity: room for balls added later by emitters (default n).
        """
        x = np.asarray(positions, dtype=np.float64).reshape(-1, 3) if np.size(positions) else np.zeros((0, 3))
        n = len(x)
        if radii is None:
            radii = self.params.particle_radius
        r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (n,)).copy()
        v = np.zeros((n, 3)) if velocities is None else np.asarray(velocities, dtype=np.float64).reshape(n, 3)
        m = (
            self.default_masses(r)
            if masses is None
            else np.broadcast_to(np.asarray(masses, dtype=np.float64), (n,)).copy()
        )
        _check_balls(x, v, r, m)
        cap = n if capacity is None else int(capacity)
        if cap < n:
            raise ValueError(f"capacity {cap} is smaller than the number of balls {n}")
        s = SPHState(cap, self.device)
        s.append(x, v, r, m)
        return s


def _check_balls(x, v, r, m):
    if len(x) == 0:
        return
    for name, a in (("positions", x), ("velocities", v), ("radii", r), ("masses", m)):
        bad = ~np.isfinite(a).reshape(len(a), -1).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{name}[{i}] is not finite: {a[i]}")
    if len(r) and (r <= 0).any():
        i = int(np.argmax(r <= 0))
        raise ValueError(f"radii[{i}] must be positive, got {r[i]!r}")
    if len(m) and (m <= 0).any():
        i = int(np.argmax(m <= 0))
        raise ValueError(f"masses[{i}] must be positive, got {m[i]!r}")


class SPHState:
    """Per-step state of ``count`` balls (buffers of ``capacity``) on one device.

    The properties return views of the first ``count`` entries, so ``state.positions.numpy()``
    reads and ``state.positions.assign(array)`` writes in place:

    - ``positions`` [m], ``velocities`` [m/s]: ``wp.array(dtype=wp.vec3)``, shape (n,) (numpy (n, 3))
    - ``radii`` [m], ``masses`` [kg]: ``wp.array(dtype=float)``, shape (n,)
    - ``density`` [kg/m^3], ``pressure`` [Pa]: shape (n,), written by :meth:`SPHSolver.step` for
      the positions the step started from.

    After changing radii, call :meth:`radii_changed` (it updates ``max_radius``, which sizes the
    neighbour search).
    """

    def __init__(self, capacity: int, device: str):
        self.capacity = int(capacity)
        self.device = device
        self.count = 0
        self.max_radius = 0.0
        c = max(self.capacity, 1)
        self._x = wp.zeros(c, dtype=wp.vec3, device=device)
        self._v = wp.zeros(c, dtype=wp.vec3, device=device)
        self._r = wp.zeros(c, dtype=float, device=device)
        self._m = wp.zeros(c, dtype=float, device=device)
        self._rho = wp.zeros(c, dtype=float, device=device)
        self._p = wp.zeros(c, dtype=float, device=device)
        self._views_count = -1
        self._views = ()

    def _view(self, k: int) -> wp.array:
        # views of the first ``count`` entries, cached: creating a wp.array view costs microseconds,
        # which adds up at GPU step rates
        if self._views_count != self.count:
            n = self.count
            self._views = tuple(a[:n] for a in (self._x, self._v, self._r, self._m, self._rho, self._p))
            self._views_count = n
        return self._views[k]

    positions = property(lambda self: self._view(0), doc="positions [m], (n,) vec3")
    velocities = property(lambda self: self._view(1), doc="velocities [m/s], (n,) vec3")
    radii = property(lambda self: self._view(2), doc="radii [m], (n,)")
    masses = property(lambda self: self._view(3), doc="masses [kg], (n,)")
    density = property(lambda self: self._view(4), doc="densities [kg/m^3], (n,)")
    pressure = property(lambda self: self._view(5), doc="pressures [Pa], (n,)")

    def append(self, positions, velocities, radii, masses) -> None:
        """Add balls (numpy arrays (k, 3), (k, 3), (k,), (k,) in SI units) after the current ones."""
        x = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
        k = len(x)
        if k == 0:
            return
        if self.count + k > self.capacity:
            raise ValueError(f"state capacity {self.capacity} exceeded: {self.count} + {k} balls")
        a, b = self.count, self.count + k
        self._x[a:b].assign(x)
        self._v[a:b].assign(np.asarray(velocities, dtype=np.float32).reshape(k, 3))
        r = np.asarray(radii, dtype=np.float32).reshape(k)
        self._r[a:b].assign(r)
        self._m[a:b].assign(np.asarray(masses, dtype=np.float32).reshape(k))
        self.count = b
        self.max_radius = max(self.max_radius, float(r.max()))

    def radii_changed(self) -> None:
        """Recompute ``max_radius`` after radii were written directly."""
        self.max_radius = float(self.radii.numpy().max()) if self.count else 0.0

    def copy_from(self, other: SPHState) -> None:
        """Make this state equal to ``other`` (same device; capacity must suffice)."""
        if other.count > self.capacity:
            raise ValueError(f"state capacity {self.capacity} < {other.count} balls")
        n = other.count
        for dst, src in (
            (self._x, other._x),
            (self._v, other._v),
            (self._r, other._r),
            (self._m, other._m),
            (self._rho, other._rho),
            (self._p, other._p),
        ):
            if n:
                wp.copy(dst, src, count=n)
        self.count = n
        self.max_radius = other.max_radius

    def clone(self) -> SPHState:
        """An independent copy with the same capacity."""
        s = SPHState(self.capacity, self.device)
        s.copy_from(self)
        return s


# --------------------------------------------------------------------------------------------------
# solver
# --------------------------------------------------------------------------------------------------
class SPHSolver:
    """Launches the SPH kernels for an :class:`SPHModel`.

    Args:
        model: the scene.
        max_grid_dim: upper bound of the hash grid's cells per axis.
    """

    def __init__(self, model: SPHModel, *, max_grid_dim: int = 128):
        self.model = model
        self.max_grid_dim = int(max_grid_dim)
        p = model.params
        self._eos = 1 if p.eos == "tait" else 0
        self._tait_b = p.rest_density * p.sound_speed**2 / p.tait_gamma
        self._grid = None
        self._grid_dims = None
        self._accel = None
        self._accel_buf = None
        self._gravity = wp.vec3(*p.gravity)
        self._clamp = int(p.clamp_negative_pressure)
        self._g = float(np.linalg.norm(p.gravity))

    def _grid_for(self, cell: float) -> wp.HashGrid:
        dom = self.model.domain
        if dom is None:
            dims = (64, 64, 64)
        else:
            ext = (dom[1] - dom[0]) + 2.0 * cell
            dims = tuple(int(min(self.max_grid_dim, max(1, math.ceil(e / cell)))) for e in ext)
        if self._grid is None or dims != self._grid_dims:
            self._grid = wp.HashGrid(*dims, device=self.model.device)
            self._grid_dims = dims
        return self._grid

    def _scratch(self, n: int) -> wp.array:
        if self._accel is None or self._accel_buf.shape[0] < n:
            self._accel_buf = wp.zeros(max(n, 1024), dtype=wp.vec3, device=self.model.device)
            self._accel = None
        if self._accel is None or self._accel.shape[0] != n:
            self._accel = self._accel_buf[:n]
        return self._accel

    def compute_density(self, state: SPHState) -> None:
        """Compute ``state.density`` and ``state.pressure`` for the current positions."""
        n = state.count
        if n == 0:
            return
        p = self.model.params
        h_max = self.model.kappa * state.max_radius
        grid = self._grid_for(h_max)
        grid.build(state.positions, h_max)
        wp.launch(
            _sph.compute_density_pressure,
            dim=n,
            inputs=[
                grid.id,
                state.positions,
                state.radii,
                state.masses,
                self.model.kappa,
                h_max,
                p.rest_density,
                self._eos,
                p.stiffness,
                self._tait_b,
                p.tait_gamma,
                self._clamp,
            ],
            outputs=[state.density, state.pressure],
            device=self.model.device,
        )

    def step(self, state_in: SPHState, state_out: SPHState, dt: float) -> None:
        """Advance ``state_in`` by ``dt`` [s] into ``state_out`` (which may be ``state_in``).

        Launches: hash-grid build, density + pressure, pair forces, integration with all
        boundaries. Writes ``state_in.density``/``pressure``. A separate ``state_out`` gets the
        radii and masses of ``state_in`` copied (device copies).
        """
        n = state_in.count
        if state_out is not state_in:
            if state_out.capacity < n:
                raise ValueError(f"state_out capacity {state_out.capacity} < {n} balls")
            if n:
                wp.copy(state_out._r, state_in._r, count=n)
                wp.copy(state_out._m, state_in._m, count=n)
            state_out.count = n
            state_out.max_radius = state_in.max_radius
        if n == 0:
            return
        p = self.model.params
        dev = self.model.device
        # the resting threshold of later apply_boundaries calls (the kernel uses each ball's |a|)
        self.model.boundaries.rest_speed = p.resting_factor * self._g * float(dt)
        self.compute_density(state_in)
        h_max = self.model.kappa * state_in.max_radius
        accel = self._scratch(n)
        wp.launch(
            _sph.eval_forces,
            dim=n,
            inputs=[
                self._grid.id,
                state_in.positions,
                state_in.velocities,
                state_in.radii,
                state_in.masses,
                state_in.density,
                state_in.pressure,
                self.model.kappa,
                h_max,
                p.viscosity,
            ],
            outputs=[accel],
            device=dev,
        )
        wp.launch(
            _integrate.integrate_and_collide,
            dim=n,
            inputs=[
                state_in.positions,
                state_in.velocities,
                accel,
                state_in.radii,
                self._gravity,
                float(dt),
                p.accel_limit,
                p.speed_limit,
                self.model.boundaries,
                p.resting_factor,
            ],
            outputs=[state_out.positions, state_out.velocities],
            device=dev,
        )

    @property
    def accelerations(self) -> wp.array | None:
        """SPH accelerations [m/s^2] (n,) of the last :meth:`step` (before the limiter and gravity)."""
        return self._accel

    def apply_boundaries(self, state: SPHState, *, prev_positions=None) -> None:
        """Apply all walls of the model to ``state`` in place (no SPH forces, no integration).

        Args:
            state: positions and velocities are corrected in place.
            prev_positions: positions [m] (n, 3) before the last move (``wp.array`` of vec3 or
                numpy); with them the mesh test sweeps each ball's path so it cannot tunnel, and
                the cylinder knows each ball's side. Without them only the closest-point push-out runs.

        Resting contacts get restitution 0 below the threshold of the last :meth:`step`
        (``resting_factor |g| dt``; none before the first step).
        """
        apply_boundaries(self.model, state, prev_positions=prev_positions)


def apply_boundaries(model: SPHModel, state: SPHState, *, prev_positions=None) -> None:
    """Module-level form of :meth:`SPHSolver.apply_boundaries` (for code that has no solver)."""
    n = state.count
    if n == 0:
        return
    use_prev = 0
    prev = state.positions
    if prev_positions is not None:
        use_prev = 1
        if isinstance(prev_positions, wp.array):
            prev = prev_positions
        else:
            a = np.asarray(prev_positions, dtype=np.float32).reshape(-1, 3)
            prev = wp.array(a, dtype=wp.vec3, device=model.device)
        if prev.shape[0] != n:
            raise ValueError(f"prev_positions must have {n} rows, got {prev.shape[0]}")
    wp.launch(
        _collide.collide_particles,
        dim=n,
        inputs=[model.boundaries, prev, use_prev, state.radii],
        outputs=[state.positions, state.velocities],
        device=model.device,
    )


# --------------------------------------------------------------------------------------------------
# emitters and initial blocks
# --------------------------------------------------------------------------------------------------
def sample_radii(spec: RadiusSpec, n: int, rng: np.random.Generator) -> np.ndarray:
    """Radii [m] (n,) from a spec: a float, ``(r_min, r_max)`` (uniform) or ``f(rng, n)``."""
    if callable(spec):
        r = np.asarray(spec(rng, n), dtype=np.float64).reshape(n)
    elif np.ndim(spec) == 0:
        r = np.full(n, float(spec))
    else:
        lo, hi = (float(s) for s in spec)
        if not 0 < lo <= hi:
            raise ValueError(f"radius range must satisfy 0 < r_min <= r_max, got {spec!r}")
        r = rng.uniform(lo, hi, n)
    if n and not (np.isfinite(r).all() and (r > 0).all()):
        raise ValueError(f"radius spec {spec!r} gave a non-positive or non-finite radius")
    return r


def lattice_block(
    lo, hi, *, radius: float, spacing: float | None = None, jitter: float = 0.0, seed: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Balls of one radius on a simple cubic lattice filling the box ``[lo, hi]`` [m].

    Centres sit at ``lo + r + k * spacing`` (default spacing ``2 r``, touching balls) and no ball
    crosses ``hi``. ``jitter`` [m] adds a uniform random offset in ``[-jitter, jitter]`` per axis.

    Returns:
        (positions [m] (n, 3), radii [m] (n,)).
    """
    lo, hi = _vec3(lo, "lo"), _vec3(hi, "hi")
    if not radius > 0:
        raise ValueError(f"radius must be positive, got {radius!r}")
    s = 2.0 * radius if spacing is None else float(spacing)
    if not s > 0:
        raise ValueError(f"spacing must be positive, got {spacing!r}")
    axes = []
    for k in range(3):
        m = int(math.floor((hi[k] - lo[k] - 2.0 * radius) / s + 1e-9)) + 1
        if hi[k] - lo[k] < 2.0 * radius:
            m = 0
        axes.append(lo[k] + radius + s * np.arange(max(m, 0)))
    g = np.meshgrid(*axes, indexing="ij")
    x = np.column_stack([a.reshape(-1) for a in g])
    if jitter > 0 and len(x):
        x = x + np.random.default_rng(seed).uniform(-jitter, jitter, x.shape)
    return x, np.full(len(x), float(radius))


def random_block(
    lo, hi, count: int, *, radius: RadiusSpec, seed: int | None = None, max_tries: int = 200
) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``count`` non-overlapping balls placed at random inside the box ``[lo, hi]`` [m].

    Radii are drawn from ``radius`` (see :func:`sample_radii`) and sorted largest first; each ball
    gets ``max_tries`` random centres (checked against a cell grid) before it is dropped.

    Returns:
        (positions [m] (k, 3), radii [m] (k,)) with ``k <= count``; no two balls overlap and all
        lie inside the box.
    """
    lo, hi = _vec3(lo, "lo"), _vec3(hi, "hi")
    rng = np.random.default_rng(seed)
    radii = np.sort(sample_radii(radius, int(count), rng))[::-1]
    if len(radii) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    cell = 2.0 * radii.max()
    cells: dict[tuple[int, int, int], list[int]] = {}
    xs, rs = [], []
    for r in radii:
        if (hi - lo < 2 * r).any():
            continue
        for _ in range(max_tries):
            c = rng.uniform(lo + r, hi - r)
            key = tuple(np.floor(c / cell).astype(int))
            ok = True
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for dz in (-1, 0, 1):
                        for j in cells.get((key[0] + dx, key[1] + dy, key[2] + dz), ()):
                            if np.sum((xs[j] - c) ** 2) < (rs[j] + r) ** 2:
                                ok = False
                                break
                        if not ok:
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                cells.setdefault(key, []).append(len(xs))
                xs.append(c)
                rs.append(r)
                break
    return np.asarray(xs).reshape(-1, 3), np.asarray(rs)


@dataclass
class Emitter:
    """A Fluids-like emitter: balls leave ``position`` along ``direction`` within a cone.

    Args:
        position: nozzle centre [m].
        direction: mean emission direction (normalised internally).
        spread: cone half-angle [degrees].
        rate: balls per second [1/s].
        speed: emission speed [m/s].
        radius: radius spec (see :func:`sample_radii`).
        nozzle_radius: balls start at a random point of a disc of this radius [m] across the
            direction (0: the nozzle centre).
        seed: random seed.

    Balls emitted in one step are staggered along the direction by ``speed`` times their sub-step
    age. Keep the jet no denser than the fluid, ``rate <= speed * pi * nozzle_radius^2 / (2 r)^3``:
    a jet packed above rest density bursts apart under its own pressure and splashes.
    """

    position: Sequence[float]
    direction: Sequence[float] = (0.0, 0.0, -1.0)
    spread: float = 0.0
    rate: float = 100.0
    speed: float = 1.0
    radius: RadiusSpec = 0.005
    nozzle_radius: float = 0.0
    seed: int | None = None
    _carry: float = field(default=0.0, init=False, repr=False)
    _rng: np.random.Generator | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        self.position = _vec3(self.position, "Emitter position")
        d = _vec3(self.direction, "Emitter direction")
        if np.linalg.norm(d) == 0:
            raise ValueError("Emitter direction must not be zero")
        self.direction = d / np.linalg.norm(d)
        if not 0.0 <= self.spread < 90.0:
            raise ValueError(f"Emitter spread must be in [0, 90) degrees, got {self.spread!r}")
        if not (self.rate >= 0 and self.speed >= 0 and self.nozzle_radius >= 0):
            raise ValueError("Emitter rate, speed and nozzle_radius must be >= 0")
        self._rng = np.random.default_rng(self.seed)

    def _basis(self):
        d = self.direction
        a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = np.cross(d, a)
        u /= np.linalg.norm(u)
        return u, np.cross(d, u)

    def sample(self, dt: float, model: SPHModel):
        """The balls emitted during a step of ``dt`` [s]: (positions, velocities, radii, masses)."""
        self._carry += self.rate * dt
        k = int(self._carry)
        self._carry -= k
        rng = self._rng
        u, w = self._basis()
        ages = (np.arange(k) + rng.random(k)) / max(self.rate, 1e-30)
        ages = np.minimum(ages, dt)
        cos_max = math.cos(math.radians(self.spread))
        cz = rng.uniform(cos_max, 1.0, k)  # uniform on the spherical cap
        phi = rng.uniform(0.0, 2 * math.pi, k)
        sz = np.sqrt(np.maximum(0.0, 1.0 - cz * cz))
        dirs = (
            cz[:, None] * self.direction + (sz * np.cos(phi))[:, None] * u + (sz * np.sin(phi))[:, None] * w
        )
        rad = self.nozzle_radius * np.sqrt(rng.random(k))
        ang = rng.uniform(0.0, 2 * math.pi, k)
        x = (
            self.position
            + (rad * np.cos(ang))[:, None] * u
            + (rad * np.sin(ang))[:, None] * w
            + dirs * (self.speed * ages)[:, None]
        )
        v = dirs * self.speed
        r = sample_radii(self.radius, k, rng)
        return x, v, r, model.default_masses(r)

    def emit(self, state: SPHState, dt: float, model: SPHModel) -> int:
        """Append the balls of one step of ``dt`` [s] to ``state`` (up to its capacity); returns how many."""
        x, v, r, m = self.sample(dt, model)
        k = min(len(x), state.capacity - state.count)
        if k > 0:
            state.append(x[:k], v[:k], r[:k], m[:k])
        return k
