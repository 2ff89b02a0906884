"""Granular simulation of polydisperse balls: SPH on Warp, the Voronoi diagram every step, no overlaps.

One :meth:`GranularSolver.step` of length ``dt`` [s] (thesis section 6.2, Figure 6.11), in this order:

1. ``sph``: ``params.sph_substeps`` SPH substeps on the model's device (walls and meshes inside
   each substep, as in :mod:`vdswarp.sph`).
2. ``to_host``: positions and velocities to the CPU (float64 copies).
3. ``diagram``: the Voronoi diagram of the balls at their new positions, ``Diagram.update`` of the
   previous one when the voronoi module offers it, else :func:`vdswarp.voronoi.build`
   (:func:`update_diagram`). Its faces (neighbour pairs) plus each hidden ball's container are the
   contact candidates.
4. ``resolve`` (Warp kernels of ``kernels/granular.py`` on the CPU device, float64 positions; the
   diagram lives on the CPU, so the pairs never leave it):

   a. *first contact* (``first_contact_toi`` / ``_owner`` / ``_move``, one thread per pair, then per
      ball): every candidate pair with ``d < r_i + r_j`` at the end of the motion, or whose linear
      relative motion passes closer than contact on the way (fast balls through each other: two
      balls at 10 m/s head-on swapped sides unseen), gets the time of impact ``tau`` of the
      step's motion (the point C where the balls touch, Figure 6.11); each ball takes its earliest
      contact (atomic min over its pairs), moves back along its motion to it,
      ``x = p + tau (x_1 - p)``, and the rest of its motion is projected on the contact's tangent
      plane (it slides on, so a ball resting on others never freezes);
   b. *separation* (``separate_gauss_seidel``): pairs that still overlap (a slide is second-order
      into the neighbour, or a move created a new contact) are pushed ``gap`` apart along their
      normal in projected Gauss-Seidel sweeps over the pairs, sorted bottom-up along gravity; each
      ball moved is put back inside the walls at once (the model's own wall functions, swept from
      the step's start), and when a wall holds one ball of a pair the other takes the rest. The
      first ``GranularParams.shock_sweeps`` sweeps (default ``max_iterations // 2``) use shock
      propagation (of two balls the lower one holds still, so a resting heap is lifted in one
      sweep instead of being squeezed into the floor), then inverse-mass weights. Measured
      trade-off (one-off runs of ``python scenes/cube.py --num-frames 300 --seed S`` with the
      parameter set, energy and centre of mass read back from the USD; 250 balls 1:10, frames
      140-300): with the default the settled pile
      kept jiggling (frame-to-frame speeds 3-5 mm/s) and its centre of mass crept up 11.92 ->
      11.98 mm (+6.6e-4 J/kg); with ``shock_sweeps=0`` it rests 0.24 mm lower, its centre of mass
      constant to 0.002 mm (-4e-5 J/kg, 0.7 mm/s). Seeds 1 and 2 of the same scene: -7.3e-4 /
      +4.2e-4 J/kg with the default, -5.4e-4 / +1.6e-4 with 0 (piles 0.1-0.3 mm lower, runs up to
      ~2x slower: more sweeps); on a 150-ball pile over frames 40-100, 0 fluctuates by +-3e-5
      J/kg while the default settles monotonically (-1.5e-4). Neither removes the creep of some
      seeds: the default is kept. Sweeps stop when one changes nothing: every pair is then below
      ``tolerance * r_min / 2`` at float32 positions (the device's precision);
   c. *velocities* (``contact_impulses_gauss_seidel``): for every pair that was in contact the
      relative velocity is reflected about the contact normal with restitution ``e`` and Coulomb
      friction ``mu`` (sequential equal and opposite impulses: momentum is conserved, energy never
      gained by a single contact), a few sweeps until no contact approaches. Each sweep first
      reflects the balls touching a wall (within ``gap``) off it, so the floor stops a pile at
      the velocity level too.

   *Resting contacts and energy* (a decision, after piles in the cube and cylinder scenes kept
   rising and resting balls exported 0.2 m/s): a contact approaching slower than
   ``resting_factor |a| dt`` (``a`` the ball's acceleration in the step, SPH plus gravity, default
   factor 2; a pair takes the larger of its balls) is *resting* and gets restitution 0, with the
   walls as with the balls (``kernels/collide.py``, ``resting_restitution``): bouncing the speed one
   step of forcing gave a ball at rest left it an upward velocity it never moved with. And the
   walls are in the velocity solve: without them the floor only stopped the bottom layer, the
   balls above kept their downward speed while 4a-4b lifted them back to contact, so each step put
   potential energy back that the kinetic energy had not paid for (a pile that never rests). The
   position pushes of 4a-4b themselves change no velocity. What is left: SPH pressure inside a
   dense pile (density above ``rest_density``) still gives resting balls velocities of about
   ``|a_sph| dt`` that the contact solve only removes along contact normals, so exported speeds in
   deep 1:10 piles stay above their frame-to-frame motion (cube: rms 0.016 vs 0.0025 m/s).
5. ``walls``: the model's walls and meshes re-applied on the device (swept from the step's start
   positions); then a certificate on a ``wp.HashGrid`` (``kernels/granular.py``, depths in float64)
   lists every pair still overlapping by more than ``tolerance * r_min``; if there are any, pairs
   the candidates did not hold are added (``stats["missed_pairs"]``: pairs that already overlapped
   at the positions the diagram was built on without being its neighbours -- not a failure: in
   the diagram of balls a third ball that overlaps both deeply can cover the whole boundary
   between two overlapping balls, so they share no face; seen in the landing 10,000-ball
   cylinder scene, 0 in the small test scenes; ``stats["new_pairs"]``: contacts the resolution's
   own moves made) and 4b-4c run again (up to
   ``max_outer`` rounds; the second half of them aims at contact instead of the ``gap``, which a
   lattice exactly as wide as its box has no room for: it was reverted every step). With diagram
   candidates that do not converge so (balls moving several radii per step cross paths the
   diagram of the end positions does not show) the resolution runs once more from the SPH
   positions, adding every pair that the motion lets meet a ball still overlapping
   (:func:`_swept_pairs`, ``stats["regrid"]``). Balls
   that still cannot be separated return to their start positions (``stats["reverted"]``), which
   were overlap-free, and the hash grid certifies again after each return (a ball put back can
   overlap one that moved into its place), so the step always ends with no overlap beyond
   tolerance as long as it started without one.
6. ``to_device``: positions and velocities back; then the energy cap (``GranularParams.energy_cap``,
   :func:`cap_energy`, timed as ``resolve``): where the step raised kinetic plus gravitational
   energy (the contact phase pushing up balls the SPH motion had pressed together: a few 1e-4
   J/kg in some frames of a settling 1:10 cube pile, in 28 of 60 frames of one run) the gain is
   taken from the kinetic energy of the balls the contact phase or the walls moved, one factor on
   their velocities (``stats["energy_removed"]`` [J]). It removes what those balls' kinetic energy
   can pay; a resting ball lifted by a push keeps the potential energy it gained.

Per-phase wall times accumulate in :attr:`GranularSolver.timers` (:class:`PhaseTimers`).

Usage::

    from vdswarp.granular import GranularParams, GranularSolver, granular_sph_params
    from vdswarp.sph import SPHModel, random_block

    x, r = random_block((-0.02, -0.02, 0.0), (0.02, 0.02, 0.1), 300, radius=(0.002, 0.004), seed=0)
    model = SPHModel(granular_sph_params(0.003), box=((-0.05, -0.05, 0.0), (0.05, 0.05, 0.2)), device="cpu")
    state = model.state(x, radii=r)
    solver = GranularSolver(model, GranularParams(restitution=0.3, friction=0.3))
    for _ in range(10):
        stats = solver.step(state, 0.004)      # in place
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import warp as wp

from . import _warp
from .kernels import granular as _kg
from .sph import FLUIDS_V2, SPHModel, SPHParams, SPHSolver, SPHState
from .voronoi import _in_sorted

__all__ = [
    "GranularParams",
    "GranularSolver",
    "PhaseTimers",
    "granular_sph_params",
    "resolve_overlaps",
    "update_diagram",
    "candidate_pairs",
    "max_overlap",
    "kinetic_energy",
]

PHASES = ("sph", "to_host", "diagram", "resolve", "walls", "to_device")


@dataclass(frozen=True)
class GranularParams:
    """Controls of the granular step.

    Attributes:
        restitution: ball-ball restitution coefficient ``e`` in [0, 1].
        friction: ball-ball Coulomb friction coefficient ``mu`` >= 0.
        sph_substeps: SPH substeps per granular step (each ``dt / sph_substeps``).
        tolerance: largest overlap left, relative to the smallest radius (1e-6).
        max_iterations: Gauss-Seidel separation sweeps per round before another round, and after
            ``max_outer`` rounds stuck balls return to their start positions.
        shock_sweeps: how many of those sweeps use shock propagation (the lower ball of a pair
            holds still); None (default): ``max_iterations // 2``; 0: inverse-mass weights only
            (calmer settled piles, see the module docstring).
        max_outer: rounds of walls + re-separation (a converged step stops early). 8 were too
            few for a landing 10,000-ball column: the rounds switched to the contact target after 4
            and stalled at a few pairs, and most landing steps reverted 5,000-8,600 balls (frozen);
            with 24 (the gap for 12 rounds) every landing step converged in at most 9.
        velocity_passes: Gauss-Seidel sweeps of the contact impulses.
        diagram_device: Warp device of the Voronoi diagram ("cpu").
        diagram_update: repair the previous diagram (``Diagram.update``) instead of rebuilding.
        gap: separation aimed at when pushing balls apart, relative to the smallest radius
            (at least 8 float32 ulps of the coordinates); larger than ``tolerance`` so that the
            sweeps stop early.
        relaxation: over-relaxation factor of the separation pushes (1: each push exactly to
            ``gap``; more leaves extra space between balls).
        contacts: where contact candidates come from: ``"diagram"`` (the Voronoi diagram, the
            thesis's method) or ``"grid"`` (a Warp hash grid of pairs within reach of each other, a
            cross-check and a fallback).
        resting_factor: resting-contact threshold of the contact solve: a contact (ball-ball, or a
            ball and a wall) approaching slower than ``resting_factor |a| dt`` gets restitution 0,
            ``a`` the ball's SPH-plus-gravity acceleration (module docstring).
        energy_cap: a step never raises kinetic plus gravitational energy where it can help it:
            a gain is taken from the kinetic energy of the balls the contact phase moved (module
            docstring, phase 6).
    """

    restitution: float = 0.3
    friction: float = 0.3
    sph_substeps: int = 2
    tolerance: float = 1e-6
    max_iterations: int = 200
    shock_sweeps: int | None = None
    max_outer: int = 24
    velocity_passes: int = 8
    diagram_device: str = "cpu"
    diagram_update: bool = True  # Diagram.update: exact (equals build), ~0.75 x its cost
    contacts: Literal["diagram", "grid"] = "diagram"
    gap: float = 1e-4
    relaxation: float = 1.0
    resting_factor: float = 2.0
    energy_cap: bool = True

    def __post_init__(self):
        if self.contacts not in ("diagram", "grid"):
            raise ValueError(f"GranularParams.contacts must be 'diagram' or 'grid', got {self.contacts!r}")
        if not 0.0 <= self.restitution <= 1.0:
            raise ValueError(f"GranularParams.restitution must be in [0, 1], got {self.restitution!r}")
        if not self.resting_factor >= 0.0:
            raise ValueError(f"GranularParams.resting_factor must be >= 0, got {self.resting_factor!r}")
        if not self.friction >= 0.0:
            raise ValueError(f"GranularParams.friction must be >= 0, got {self.friction!r}")
        for name in ("sph_substeps", "max_iterations", "max_outer", "velocity_passes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"GranularParams.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.shock_sweeps is not None and not 0 <= int(self.shock_sweeps) <= int(self.max_iterations):
            raise ValueError(f"GranularParams.shock_sweeps must be in [0, max_iterations], got {self.shock_sweeps!r}")
        if not 0.0 < self.tolerance < 1.0:
            raise ValueError(f"GranularParams.tolerance must be in (0, 1), got {self.tolerance!r}")


def granular_sph_params(radius: float, **changes) -> SPHParams:
    """SPH parameters for granular balls of reference radius ``radius`` [m].

    :data:`vdswarp.sph.FLUIDS_V2` (the thesis's Fluids v.2 settings) scaled to the ball size: the
    same smoothing length over radius (3.39), mass proportional to volume (same density), the same
    acceleration limit; pressure clamped at zero (balls do not attract) and walls with the ball-ball
    restitution and friction defaults. ``changes`` override fields.
    """
    if not radius > 0:
        raise ValueError(f"radius must be positive, got {radius!r}")
    s = radius / FLUIDS_V2.particle_radius
    p = FLUIDS_V2.replace(
        particle_radius=radius,
        smoothing_length=FLUIDS_V2.kappa * radius,
        particle_mass=FLUIDS_V2.particle_mass * s**3,
        spacing=2.0 * radius,
        clamp_negative_pressure=True,
        viscosity=1.0e-3,
        gravity=(0.0, 0.0, -9.81),
        restitution=0.3,
        friction=0.3,
        dt=min(FLUIDS_V2.dt, 0.002 * math.sqrt(s)),
    )
    return p.replace(**changes) if changes else p


class PhaseTimers:
    """Accumulated wall time [s] and call count per named phase."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}

    @contextlib.contextmanager
    def __call__(self, name: str):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - t)

    def add(self, name: str, seconds: float, calls: int = 1) -> None:
        self.seconds[name] = self.seconds.get(name, 0.0) + float(seconds)
        self.calls[name] = self.calls.get(name, 0) + int(calls)

    def merge(self, other: PhaseTimers) -> None:
        for k, v in other.seconds.items():
            self.add(k, v, other.calls.get(k, 0))

    def total(self) -> float:
        return float(sum(self.seconds.values()))

    def as_dict(self) -> dict:
        return {"seconds": dict(self.seconds), "calls": dict(self.calls)}

    @classmethod
    def from_dict(cls, d: dict) -> PhaseTimers:
        t = cls()
        for k, v in d.get("seconds", {}).items():
            t.add(k, v, d.get("calls", {}).get(k, 0))
        return t

    def table(self, *, steps: int | None = None) -> str:
        """A text table of the phases, largest first."""
        tot = self.total() or 1.0
        rows = sorted(self.seconds.items(), key=lambda kv: -kv[1])
        lines = [f"{'phase':<10} {'seconds':>9} {'share':>6}" + ("  s/step" if steps else "")]
        for k, v in rows:
            extra = f"  {v / steps:.4f}" if steps else ""
            lines.append(f"{k:<10} {v:9.3f} {100 * v / tot:5.1f}%{extra}")
        lines.append(f"{'total':<10} {self.total():9.3f}")
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# diagram and candidate pairs
# --------------------------------------------------------------------------------------------------
def update_diagram(previous, centers, radii, *, device: str = "cpu", allow_update: bool = True):
    """The Voronoi diagram of the balls: ``previous.update`` when possible, else a fresh build.

    ``update`` is tried when a previous diagram of the same balls (same count and radii) exists;
    a voronoi module without it (``NotImplementedError``) or a changed ball set falls back to
    :func:`vdswarp.voronoi.build`.

    Returns:
        (diagram, mode) with mode ``"update"`` or ``"build"``.
    """
    from . import voronoi

    if (
        allow_update
        and previous is not None
        and previous.num_balls == len(radii)
        and np.array_equal(previous.radii, np.asarray(radii, dtype=np.float64))
    ):
        try:
            return previous.update(centers), "update"
        except NotImplementedError:
            pass
    return voronoi.build(centers, radii, device=device), "build"


