"""Granular simulation of polydisperse balls: SPH on Warp, the Voronoi diagram every step, no overlaps.

One :meth:`GranularSolver.step` of length ``dt`` [s] (thesis section 6.2, Figure 6.11), in this order:

1. ``sph``: ``params.sph_substeps`` SPH substeps on the model's device (walls and meshes inside
   each substep, as in :mod:`vdswarp.sph`).
2. ``to_host``: positions and velocities to the CPU (float64 copies).
3. ``diagram``: the Voronoi diagram of the balls at their new positions, ``Diagram.update`` of the
   previous one when the voronoi module offers it, else :func:`vdswarp.voronoi.build`
   (:func:`update_diagram`). Its faces (neighbour pairs) plus each hidden ball's container are the
   contact candidates.
4. ``resolve`` (vectorised numpy over pairs, no per-ball loop):

   a. *first contact*: every candidate pair with ``d < r_i + r_j`` gets the time of impact
      ``tau`` of the step's motion (the point C where the balls touch, Figure 6.11); each ball moves
      back along its motion to its earliest contact, ``x = p + tau (x_1 - p)``, and the rest of its
      motion is projected on the contact's tangent plane (it slides on, so a ball resting on others
      never freezes);
   b. *separation*: pairs that still overlap (a slide is second-order into the neighbour, or a
      move created a new contact) are pushed apart along their normal, inverse-mass weighted
      (Jacobi, averaged over each ball's contacts), until the largest overlap is below
      ``tolerance * r_min`` (positions are checked after rounding to float32, the device's precision);
   c. *velocities*: for every pair that was in contact the relative velocity is reflected about the
      contact normal with restitution ``e`` and Coulomb friction ``mu`` (equal and opposite
      impulses: momentum is conserved, energy never gained by a single contact), a few Jacobi passes
      until no contact approaches.
5. ``walls``: the model's walls and meshes re-applied (swept from the step's start positions), on
   the device; if they pushed a ball into another, 4b-4c run again (up to ``max_outer`` rounds).
6. A certificate on a ``wp.HashGrid`` (``kernels/granular.py``) lists every pair still overlapping;
   pairs the diagram did not give are added and resolved (``stats["missed_pairs"]`` counts them; 0
   in every test so far). Balls that cannot be separated in ``max_iterations`` return to their
   start positions (``stats["reverted"]``), which were overlap-free, so the step always ends with
   no overlap beyond tolerance as long as it started without one.
7. ``to_device``: positions and velocities back.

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
        max_iterations: separation passes before stuck balls return to their start positions.
        max_outer: rounds of walls + re-separation.
        velocity_passes: Jacobi passes of the contact impulses.
        diagram_device: Warp device of the Voronoi diagram ("cpu").
        diagram_update: repair the previous diagram (``Diagram.update``) instead of rebuilding.
        gap: separation aimed at when pushing balls apart, relative to the smallest radius
            (at least 8 float32 ulps of the coordinates); larger than ``tolerance`` so that the
            Jacobi passes stop early.
        relaxation: over-relaxation factor of the Jacobi separation passes (1 to 1.9).
        contacts: where contact candidates come from: ``"diagram"`` (the Voronoi diagram, the
            thesis's method) or ``"grid"`` (a Warp hash grid of pairs within reach of each other, a
            cross-check and a fallback).
    """

    restitution: float = 0.3
    friction: float = 0.3
    sph_substeps: int = 2
    tolerance: float = 1e-6
    max_iterations: int = 200
    max_outer: int = 8
    velocity_passes: int = 8
    diagram_device: str = "cpu"
    diagram_update: bool = False  # Diagram.update is exact but not yet cheaper than build
    contacts: Literal["diagram", "grid"] = "diagram"
    gap: float = 1e-4
    relaxation: float = 1.5

    def __post_init__(self):
        if self.contacts not in ("diagram", "grid"):
            raise ValueError(f"GranularParams.contacts must be 'diagram' or 'grid', got {self.contacts!r}")
        if not 0.0 <= self.restitution <= 1.0:
            raise ValueError(f"GranularParams.restitution must be in [0, 1], got {self.restitution!r}")
        if not self.friction >= 0.0:
            raise ValueError(f"GranularParams.friction must be >= 0, got {self.friction!r}")
        for name in ("sph_substeps", "max_iterations", "max_outer", "velocity_passes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"GranularParams.{name} must be >= 1, got {getattr(self, name)!r}")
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
        f = np.unique(np.concatenate([f, extra]), axis=0)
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


def _per_ball_sum(n, idx, vals):
    """Sum of rows ``vals`` (k, 3) into balls ``idx`` (k,): (n, 3)."""
    out = np.empty((n, 3))
    for c in range(3):
        out[:, c] = np.bincount(idx, weights=vals[:, c], minlength=n)
    return out


# --------------------------------------------------------------------------------------------------
# the resolution (vectorised)
# --------------------------------------------------------------------------------------------------
def _first_contact(p, x1, r, pairs, tol, gap):
    """Step 4a: move each overlapping ball back to its first contact and slide the rest of its motion."""
    n = len(r)
    ov, _, _ = _overlaps(_round32(x1), r, pairs)
    act = ov > tol
    x = x1.copy()
    if not act.any():
        return x, act
    a_pairs = pairs[act]
    i, j = a_pairs[:, 0], a_pairs[:, 1]
    dmot = x1 - p
    q0 = p[i] - p[j]
    w = dmot[i] - dmot[j]
    S = r[i] + r[j] + gap
    c = np.einsum("ij,ij->i", q0, q0) - S * S
    b = np.einsum("ij,ij->i", q0, w)
    a = np.einsum("ij,ij->i", w, w)
    disc = np.maximum(b * b - a * c, 0.0)
    den = -b + np.sqrt(disc)
    tau = np.where((c > 0) & (den > 0), c / np.where(den > 0, den, 1.0), 0.0)
    tau = np.clip(tau, 0.0, 1.0)
    # each ball takes its earliest contact (and that contact's normal)
    balls = np.concatenate([i, j])
    taus = np.concatenate([tau, tau])
    qc = q0 + tau[:, None] * w
    qn = np.linalg.norm(qc, axis=1)
    nrm = np.where(qn[:, None] > 0, qc / np.where(qn > 0, qn, 1.0)[:, None], np.array([0.0, 0.0, 1.0]))
    nrms = np.concatenate([nrm, -nrm])
    order = np.lexsort((taus, balls))
    balls_o = balls[order]
    first = np.ones(len(balls_o), dtype=bool)
    first[1:] = balls_o[1:] != balls_o[:-1]
    sel = order[first]
    b_idx = balls[sel]
    s = taus[sel]
    nb = nrms[sel]
    contact = p[b_idx] + s[:, None] * dmot[b_idx]
    rem = (1.0 - s)[:, None] * dmot[b_idx]
    rn = np.einsum("ij,ij->i", rem, nb)
    rem = rem - np.minimum(rn, 0.0)[:, None] * nb  # drop the part into the neighbour; slide on
    x[b_idx] = contact + rem
    assert n == len(x)
    return x, act


def _separate(x, r, im, pairs, tol, gap, max_iter, pinned=None, omega=1.5, walls=None):
    """Step 4b: Jacobi push-apart until no pair of ``pairs`` overlaps by more than ``tol``.

    ``pinned`` balls (held by a wall in the last round) do not move unless both balls of a pair are
    pinned; then the pair splits the correction equally. ``walls(x) -> x`` (optional) projects
    positions back inside the walls after every pass (projected Jacobi).

    Returns (x, touched mask over pairs, iterations, converged).
    """
    n = len(r)
    touched = np.zeros(len(pairs), dtype=bool)
    if len(pairs) == 0:
        return x, touched, 0, True
    x = x.copy()
    i_all, j_all = pairs[:, 0], pairs[:, 1]
    if pinned is not None:
        im = np.where(pinned, 0.0, im)
    rs = r[i_all] + r[j_all]
    # pairs that can matter: within a margin of contact (re-selected when balls have moved that far)
    margin = 4.0 * gap + 0.05 * float(r.min())
    near = None
    last_walls = -1
    moved = np.inf
    x_ref = x
    for it in range(max_iter):
        if near is None or moved > 0.5 * margin:
            qd = x[i_all] - x[j_all]
            near = np.nonzero(np.sqrt(np.einsum("ij,ij->i", qd, qd)) < rs + margin)[0]
            x_ref = x.copy()
            moved = 0.0
        pn = pairs[near]
        ov, d, nrm = _overlaps(_round32(x), r, pn)
        act = ov > tol
        if not act.any():
            if walls is None or it == 0 or last_walls == it:
                return x, touched, it, True
            xw = walls(x)
            last_walls = it
            if np.array_equal(xw, x):
                return x, touched, it, True
            x = xw
            continue
        k = near[act]
        touched[k] = True
        ia, ja = pn[act, 0], pn[act, 1]
        depth = (ov[act] + gap)[:, None] * nrm[act]
        wi, wj = im[ia], im[ja]
        both = (wi + wj) <= 0.0
        wi = np.where(both, 1.0, wi)
        wj = np.where(both, 1.0, wj)
        wsum = wi + wj
        cnt = np.bincount(np.concatenate([ia, ja]), minlength=n).astype(np.float64)
        dx = _per_ball_sum(n, ia, depth * (wi / wsum)[:, None]) - _per_ball_sum(
            n, ja, depth * (wj / wsum)[:, None]
        )
        moving = cnt > 0
        dx[moving] /= cnt[moving, None]
        # over-relaxed: Jacobi averaging under-corrects chains of contacts
        x = x + omega * dx
        if walls is not None:
            x = walls(x)
            last_walls = it + 1
        moved = float(np.max(np.linalg.norm(x - x_ref, axis=1)))
    ov, _, _ = _overlaps(_round32(x), r, pairs[near])
    return x, touched, max_iter, not (ov > tol).any()


def _contact_impulses(x, v, r, im, pairs, e, mu, passes):
    """Step 4c: reflect approaching relative velocities about the contact normals (Jacobi)."""
    n = len(r)
    if len(pairs) == 0:
        return v
    v = v.copy()
    i, j = pairs[:, 0], pairs[:, 1]
    _, _, nrm = _overlaps(x, r, pairs)
    wsum = im[i] + im[j]
    for _ in range(passes):
        vr = v[i] - v[j]
        vn = np.einsum("ij,ij->i", vr, nrm)
        app = vn < 0.0
        if not app.any():
            break
        ia, ja, na, vna, vra, ws = i[app], j[app], nrm[app], vn[app], vr[app], wsum[app]
        jn = -(1.0 + e) * vna / ws  # normal impulse (per unit ... mass-weighted)
        vt = vra - vna[:, None] * na
        vtl = np.linalg.norm(vt, axis=1)
        jt = np.minimum(mu * jn, vtl / ws)  # Coulomb: never reverses the sliding
        tdir = np.where(vtl[:, None] > 0, vt / np.where(vtl > 0, vtl, 1.0)[:, None], 0.0)
        imp = jn[:, None] * na - jt[:, None] * tdir
        cnt = np.bincount(np.concatenate([ia, ja]), minlength=n).astype(np.float64)
        k = np.maximum(cnt[ia], cnt[ja])[:, None]
        imp = imp / k
        dv = _per_ball_sum(n, ia, imp * im[ia, None]) - _per_ball_sum(n, ja, imp * im[ja, None])
        v = v + dv
    return v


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
    walls=None,
):
    """Steps 4a-4c for one step on the CPU (float64 numpy, vectorised over pairs).

    Args:
        p: start positions [m] (n, 3), overlap-free.
        x1: end positions after SPH [m] (n, 3).
        v1: end velocities [m/s] (n, 3).
        radii: [m] (n,); masses: [kg] (n,).
        pairs: contact candidates (F, 2), i < j.
        params: :class:`GranularParams`.
        gap: separation [m] aimed at when separating (default: ``params.gap * r_min``, at least
            8 float32 ulps of the coordinates, so float32 positions keep the overlap below tolerance).
        walls: optional ``walls(x) -> x`` projecting positions (n, 3) inside the container.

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
    x, touched, iters, ok = _separate(
        x, r, im, pairs, tol, gap, params.max_iterations, omega=params.relaxation, walls=walls
    )
    touched |= act_a
    v = _contact_impulses(
        x,
        np.asarray(v1, dtype=np.float64),
        r,
        im,
        pairs[touched],
        params.restitution,
        params.friction,
        params.velocity_passes,
    )
    return x, v, {"contacts": int(touched.sum()), "iterations": iters, "converged": ok, "touched": touched}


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

    def _walls_fn(self, state: SPHState, p_dev: wp.array):
        """``walls(x) -> x``: positions (n, 3) [m] projected inside the model's walls on the device."""
        model = self.model
        dev = model.device
        n = state.count
        buf = wp.empty(n, dtype=wp.vec3, device=dev)

        def walls(x: np.ndarray) -> np.ndarray:
            buf.assign(x.astype(np.float32))
            wp.launch(
                _kg.project_walls,
                dim=n,
                inputs=[model.boundaries, p_dev, state.radii],
                outputs=[buf],
                device=dev,
            )
            xw = buf.numpy().astype(np.float64)
            # keep float64 digits where the walls did not move a ball
            same = (xw == x.astype(np.float32).astype(np.float64)).all(axis=1)
            xw[same] = x[same]
            return xw

        return walls

    # -- the step --------------------------------------------------------------------------------
    def step(self, state: SPHState, dt: float) -> dict:
        """Advance ``state`` in place by ``dt`` [s] (see the module docstring for the phases).

        Returns:
            Step statistics: ``contacts``, ``iterations``, ``max_overlap`` [m] (float32
            positions, candidate pairs), ``missed_pairs``, ``reverted``, ``diagram`` mode.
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
        with T("resolve"):
            walls = self._walls_fn(state, p_dev)
            x, v, info = resolve_overlaps(p, x1, v1, r, m, pairs, params=gp, gap=gap, walls=walls)
        missed = 0
        reverted = 0
        iters = info["iterations"]
        contacts = info["contacts"]
        pinned = np.zeros(n, dtype=bool)
        for outer in range(gp.max_outer + 2):
            with T("to_device"):
                x32 = x.astype(np.float32)
                state.positions.assign(x32)
                state.velocities.assign(v.astype(np.float32))
            with T("walls"):
                self.sph.apply_boundaries(state, prev_positions=p_dev)
                cert = self.certify(state, tol)
            with T("to_host"):
                xw = state.positions.numpy()
                pinned |= (xw != x32).any(axis=1)
                x = xw.astype(np.float64)
                v = state.velocities.numpy().astype(np.float64)
            if len(cert) == 0:
                break
            with T("resolve"):
                known = _pair_keys(pairs, n)
                new = cert[~np.isin(_pair_keys(cert, n), known)]
                if len(new):
                    missed += len(new)
                    pairs = np.concatenate([pairs, new])
                if outer < gp.max_outer:
                    x, touched, it, ok = _separate(
                        x,
                        r,
                        im,
                        pairs,
                        tol,
                        gap,
                        gp.max_iterations,
                        pinned=pinned,
                        omega=gp.relaxation,
                        walls=walls,
                    )
                    iters += it
                    contacts += int(touched.sum())
                    v = _contact_impulses(
                        x, v, r, im, pairs[touched], gp.restitution, gp.friction, gp.velocity_passes
                    )
                else:
                    x, k = _revert(x, p, r, cert, pairs, tol)
                    reverted += k
        else:
            with T("to_device"):
                state.positions.assign(x.astype(np.float32))
                state.velocities.assign(v.astype(np.float32))
        self.last_stats = {
            "contacts": contacts,
            "iterations": iters,
            "max_overlap": max_overlap(x, r, pairs),
            "missed_pairs": missed,
            "reverted": reverted,
            "diagram": mode,
            "pairs": int(len(pairs)),
        }
        return self.last_stats


def _pair_keys(pairs, n):
    return pairs[:, 0].astype(np.int64) * n + pairs[:, 1]


def _revert(x, p, r, cert, pairs, tol):
    """Return balls of overlapping pairs to their (overlap-free) start positions until none overlap."""
    x = x.copy()
    bad = np.zeros(len(r), dtype=bool)
    bad[cert.ravel()] = True
    allp = np.unique(np.concatenate([pairs, cert]), axis=0)
    while True:
        x[bad] = p[bad]
        ov, _, _ = _overlaps(_round32(x), r, allp)
        hit = allp[ov > tol].ravel()
        new = np.zeros_like(bad)
        new[hit] = True
        new &= ~bad
        if not new.any():
            break
        bad |= new
    return x, int(bad.sum())
