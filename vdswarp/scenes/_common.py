"""What every granular scene shares: the :class:`Scene` description, flags, invariants, the run loop.

A scene module (``vdswarp/scenes/NAME.py``) defines ``DESCRIPTION``, ``add_arguments(parser)`` for
its own flags and ``build(args) -> Scene``; :func:`scene_main` gives it a ``main(argv)`` with the
common flags (``--device``, ``--num-frames``, ``--output``, ``--seed``, ``--quiet``, ...), and
:func:`run_scene` runs it: steps, USD frames, progress, timings JSON, checkpoints, PNG preview.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._progress import CountLines
from ..granular import GranularParams, GranularSolver, PhaseTimers, kinetic_energy, update_diagram
from ..io import atomic_path, atomic_write, check_output_path
from ..sph import SPHModel, SPHState, random_block

__all__ = [
    "Scene", "add_common_arguments", "run_scene", "scene_main", "check_invariants", "RunResult",
    "place_block", "Terminated", "terminate_as_interrupt",
]


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that the same cleanup runs (temporary files, parts folder);
    ``exit_code`` is 128 + the signal number (143)."""

    def __init__(self, signum: int = signal.SIGTERM):
        super().__init__(f"terminated by signal {signum}")
        self.exit_code = 128 + int(signum)