def candidate_pairs(diagram) -> np.ndarray:
    """Contact candidates (F, 2), i < j: the diagram's faces and each hidden ball with its container."""
    f = np.asarray(diagram.faces, dtype=np.int64).reshape(-1, 2)
    hb = np.asarray(diagram.hidden_by)
    h = np.nonzero(hb >= 0)[0]
    if len(h):
        extra = np.sort(np.column_stack([h, hb[h]]), axis=1)
        m = max(len(hb), 1)
        # one packed key per pair: np.unique(axis=0) on rows costs ~10x more
        key = np.unique(_pair_keys(np.concatenate([f, extra]), m))
        f = np.column_stack([key // m, key % m])
    return f


def _round32(x: np.ndarray) -> np.ndarray:
    return x.astype(np.float32).astype(np.float64)


def _overlaps(x, r, pairs):
    """(overlap depth (F,), centre distance (F,), unit normals j -> i (F, 3)) of pairs."""
    i, j = pairs[:, 0], pairs[:, 1]
    q = x[i] - x[j]
    d = np.sqrt(np.einsum("ij,ij->i", q, q))
    n = np.zeros_like(q)
    ok = d > 0
    n[ok] = q[ok] / d[ok, None]
    n[~ok] = (0.0, 0.0, 1.0)
    return r[i] + r[j] - d, d, n


def max_overlap(x, r, pairs) -> float:
    """Largest overlap [m] among ``pairs`` (0 when none overlap)."""
    if len(pairs) == 0:
        return 0.0
    ov = _overlaps(np.asarray(x, dtype=np.float64), np.asarray(r, dtype=np.float64), pairs)[0]
    return float(max(0.0, ov.max()))


def kinetic_energy(v, m) -> float:
    """Total kinetic energy [J] of velocities (n, 3) [m/s] and masses (n,) [kg]."""
    v = np.asarray(v, dtype=np.float64)
    return float(0.5 * np.sum(np.asarray(m, dtype=np.float64) * np.einsum("ij,ij->i", v, v)))


# --------------------------------------------------------------------------------------------------
# the resolution (Warp kernels on the CPU device, kernels/granular.py)
# --------------------------------------------------------------------------------------------------
_HOST = "cpu"


def _wp_vec3d(a) -> wp.array:
    return wp.array(np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 3), dtype=wp.vec3d, device=_HOST)


def _wp_f64(a) -> wp.array:
    return wp.array(np.ascontiguousarray(a, dtype=np.float64).ravel(), dtype=wp.float64, device=_HOST)


def _wp_pairs(pairs) -> wp.array:
    return wp.array(np.ascontiguousarray(pairs, dtype=np.int32).reshape(-1, 2), dtype=wp.vec2i, device=_HOST)


class HostWalls:
    """Walls for the resolve kernels: a CPU :class:`kernels.collide.Boundaries` plus the sweep start.

    Args:
        boundaries: a ``Boundaries`` struct usable on the CPU (:func:`host_boundaries`), or None
            for no walls.
        x_prev: the step's start positions [m] (n, 3) (the walls sweep from them).
        radii: [m] (n,).
    """

    def __init__(self, boundaries, x_prev, radii):
        self.enabled = boundaries is not None
        self.b = boundaries if boundaries is not None else _no_walls()
        self.x_prev = wp.array(
            np.asarray(x_prev, dtype=np.float32).reshape(-1, 3), dtype=wp.vec3, device=_HOST
        )
        self.r32 = wp.array(np.asarray(radii, dtype=np.float32).ravel(), dtype=float, device=_HOST)


_NO_WALLS = []


def _no_walls():
    from .kernels.collide import Boundaries

    if not _NO_WALLS:
        b = Boundaries()
        b.planes = wp.zeros(1, dtype=wp.vec4, device=_HOST)
        b.num_planes = 0
        b.box_enabled = 0
        b.cyl_enabled = 0
        b.mesh = wp.uint64(0)
        b.mesh_mode = 0
        _NO_WALLS.append(b)
    return _NO_WALLS[0]


def host_boundaries(model: SPHModel):
    """(``model.boundaries`` usable on the CPU, objects to keep alive with it).

    The model's own struct when it lives on the CPU; else a copy with the planes on the CPU and a
    CPU ``wp.Mesh`` of the model's mesh.
    """
    from .kernels.collide import Boundaries

    if wp.get_device(model.device).is_cpu:
        return model.boundaries, None
    src = model.boundaries
    b = Boundaries()
    for name in (
        "num_planes", "box_enabled", "box_lo", "box_hi", "cyl_enabled", "cyl_center", "cyl_radius",
        "cyl_z0", "cyl_z1", "cyl_closed_top", "mesh_mode", "restitution", "friction", "rest_speed",
    ):  # fmt: skip
        setattr(b, name, getattr(src, name))
    b.planes = src.planes.to(_HOST)
    b.mesh = wp.uint64(0)
    keep = None
    if model.wp_mesh is not None:
        keep = wp.Mesh(
            points=wp.array(np.asarray(model.mesh.vertices, dtype=np.float32), dtype=wp.vec3, device=_HOST),
            indices=wp.array(
                np.asarray(model.mesh.faces, dtype=np.int32).reshape(-1), dtype=int, device=_HOST
            ),
        )
        b.mesh = keep.id
    return b, keep


def _first_contact(p, x1, r, pairs, tol, gap):
    """Step 4a: move each overlapping ball back to its first contact and slide the rest of its motion.

    Returns (x (n, 3), active mask over ``pairs``).
    """
    n, f = len(r), len(pairs)
    if f == 0:
        return x1.copy(), np.zeros(0, dtype=bool)
    wpairs = _wp_pairs(pairs)
    wp_p, wp_x1, wr = _wp_vec3d(p), _wp_vec3d(x1), _wp_f64(r)
    active = wp.zeros(f, dtype=int, device=_HOST)
    tau = wp.zeros(f, dtype=wp.float64, device=_HOST)
    tau_ball = wp.full(n, 2.0, dtype=wp.float64, device=_HOST)
    owner = wp.full(n, f, dtype=int, device=_HOST)
    x = wp.empty(n, dtype=wp.vec3d, device=_HOST)
    wp.launch(
        _kg.first_contact_toi,
        dim=f,
        inputs=[wpairs, wp_p, wp_x1, wr, float(tol), float(gap)],
        outputs=[active, tau, tau_ball],
        device=_HOST,
    )
    wp.launch(
        _kg.first_contact_owner, dim=f, inputs=[wpairs, active, tau, tau_ball], outputs=[owner], device=_HOST
    )
    wp.launch(
        _kg.first_contact_move,
        dim=n,
        inputs=[wpairs, wp_p, wp_x1, owner, tau_ball, f],
        outputs=[x],
        device=_HOST,
    )
    return x.numpy(), active.numpy().astype(bool)


def _separate(
    x,
    r,
    im,
    pairs,
    tol,
    gap,
    max_iter,
    pinned=None,
    omega=1.0,
    walls: HostWalls | None = None,
    up=(0.0, 0.0, 1.0),
    shock_sweeps=None,
):
    """Step 4b: projected Gauss-Seidel push-apart until no pair overlaps by more than ``tol / 2``.

    One kernel launch (:func:`kernels.granular.separate_gauss_seidel`, ``dim=1``). ``pinned`` balls
    do not move unless both balls of a pair are pinned (then they split the correction). With
    ``walls`` (:class:`HostWalls`) every ball moved is projected back inside the walls at once; a
    wall holding one ball of a pair makes the other take the rest. The first ``shock_sweeps``
    sweeps (default ``max_iter // 2``) let the lower ball of a pair (along ``up``) hold still.
    Pairs are visited in the given order.

    Returns (x, touched mask over pairs, sweeps that moved a ball, converged).
    """
    n, f = len(r), len(pairs)
    pin = np.zeros(n, dtype=np.int32) if pinned is None else np.asarray(pinned, dtype=np.int32).copy()
    if f == 0:
        return np.array(x, dtype=np.float64), np.zeros(0, dtype=bool), 0, True
    wx = _wp_vec3d(x)
    wpin = wp.array(pin, dtype=int, device=_HOST)
    touched = wp.zeros(f, dtype=int, device=_HOST)
    res = wp.zeros(4, dtype=int, device=_HOST)
    if shock_sweeps is None:
        shock_sweeps = max_iter // 2
    if walls is None:
        walls = HostWalls(None, np.zeros((n, 3)), r)
    wp.launch(
        _kg.separate_gauss_seidel,
        dim=1,
        inputs=[
            _wp_pairs(pairs),
            _wp_f64(r),
            walls.r32,
            _wp_f64(im),
            walls.x_prev,
            walls.b,
            int(walls.enabled),
            float(0.5 * tol),  # a margin below the certificate's tolerance
            float(gap),
            float(omega),
            int(max_iter),
            int(shock_sweeps),
            wp.vec3d(*np.asarray(up, dtype=np.float64)),
            float(4.0 * r.max()),
        ],
        outputs=[
            wx,
            wpin,
            touched,
            wp.empty(n, dtype=wp.vec3d, device=_HOST),
            wp.empty(n, dtype=wp.float64, device=_HOST),
            wp.empty(n + 1, dtype=int, device=_HOST),
            wp.empty(2 * f, dtype=int, device=_HOST),
            wp.empty(f + (f + 63) // 64, dtype=int, device=_HOST),
            res,
        ],
        device=_HOST,
    )
    _n_walls, _n_push, it, conv = (int(v) for v in res.numpy())
    return wx.numpy(), touched.numpy().astype(bool), it, bool(conv)


def _contact_impulses(
    x, v, im, pairs, params: GranularParams, rest_speed: float = 0.0, walls=None, margin=0.0
):
    """Step 4c: sequential impulses reflecting approaching relative velocities about the contact normals.

    Contacts approaching slower than ``rest_speed`` [m/s] (a number, or per ball (n,): a pair takes
    the larger) are resting: restitution 0. With ``walls``
    (:class:`HostWalls`) balls within ``margin`` [m] of a wall are reflected off it in every sweep.
    """
    v = np.array(v, dtype=np.float64)
    if len(pairs) == 0:
        return v
    n = len(v)
    if walls is None:
        walls = HostWalls(None, np.zeros((n, 3)), np.ones(n))
    wv = _wp_vec3d(v)
    wp.launch(
        _kg.contact_impulses_gauss_seidel,
        dim=1,
        inputs=[
            _wp_pairs(pairs),
            _wp_vec3d(x),
            _wp_f64(im),
            float(params.restitution),
            float(params.friction),
            _wp_f64(np.broadcast_to(np.asarray(rest_speed, dtype=np.float64), (n,))),
            int(params.velocity_passes),
            walls.b,
            int(walls.enabled),
            walls.r32,
            float(margin),
            wp.empty(n, dtype=int, device=_HOST),
        ],
        outputs=[wv],
        device=_HOST,
    )
    return wv.numpy()


def _sweep_order(x, pairs, up):
    """Pairs sorted by the height (along ``up``) of their lower ball: Gauss-Seidel then pushes bottom-up."""
    if len(pairs) == 0:
        return np.zeros(0, dtype=np.int64)
    h = np.asarray(x, dtype=np.float64) @ np.asarray(up, dtype=np.float64)
    # the same order as a stable argsort of the lower heights: equal heights are equal dense
    # ranks, and a stable sort of small integers (radix below 2^15 balls) is ~3x faster (130k
    # pairs of a landing 10k bed: 14 -> 5 ms, several times a step)
    _, rank = np.unique(h, return_inverse=True)
    k = np.minimum(rank[pairs[:, 0]], rank[pairs[:, 1]])
    return np.argsort(k.astype(np.int16 if len(h) < 32768 else np.int64), kind="stable")


def resolve_overlaps(
    p,
    x1,
    v1,
    radii,
    masses,
    pairs,
    *,
    params: GranularParams = GranularParams(),
    gap: float | None = None,
    walls: HostWalls | None = None,
    up=(0.0, 0.0, 1.0),
    rest_speed: float = 0.0,
):
    """Steps 4a-4c for one step on the CPU (Warp kernels, float64 positions).

    Args:
        p: start positions [m] (n, 3), overlap-free.
        x1: end positions after SPH [m] (n, 3).
        v1: end velocities [m/s] (n, 3).
        radii: [m] (n,); masses: [kg] (n,).
        pairs: contact candidates (F, 2), i < j.
        params: :class:`GranularParams`.
        gap: separation [m] aimed at when separating (default: ``params.gap * r_min``, at least
            8 float32 ulps of the coordinates, so float32 positions keep the overlap below tolerance).
        walls: optional :class:`HostWalls`: positions are kept inside the container while separating.
        up: the direction the pile grows in (against gravity); the separation sweeps bottom-up.
        rest_speed: contacts approaching slower than this [m/s] get restitution 0 (resting); a
            number or per ball (n,) (a pair takes the larger).

    Returns:
        (x (n, 3), v (n, 3), info dict with ``contacts``, ``iterations``, ``converged``,
        ``touched`` (bool mask over ``pairs``)).
    """
    p = np.asarray(p, dtype=np.float64)
    x1 = np.asarray(x1, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64)
    im = 1.0 / np.asarray(masses, dtype=np.float64)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    n = len(r)
    if n == 0:
        return x1.copy(), np.asarray(v1, dtype=np.float64).copy(), {"contacts": 0, "iterations": 0}
    tol = params.tolerance * float(r.min())
    if gap is None:
        gap = _default_gap(x1, r, params.gap)
    x, act_a = _first_contact(p, x1, r, pairs, tol, gap)
    order = _sweep_order(x, pairs, up)
    x, touched_o, iters, ok = _separate(
        x, r, im, pairs[order], tol, gap, params.max_iterations, omega=params.relaxation, walls=walls, up=up,
        shock_sweeps=params.shock_sweeps,
    )
    touched = np.zeros(len(pairs), dtype=bool)
    touched[order] = touched_o
    touched |= act_a
    v = _contact_impulses(
        x,
        np.asarray(v1, dtype=np.float64),
        im,
        pairs[order][touched_o | act_a[order]],
        params,
        rest_speed,
        walls,
        gap,
    )
    return (
        x,
        v,
        {
            "contacts": int(touched.sum()),
            "iterations": iters,
            "converged": ok,
            "touched": touched,
        },
    )


def _default_gap(x, r, rel: float = 1e-4) -> float:
    scale = float(np.abs(x).max()) + float(r.max()) if len(x) else 1.0
    return max(8.0 * float(np.finfo(np.float32).eps) * scale, rel * float(r.min()) if len(r) else 0.0)


# --------------------------------------------------------------------------------------------------
# the solver
# --------------------------------------------------------------------------------------------------
class GranularSolver:
    """SPH substeps on the device plus exact, damped ball-ball contacts from the Voronoi diagram.

    Args:
        model: the :class:`vdswarp.sph.SPHModel` (walls, meshes, SPH parameters, device).
        params: :class:`GranularParams`.

    Attributes:
        sph: the :class:`vdswarp.sph.SPHSolver` used for the substeps.
        timers: :class:`PhaseTimers` accumulated over all steps.
        diagram: the last Voronoi diagram (or None before the first step).
        last_stats: the statistics of the last step.
    """

    def __init__(self, model: SPHModel, params: GranularParams | None = None):
        _warp.init()
        if not isinstance(model, SPHModel):
            raise ValueError(f"model must be an SPHModel, got {type(model).__name__}")
        self.model = model
        self.params = params if params is not None else GranularParams()
        self.sph = SPHSolver(model)
        self.timers = PhaseTimers()
        self.diagram = None
        self.last_stats: dict = {}
        self._grid = None
        self._cert_cap = 1024
        self._cert_pairs = None
        self._cert_count = None
        self._host_cache = None
        self._host_b = None

    # -- helpers ---------------------------------------------------------------------------------
    def _host_radii_masses(self, state: SPHState):
        key = (state.count, id(state))
        if self._host_cache is None or self._host_cache[0] != key:
            r = state.radii.numpy().astype(np.float64)
            m = state.masses.numpy().astype(np.float64)
            self._host_cache = (key, r, m)
        return self._host_cache[1], self._host_cache[2]

    def invalidate(self) -> None:
        """Forget cached radii/masses and the previous diagram (call after editing a state by hand)."""
        self._host_cache = None
        self.diagram = None

    def certify(self, state: SPHState, tol: float) -> np.ndarray:
        """Pairs (k, 2), i < j, overlapping by more than ``tol`` [m], found on a hash grid."""
        n = state.count
        if n < 2:
            return np.zeros((0, 2), dtype=np.int64)
        dev = self.model.device
        r_max = float(state.max_radius)
        if self._grid is None:
            self._grid = wp.HashGrid(64, 64, 64, device=dev)
        self._grid.build(state.positions, 2.0 * r_max)
        while True:
            if self._cert_pairs is None or self._cert_pairs.shape[0] < self._cert_cap:
                self._cert_pairs = wp.zeros(self._cert_cap, dtype=wp.vec2i, device=dev)
                self._cert_count = wp.zeros(1, dtype=int, device=dev)
            self._cert_count.zero_()
            wp.launch(
                _kg.find_overlaps,
                dim=n,
                inputs=[self._grid.id, state.positions, state.radii, r_max, float(tol), self._cert_cap],
                outputs=[self._cert_count, self._cert_pairs],
                device=dev,
            )
            k = int(self._cert_count.numpy()[0])
            if k <= self._cert_cap:
                return self._cert_pairs.numpy()[:k].astype(np.int64).reshape(-1, 2)
            self._cert_cap = 2 * k

    def _walls(self, p: np.ndarray, r: np.ndarray) -> HostWalls:
        """The model's walls for the resolve kernels, sweeping from the step's start positions ``p``."""
        if self._host_b is None:
            self._host_b = host_boundaries(self.model)
        return HostWalls(self._host_b[0], p, r)

    def _resting_speeds(self, g, dt: float) -> np.ndarray:
        """Per ball, ``resting_factor |a| dt`` [m/s] (n,): the speed the step's acceleration ``a``
        (the last SPH substep's, limited, plus gravity) gives a ball; slower contacts are resting."""
        a = self.sph.accelerations.numpy().astype(np.float64)
        lim = float(self.model.params.accel_limit)
        if lim > 0.0:
            la = np.linalg.norm(a, axis=1)
            a = a * np.minimum(1.0, lim / np.maximum(la, 1e-300))[:, None]
        return self.params.resting_factor * np.linalg.norm(a + g, axis=1) * float(dt)

    def _settle(self, state, x, v, p, p_dev, x1, r, im, pairs, tol, gap, walls, up, rest_speed):
        """Rounds of walls + hash-grid certificate + re-separation (``max_outer``), from the
        resolution's (x, v); pairs the certificate finds join ``pairs``. Returns (x, v, the last
        certificate (empty: no overlap left, state holds x and v), pairs, (iterations, contacts,
        missed, created))."""
        gp = self.params
        T = self.timers
        n = len(r)
        missed = created = iters = contacts = 0
        known = None  # sorted pair keys of ``pairs``
        cert = np.zeros((0, 2), dtype=np.int64)
        for outer in range(gp.max_outer + 1):
            with T("to_device"):
                state.positions.assign(x.astype(np.float32))
                state.velocities.assign(v.astype(np.float32))
            with T("walls"):
                self.sph.apply_boundaries(state, prev_positions=p_dev)
                cert = self.certify(state, tol)
            with T("to_host"):
                x = state.positions.numpy().astype(np.float64)
                v = state.velocities.numpy().astype(np.float64)
            if len(cert) == 0 or outer == gp.max_outer:
                break
            with T("resolve"):
                if known is None:
                    known = np.sort(_pair_keys(pairs, n))  # sorted: one search per check, no np.isin sort
                new = cert[~_in_sorted(known, _pair_keys(cert, n))]
                if len(new):
                    nk = np.sort(_pair_keys(new, n))
                    known = np.insert(known, np.searchsorted(known, nk), nk)
                    # overlapping where the diagram was built but no face there (a third ball covers
                    # their common boundary), else the resolution's own moves made the contact
                    k = int((_overlaps(_round32(x1), r, new)[0] > tol).sum())
                    missed += k
                    created += len(new) - k
                    pairs = np.concatenate([pairs, new])
                order = _sweep_order(x, pairs, up)
                # the second half of the rounds aims at contact, not the gap: balls that fit
                # their container exactly (a lattice as wide as the box) have no room for a gap
                # per contact, and were reverted to their start every step (frozen)
                x, touched, it, ok = _separate(
                    x,
                    r,
                    im,
                    pairs[order],
                    tol,
                    gap if outer < gp.max_outer // 2 else 0.0,
                    gp.max_iterations,
                    omega=gp.relaxation,
                    walls=walls,
                    up=up,
                    shock_sweeps=gp.shock_sweeps,
                )
                iters += it
                contacts += int(touched.sum())
                v = _contact_impulses(x, v, im, pairs[order][touched], gp, rest_speed, walls, gap)
        return x, v, cert, pairs, (iters, contacts, missed, created)

    # -- the step --------------------------------------------------------------------------------
    def step(self, state: SPHState, dt: float) -> dict:
        """Advance ``state`` in place by ``dt`` [s] (see the module docstring for the phases).

        Returns:
            Step statistics: ``contacts``, ``iterations``, ``max_overlap`` [m] (float32
            positions, candidate pairs), ``missed_pairs``, ``reverted``, ``diagram`` mode,
            ``energy_removed`` [J] (the energy cap).
        """
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt!r}")
        T = self.timers
        n = state.count
        gp = self.params
        if n == 0:
            return {}
        with T("to_host"):
            p = state.positions.numpy().astype(np.float64)
            v0 = state.velocities.numpy().astype(np.float64) if gp.energy_cap else None
            r, m = self._host_radii_masses(state)
            p_dev = wp.clone(state.positions)
        sub = dt / gp.sph_substeps
        with T("sph"):
            for _ in range(gp.sph_substeps):
                self.sph.step(state, state, sub)
            wp.synchronize_device(self.model.device)
        with T("to_host"):
            x1 = state.positions.numpy().astype(np.float64)
            v1 = state.velocities.numpy().astype(np.float64)
        with T("diagram"):
            if gp.contacts == "diagram":
                self.diagram, mode = update_diagram(
                    self.diagram, x1, r, device=gp.diagram_device, allow_update=gp.diagram_update
                )
                pairs = candidate_pairs(self.diagram)
            else:
                reach = 2.0 * float(np.sqrt(np.max(np.einsum("ij,ij->i", x1 - p, x1 - p)))) + 0.1 * float(
                    r.min()
                )
                pairs = self.certify(state, -reach)
                mode = "grid"
        tol = gp.tolerance * float(r.min())
        gap = _default_gap(x1, r, gp.gap)
        im = 1.0 / m
        g = np.asarray(self.model.params.gravity, dtype=np.float64)
        up = -g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else np.array([0.0, 0.0, 1.0])
        rest_speed = self._resting_speeds(g, dt)
        with T("resolve"):
            walls = self._walls(p, r)
            x, v, info = resolve_overlaps(
                p, x1, v1, r, m, pairs, params=gp, gap=gap, walls=walls, up=up, rest_speed=rest_speed
            )
        missed = 0
        created = 0
        reverted = 0
        regrid = 0
        cert = np.zeros((0, 2), dtype=np.int64)
        iters = info["iterations"]
        contacts = info["contacts"]
        for attempt in range(2 if gp.contacts == "diagram" else 1):
            if attempt == 1:
                # the diagram's candidates did not converge: balls moving several radii per step
                # (a 1:10 spray at 2 m/s, dt = 1/120) cross paths that the diagram of the end
                # positions does not show, and the new contacts came one round at a time. Again
                # from the SPH positions, with every pair that the motion lets meet a ball still
                # overlapping (_swept_pairs: a few balls against all, not all pairs within the
                # largest motion, which made a landing 10k column's step 9 s)
                regrid = 1
                with T("resolve"):
                    swept = _swept_pairs(p, x1, r, np.unique(cert))
                    pairs = np.unique(np.concatenate([pairs, swept]), axis=0)
                    x, v, info = resolve_overlaps(
                        p, x1, v1, r, m, pairs, params=gp, gap=gap, walls=walls, up=up, rest_speed=rest_speed
                    )
                    iters += info["iterations"]
                    contacts += info["contacts"]
            x, v, cert, pairs, st = self._settle(state, x, v, p, p_dev, x1, r, im, pairs, tol, gap, walls, up,
                                                 rest_speed)
            iters += st[0]
            contacts += st[1]
            missed += st[2]
            created += st[3]
            if len(cert) == 0:
                break
        if len(cert):
            # still overlapping after every round: the balls of overlapping pairs go back to their
            # start positions (overlap-free), and the hash grid certifies again, since a ball put
            # back can overlap one that moved into its place (12.8 r_min when only known pairs
            # were checked), until nothing overlaps
            bad = np.zeros(n, dtype=bool)
            while len(cert):
                grow = np.zeros(n, dtype=bool)
                grow[cert.ravel()] = True
                grow &= ~bad
                if not grow.any():
                    break  # the start itself overlaps there: nothing to go back to
                bad |= grow
                x[bad] = p[bad]
                with T("to_device"):
                    state.positions.assign(x.astype(np.float32))
                    state.velocities.assign(v.astype(np.float32))
                with T("walls"):
                    cert = self.certify(state, tol)
                if len(cert):
                    pairs = np.unique(np.concatenate([pairs, cert]), axis=0)
            reverted = int(bad.sum())
        removed = 0.0
        if gp.energy_cap:
            with T("resolve"):
                v, removed = cap_energy(p, v0, x, v, x1, m, g)
            if removed > 0.0:
                with T("to_device"):
                    state.velocities.assign(v.astype(np.float32))
        self.last_stats = {
            "contacts": contacts,
            "iterations": iters,
            "max_overlap": max_overlap(x, r, pairs),
            "missed_pairs": missed,
            "new_pairs": created,
            "reverted": reverted,
            "regrid": regrid,
            "diagram": mode,
            "pairs": int(len(pairs)),
            "energy_removed": removed,
        }
        return self.last_stats


def cap_energy(p, v0, x, v, x1, m, g):
    """Phase 6 of the step: no gain of kinetic plus gravitational energy the step can take back.

    ``E = sum m (|v|^2 / 2 - g . x)`` before the step (positions ``p``, velocities ``v0``) and after
    it (``x``, ``v``). The contact phase can raise it, where it pushes balls up that the SPH motion
    had pressed together (a few 1e-4 J/kg per frame in a settling 1:10 pile), and so can the SPH
    substeps, where pressure in a dense packing turns compression into motion (a resting lattice of
    touching balls: +1.6e-3 J/kg in its first step, the pile rising by 0.7 mm in ten steps; the cup
    scene's pile +1e-3 J/kg in single steps). A gain is taken first from the kinetic energy of the
    balls the contact phase or the walls moved (final position != the SPH position ``x1``), then,
    if that is not enough, from every ball: velocities scaled by one factor per stage, down to zero
    at most, so the gain left is what no kinetic energy can pay (a resting ball lifted). Arrays:
    (n, 3) [m], [m/s]; ``m`` (n,) [kg]; ``g`` (3,) [m/s^2]. Returns (velocities, energy removed
    [J])."""
    e0 = float((m * (0.5 * np.einsum("ij,ij->i", v0, v0) - p @ g)).sum())
    e1 = float((m * (0.5 * np.einsum("ij,ij->i", v, v) - x @ g)).sum())
    gain = e1 - e0
    if not gain > 0.0:
        return v, 0.0
    v = v.copy()
    removed = 0.0
    for sel in ((x != x1).any(axis=1), np.ones(len(m), dtype=bool)):
        k = float(0.5 * (m[sel] * np.einsum("ij,ij->i", v[sel], v[sel])).sum())
        if not k > 0.0:
            continue
        take = min(gain - removed, k)
        v[sel] *= np.sqrt(max(k - take, 0.0) / k)
        removed += take
        if removed >= gain:
            break
    return v, removed


def _swept_pairs(p, x1, r, balls, chunk=256):
    """Pairs (k, 2), i < j, with i or j in ``balls`` that can touch during the motion p -> x1:
    |x1_i - x1_j| < r_i + r_j + |d_i| + |d_j| + 0.1 r_min, d = x1 - p (the gap at the end bounds
    the gap on the way by the two path lengths). Brute force over all balls per chunk of
    ``balls``: O(len(balls) n)."""
    d = np.linalg.norm(x1 - p, axis=1)
    slack = r + d
    eps = 0.1 * float(r.min())
    out = []
    for k in range(0, len(balls), chunk):
        b = balls[k:k + chunk]
        dist = np.linalg.norm(x1[b][:, None, :] - x1[None, :, :], axis=2)
        bi, j = np.nonzero(dist < slack[b][:, None] + slack[None, :] + eps)
        i = b[bi]
        keep = i != j
        out.append(np.column_stack([np.minimum(i, j)[keep], np.maximum(i, j)[keep]]))
    if not out:
        return np.zeros((0, 2), dtype=np.int64)
    return np.unique(np.concatenate(out).astype(np.int64), axis=0)


def _pair_keys(pairs, n):
    return pairs[:, 0].astype(np.int64) * n + pairs[:, 1]