@contextlib.contextmanager
def terminate_as_interrupt():
    """While inside, SIGTERM raises :class:`Terminated` (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Terminated(signum)

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def interrupted_exit(prog: str, e: KeyboardInterrupt) -> int:
    """Print ``PROG: interrupted`` (or ``terminated``) and return the exit status (130, 143)."""
    print(f"{prog}: {'terminated' if isinstance(e, Terminated) else 'interrupted'}", file=sys.stderr)
    return getattr(e, "exit_code", 130)


@dataclass
class Scene:
    """A granular scene: model, initial state and controls.

    Attributes:
        name: scene name (default output ``NAME.usd``).
        model: the :class:`vdswarp.sph.SPHModel` (walls, meshes, device).
        state: the initial :class:`vdswarp.sph.SPHState`.
        granular: :class:`vdswarp.granular.GranularParams`.
        fps: frames per second of the output [1/s].
        steps_per_frame: granular steps per frame (each ``1 / (fps * steps_per_frame)`` s).
        meshes: ``{name: trimesh.Trimesh}`` written to USD (and drawn in the preview).
        preview_meshes: names of the meshes drawn in the preview (None: all); a box around the
            whole scene would hide the container (the ray-caster blends one transparent layer).
        inside: ``f(x (n, 3), r (n,)) -> bool (n,)``, True where a ball is inside its container
            (an analytic test, independent of the collision kernels).
        camera: ``(eye, target)`` [m] for the preview.
    """

    name: str
    model: SPHModel
    state: SPHState
    granular: GranularParams
    fps: float = 30.0
    steps_per_frame: int = 4
    meshes: dict = field(default_factory=dict)
    preview_meshes: tuple | None = None
    inside: object = None
    camera: tuple | None = None

    @property
    def dt(self) -> float:
        return 1.0 / (self.fps * self.steps_per_frame)


def _number(kind, test, expect):
    """An argparse ``type`` parsing ``kind`` and checking ``test``; errors say ``expected EXPECT``."""

    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expect}, got {text!r}") from None
        if not test(value):
            raise argparse.ArgumentTypeError(f"expected {expect}, got {text!r}")
        return value

    parse.__name__ = expect  # argparse names the type in some messages
    return parse


#: argparse types of the scene flags (argparse names the flag in the error)
positive_int = _number(int, lambda v: v >= 1, "a positive integer")
nonnegative_int = _number(int, lambda v: v >= 0, "a non-negative integer")
positive_float = _number(float, lambda v: math.isfinite(v) and v > 0, "a positive number")
ratio_float = _number(float, lambda v: math.isfinite(v) and v >= 1, "a number >= 1")


class SceneArgumentParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, ``PROG: error: argument --FLAG: ...`` (exit 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def add_common_arguments(p: argparse.ArgumentParser, *, default_frames: int = 60) -> None:
    g = p.add_argument_group("common scene flags")
    g.add_argument(
        "--device", default="cpu", help="Warp device of the SPH substeps (cpu, cuda:0; default cpu)"
    )
    g.add_argument(
        "--num-frames", type=positive_int, default=default_frames, help=f"frames (default {default_frames})"
    )
    g.add_argument(
        "--output", default=None, help="OUT.usd or OUT.usda (default NAME.usd in the current folder)"
    )
    g.add_argument(
        "--seed", type=nonnegative_int, default=0, help="random seed of the initial balls (default 0)"
    )
    g.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    g.add_argument("--preview", default=None, help="PNG of the last frame (default: OUT.png)")
    g.add_argument("--no-preview", action="store_true", help="write no PNG")
    g.add_argument("--instancer", action="store_true", help="also write a PointInstancer of spheres")
    g.add_argument(
        "--edges", action="store_true",
        help="also write each frame's Voronoi edges (empty spheres up to 2 r_max) as BasisCurves",
    )
    g.add_argument(
        "--contacts",
        choices=("diagram", "grid"),
        default="diagram",
        help="contact candidates: the Voronoi diagram's neighbour pairs (default), or a hash grid",
    )
    g.add_argument(
        "--checkpoint-every", type=nonnegative_int, default=0, help="checkpoint every N frames (0: never)"
    )
    g.add_argument("--resume", action="store_true", help="continue from OUT.ckpt.npz")


def _preview_path(args, out: Path) -> Path | None:
    if args.no_preview:
        return None
    return Path(args.preview) if args.preview is not None else out.with_suffix(".png")


def _timings_path(out: Path) -> Path:
    return out.with_name(out.stem + ".timings.json")


def _validate(args, name):
    if args.num_frames < 1:
        raise ValueError(f"--num-frames must be >= 1, got {args.num_frames}")
    if args.checkpoint_every < 0:
        raise ValueError(f"--checkpoint-every must be >= 0, got {args.checkpoint_every}")
    # the text as given (Path drops a trailing slash and turns "" into "."): an empty path or a
    # folder path is an error, not the default name or a file named like the folder
    out = check_output_path(args.output if args.output is not None else f"{name}.usd", "--output")
    if args.preview is not None:
        check_output_path(args.preview, "--preview")
    if out.suffix.lower() not in (".usd", ".usda"):
        raise ValueError(f"--output must end in .usd or .usda, got {str(out)!r}")
    # every output is checked before the run (the derived ones too): a missing folder is an
    # error, never created
    check_output_path(out, "--output")
    check_output_path(_timings_path(out), "timings file")
    if args.preview is not None and not args.no_preview and Path(args.preview).suffix.lower() != ".png":
        raise ValueError(f"--preview must end in .png, got {args.preview!r}")
    preview = _preview_path(args, out)
    if preview is not None:
        try:
            check_output_path(preview, "--preview" if args.preview else "default preview")
        except ValueError as e:
            raise type(e)(f"{e}{'' if args.preview else ' (pass --preview PATH or --no-preview)'}") from None
    if args.checkpoint_every or args.resume:
        check_output_path(_ckpt_path(out), "checkpoint")
    return out


def place_block(lo, hi, count: int, *, radius, seed=None, max_grow: int = 12):
    """``count`` non-overlapping random balls in a start block (:func:`vdswarp.sph.random_block`).

    The block is at least 2.5 r_max tall (a block thinner than a ball drops it: the cup placed 0 of
    5 balls) and grows by half in z until every ball fits; x and y are the container's business.

    Args:
        lo, hi: corners of the block [m]; ``hi[2]`` is a first guess of its top.
        count: number of balls.
        radius: a radius [m] or a range (r_min, r_max) [m] (see :func:`vdswarp.sph.sample_radii`).

    Returns:
        (positions [m] (count, 3), radii [m] (count,), top of the block [m]).

    Raises:
        ValueError: the block is narrower than the largest ball, or the balls do not fit.
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.array(hi, dtype=np.float64)
    r_max = float(np.max(radius))
    if ((hi - lo)[:2] < 2.0 * r_max).any():
        w = (hi - lo) * 1e3
        raise ValueError(f"the start block ({w[0]:.3g} x {w[1]:.3g} mm) is narrower than the largest "
                         f"ball (r_max {r_max * 1e3:.3g} mm): lower --r-max")
    hi[2] = max(hi[2], lo[2] + 2.5 * r_max)
    for _ in range(max_grow + 1):
        x, r = random_block(lo, hi, count, radius=radius, seed=seed)
        if len(r) == count:
            return x, r, float(hi[2])
        hi[2] = lo[2] + 1.5 * (hi[2] - lo[2])
    raise ValueError(f"could place only {len(r)} of {count} balls")


def check_invariants(scene: Scene, *, tol_rel: float = 1e-6) -> dict:
    """Independent checks (no diagram: a cell list of the balls, brute force for small sets): NaN,
    overlaps, escapes.

    Returns a dict ``{"max_overlap_rel", "outside", "finite"}``; :func:`assert_invariants` raises.
    """
    x = scene.state.positions.numpy().astype(np.float64)
    v = scene.state.velocities.numpy().astype(np.float64)
    r = scene.state.radii.numpy().astype(np.float64)
    finite = bool(np.isfinite(x).all() and np.isfinite(v).all())
    ov = grid_max_overlap(x, r) if len(r) > 4096 else brute_force_max_overlap(x, r)
    outside = 0
    if scene.inside is not None:
        outside = int((~scene.inside(x, r)).sum())
    return {"max_overlap_rel": ov / float(r.min()), "outside": outside, "finite": finite}


def brute_force_max_overlap(x, r, chunk: int = 512) -> float:
    """Largest ``r_i + r_j - |x_i - x_j|`` over all pairs i < j (0 if none), O(n^2) in chunks."""
    n = len(r)
    best = 0.0
    for a in range(0, n, chunk):
        xa, ra = x[a : a + chunk], r[a : a + chunk]
        d = np.sqrt(((xa[:, None, :] - x[None, :, :]) ** 2).sum(axis=2))
        ov = ra[:, None] + r[None, :] - d
        idx = np.arange(a, a + len(xa))
        ov[np.arange(len(xa)), idx] = -np.inf
        ov[:, : a + 1] = np.where(np.arange(a + 1)[None, :] < idx[:, None], ov[:, : a + 1], -np.inf)
        best = max(best, float(ov.max()))
    return best


def grid_max_overlap(x, r, chunk: int = 1 << 20) -> float:
    """:func:`brute_force_max_overlap` on a cell list: cells of 2 r_max, so an overlapping pair
    lies in one cell or two adjacent ones (13 half-neighbourhood offsets and the cell itself);
    O(n x balls per 27 cells) instead of O(n^2) (100k balls: seconds, not ~7 minutes)."""
    x = np.asarray(x, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    n = len(r)
    if n < 2:
        return 0.0
    h = 2.0 * float(r.max())
    if not h > 0.0:
        h = 1.0
    ijk = np.floor((x - x.min(axis=0)) / h).astype(np.int64) + 1  # a margin cell on every side
    dims = ijk.max(axis=0) + 2
    cell = (ijk[:, 2] * dims[1] + ijk[:, 1]) * dims[0] + ijk[:, 0]
    order = np.argsort(cell, kind="stable")
    cs = cell[order]
    xs, rs = x[order], r[order]
    best = 0.0
    offs = [(dx, dy, dz) for dz in (-1, 0, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)
            if (dz, dy, dx) > (0, 0, 0)]
    pos = np.arange(n)
    for off in [None] + offs:
        if off is None:  # pairs within a cell: each ball with the later ones of its cell
            lo = pos + 1
            hi = np.searchsorted(cs, cs, side="right")
        else:
            tgt = cs + (off[2] * dims[1] + off[1]) * dims[0] + off[0]
            lo = np.searchsorted(cs, tgt, side="left")
            hi = np.searchsorted(cs, tgt, side="right")
        cnt = np.maximum(hi - lo, 0)
        cum = np.cumsum(cnt)
        a = 0
        while a < n:  # balls [a, b) at a time, at most ~chunk pairs
            b = int(np.searchsorted(cum, (cum[a - 1] if a else 0) + chunk, side="right"))
            b = min(max(b, a + 1), n)
            c = cnt[a:b]
            tot = int(c.sum())
            if tot:
                i = np.repeat(np.arange(a, b), c)
                start = np.repeat(lo[a:b] - (np.cumsum(c) - c), c)
                j = start + np.arange(tot)
                d = np.sqrt(((xs[i] - xs[j]) ** 2).sum(axis=1))
                best = max(best, float((rs[i] + rs[j] - d).max()))
            a = b
    return best


def energy(state: SPHState, gravity) -> float:
    """Kinetic plus gravitational energy [J] (potential zero at the origin)."""
    x = state.positions.numpy().astype(np.float64)
    v = state.velocities.numpy().astype(np.float64)
    m = state.masses.numpy().astype(np.float64)
    g = np.asarray(gravity, dtype=np.float64)
    return kinetic_energy(v, m) - float(np.sum(m * (x @ g)))


@dataclass
class RunResult:
    scene: Scene
    solver: GranularSolver
    output: Path | None
    preview: Path | None
    timings: dict
    invariants: dict


def _ckpt_path(out: Path) -> Path:
    return out.with_name(out.stem + ".ckpt.npz")


def _scene_args_key(args, out: Path) -> dict:
    """The flags a checkpoint must match to be resumed (not those that leave the run unchanged:
    --checkpoint-every, --quiet, the preview). The output is its file name only (b.usd vs b.usda
    share b.ckpt.npz): the checkpoint is found beside the output, wherever that folder is now."""
    skip = {"quiet", "resume", "checkpoint_every", "func", "preview", "no_preview", "scene"}
    key = {k: v for k, v in sorted(vars(args).items()) if k not in skip and not callable(v)}
    key["output"] = out.name
    if isinstance(key.get("mesh"), str) and key["mesh"]:  # one file however it is spelled
        key["mesh"] = os.path.realpath(key["mesh"])
    return key


_CKPT_ARRAYS = ("positions", "velocities", "radii", "masses")


def _read_checkpoint(path: Path, key: str):
    """(meta, arrays) of the checkpoint at ``path`` written with the flags ``key``; ValueError
    (one line) if it is missing, unreadable or of other flags."""
    if not path.is_file():
        raise ValueError(f"--resume: no checkpoint {path}")
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
        if head != b"PK\x03\x04":
            raise ValueError("empty file" if not head else "not an .npz archive")
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: np.array(z[k]) for k in _CKPT_ARRAYS}
        int(meta["frame"]), meta["usd"]["sizes"], meta["timers"], str(meta["args"])  # noqa: B018
    except Exception as e:  # noqa: BLE001 (whatever is wrong with it, it cannot be resumed)
        raise ValueError(f"checkpoint {path} is unreadable: {e or type(e).__name__}") from None
    if meta["args"] != key:
        try:
            old, new = json.loads(meta["args"]), json.loads(key)
            diff = ", ".join(f"{k} {old.get(k)!r} (now {new.get(k)!r})" for k in sorted(set(old) | set(new))
                             if old.get(k) != new.get(k))
        except (TypeError, ValueError, AttributeError):
            diff = meta["args"]
        raise ValueError(f"--resume: {path} was written with other scene flags: {diff}")
    return meta, arrays


class _Progress(CountLines):
    """A frame bar with rate and ETA (:class:`vdswarp._progress.CountLines`)."""

    def __init__(self, total: int, quiet: bool, start: int = 0):
        super().__init__(total, quiet, start)
        self.t0 = time.perf_counter()

    def update(self, done: int, extra: str = "") -> None:
        if self.quiet:
            return
        el = time.perf_counter() - self.t0
        k = done - self.start
        rate = k / el if el > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else float("inf")
        w = 28
        fill = int(w * done / max(self.total, 1))
        bar = "#" * fill + "-" * (w - fill)
        self.show(done, f"[{bar}] {done}/{self.total} frames  {rate:5.2f} frames/s  ETA {eta:6.1f} s  {extra}")


def run_scene(build, args, name: str) -> RunResult:
    """Build and run a scene with the common flags; returns a :class:`RunResult`.

    All outputs (USD, timings JSON, PNG, checkpoint) are checked before the run. A fresh run
    removes a stale ``OUT.ckpt.npz`` (its parts folder is replaced); an interrupted run (Ctrl-C,
    SIGTERM: :class:`Terminated`) or a failed one leaves ``OUT.usd.parts/`` only when a checkpoint
    refers to it.
    """
    with terminate_as_interrupt():
        return _run_scene(build, args, name)


def _run_scene(build, args, name: str) -> RunResult:
    from ..usd import UsdWriter

    out = _validate(args, name)
    ckpt = _ckpt_path(out)
    key = json.dumps(_scene_args_key(args, out), sort_keys=True, default=str)
    meta = _read_checkpoint(ckpt, key) if args.resume else None
    scene = build(args)
    if not isinstance(scene, Scene):
        raise ValueError(f"{name}: build(args) must return a vdswarp.scenes._common.Scene, "
                         f"got {type(scene).__name__}")
    scene.granular = GranularParams(**{**scene.granular.__dict__, "contacts": args.contacts})
    solver = GranularSolver(scene.model, scene.granular)
    state = scene.state
    start_frame = 0
    timers = solver.timers
    if meta is not None:
        meta, z = meta
        n = int(z["positions"].shape[0])
        state.count = 0
        state.append(z["positions"], z["velocities"], z["radii"], z["masses"])
        assert state.count == n
        start_frame = int(meta["frame"])
        solver.timers = timers = PhaseTimers.from_dict(meta["timers"])
        # the output given now (the checkpoint's path may be relative to another folder); the
        # writer checks that the parts folder is the checkpoint's run and long enough
        writer = UsdWriter.resume(meta["usd"], out)
    else:
        writer = UsdWriter(out, fps=scene.fps, instancer=args.instancer, edges=args.edges)
        # a stale checkpoint of an earlier run: its parts folder was just replaced
        with contextlib.suppress(FileNotFoundError):
            ckpt.unlink()
    keep_parts = meta is not None  # while a checkpoint refers to the parts folder
    prog = _Progress(args.num_frames, args.quiet, start_frame)
    t_run = time.perf_counter()
    stats = {}
    worst = 0.0
    try:
        if meta is None:
            for mname, mesh in scene.meshes.items():
                writer.add_mesh(mname, mesh.vertices, mesh.faces)
            _write_frame(writer, 0, state, solver, timers)
        if not args.quiet:
            print(
                f"{name}: {state.count} balls, r {float(state.radii.numpy().min()) * 1e3:.2f}-"
                f"{float(state.radii.numpy().max()) * 1e3:.2f} mm, {scene.steps_per_frame} steps/frame x "
                f"{scene.granular.sph_substeps} SPH substeps, device {scene.model.device}, "
                f"contacts {args.contacts}",
                file=sys.stderr,
            )
        for f in range(start_frame + 1, args.num_frames + 1):
            for _ in range(scene.steps_per_frame):
                stats = solver.step(state, scene.dt)
                worst = max(worst, stats.get("max_overlap", 0.0))
            _write_frame(writer, f, state, solver, timers)
            if args.checkpoint_every and f % args.checkpoint_every == 0 and f < args.num_frames:
                with timers("write"):
                    _save_checkpoint(ckpt, f, state, writer, timers, key)
                keep_parts = True
            prog.update(f, f"contacts {stats.get('contacts', 0)}")
        prog.close()
        with timers("write"):
            writer.close()
    except BaseException:
        if keep_parts:
            writer.abort()
        else:
            writer.discard()
        raise
    wall = time.perf_counter() - t_run
    inv = check_invariants(scene)
    steps = (args.num_frames - start_frame) * scene.steps_per_frame
    timings = {
        "scene": name,
        "balls": int(state.count),
        "frames": args.num_frames,
        "steps": args.num_frames * scene.steps_per_frame,
        "device": scene.model.device,
        "contacts": args.contacts,
        "wall_seconds_this_run": wall,
        "phases": timers.as_dict(),
        "seconds_per_step": timers.total() / max(1, args.num_frames * scene.steps_per_frame),
        "max_step_overlap_m": worst,
        "invariants": inv,
    }
    timing_path = _timings_path(out)
    atomic_write(timing_path, json.dumps(timings, indent=2) + "\n")
    preview = _preview_path(args, out)
    if preview is not None:
        from ..preview import render_scene

        render_scene(scene, preview)
    with contextlib.suppress(FileNotFoundError):
        ckpt.unlink()
    if not args.quiet:
        print(timers.table(steps=max(1, steps)), file=sys.stderr)
        print(
            f"wrote {out} ({args.num_frames + 1} frames), {timing_path}"
            + (f", {preview}" if preview else "")
            + f"; max overlap {inv['max_overlap_rel']:.2e} r_min, outside {inv['outside']}",
            file=sys.stderr,
        )
    if not inv["finite"] or inv["outside"] or inv["max_overlap_rel"] > scene.granular.tolerance * 1.0001:
        raise RuntimeError(f"{name}: invariant violated: {inv}")
    return RunResult(scene, solver, out, preview, timings, inv)


def _write_frame(writer, frame, state, solver, timers):
    """One USD frame of ``state`` (phase ``write``; with edges the diagram, phase ``edges``)."""
    x = state.positions.numpy()
    r = state.radii.numpy()
    curves = None
    if writer.edges and len(r):
        # the diagram of the written positions (the solver's is of the positions before the
        # overlap resolution); the solver keeps its own, so the run is the same with or without
        with timers("edges"):
            d, _ = update_diagram(solver.diagram, x.astype(np.float64), r.astype(np.float64))
            _, counts, pts = d.edge_curves()
            curves = (counts, pts)
    with timers("write"):
        writer.write_frame(frame, x, r, velocities=state.velocities.numpy(), edges=curves)


def _save_checkpoint(path, frame, state, writer, timers, key):
    meta = {"frame": frame, "usd": writer.checkpoint(), "timers": timers.as_dict(), "args": key}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                positions=state.positions.numpy(),
                velocities=state.velocities.numpy(),
                radii=state.radii.numpy(),
                masses=state.masses.numpy(),
                meta=np.array(json.dumps(meta)),
            )


def scene_main(module_name: str, description: str, add_arguments, build, *, default_frames=60):
    """A ``main(argv)`` for a scene module (used by ``scenes/NAME.py`` and ``vdswarp run``)."""
    name = module_name.rsplit(".", 1)[-1]

    def make_parser(prog=None):
        p = SceneArgumentParser(prog=prog, description=description)
        add_arguments(p)
        add_common_arguments(p, default_frames=default_frames)
        return p

    def main(argv=None, *, prog=None) -> int:
        args = make_parser(prog).parse_args(argv)
        try:
            run_scene(build, args, name)
        except ValueError as e:
            print(f"{name}: error: {e}", file=sys.stderr)
            return 2
        except KeyboardInterrupt as e:
            return interrupted_exit(name, e)
        return 0

    main.make_parser = make_parser
    main.scene_name = name
    main.build = build
    return main


def radius_range(args_ratio: float, r_max: float):
    if not args_ratio >= 1.0:
        raise ValueError(f"--ratio must be >= 1, got {args_ratio}")
    return (r_max / args_ratio, r_max)


_ = math  # (kept for scene modules that import from here)
