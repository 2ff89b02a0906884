"""Streaming USD export of ball simulations (``UsdGeom.Points`` per frame, containers as meshes).

:class:`UsdWriter` writes each frame as it is computed into per-attribute stream files in a
``OUT.usd.parts/`` folder beside the output (memory does not grow with the frame count); ``close``
assembles one USD text layer (``#usda 1.0``; valid as ``.usd`` or ``.usda``) into a temporary
file and renames it onto ``OUT.usd`` (the file appears atomically), then removes the folder.

The stage (z up, ``metersPerUnit`` = 1, ``timeCodesPerSecond`` = ``framesPerSecond`` = fps,
start/end time codes = first/last frame written):

- ``/World/balls``: ``UsdGeom.Points`` with time-sampled ``points`` [m], ``widths`` = 2 r [m]
  (vertex interpolation), ``velocities`` [m/s], ``ids`` (stable ball ids) and ``extent``. The
  schema's types are 32-bit floats: widths are rounded down (a drawn ball is never larger than
  the ball), positions to the nearest float. With ``exact=True`` (packings) the float64 values
  are also written as ``primvars:vdswarp:centers`` (``double3[]``) and
  ``primvars:vdswarp:radii`` (``double[]``): a packing valid to 1e-9 stays valid there, while
  float32 positions can overlap by ~1e-7 of the coordinates.
- ``/World/<name>``: each container or obstacle as a static ``UsdGeom.Mesh``.
- ``/World/instancer`` (``instancer=True``): a ``UsdGeom.PointInstancer`` of a unit sphere with
  time-sampled ``positions``, ``scales`` = r, ``protoIndices`` and ``ids``, for viewers that draw
  points poorly; the Points prim is then made invisible.
- ``/World/edges`` (``edges=True``): ``UsdGeom.BasisCurves`` (``cubic``, ``bezier`` basis) with
  time-sampled ``points`` [m], ``curveVertexCounts`` and ``extent``, and one constant width: the
  edges of each frame's Voronoi diagram (:meth:`vdswarp.voronoi.Diagram.edge_curves`).

The parts folder is created complete (a random run id in ``id``, a ``lock`` file) under a
temporary name and renamed into place. A live writer holds an exclusive ``flock`` on ``lock`` (released
by :meth:`~UsdWriter.close`, :meth:`~UsdWriter.abort` or the death of its process): a second writer on
the same output refuses to start instead of deleting the first one's streams. A folder that holds
only an earlier, dead run's files is replaced; anything else there is an error, never deleted.
A writer can be checkpointed (:meth:`UsdWriter.checkpoint` gives the run id and the stream sizes)
and reopened with :meth:`UsdWriter.resume`, which checks that the folder is that run's and that no
stream is shorter than the checkpoint records, then truncates the streams to it, so a resumed run
writes the same file as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import uuid
from pathlib import Path

import numpy as np

from .io import atomic_path, check_output_path

try:
    import fcntl
except ImportError:  # not POSIX: no lock (two writers on one output are then the user's problem)
    fcntl = None

__all__ = ["UsdWriter", "SUFFIXES"]

SUFFIXES = (".usd", ".usda")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _vec3_text(a: np.ndarray, fmt: str = "%.9g", dtype=np.float32) -> str:
    a = np.asarray(a, dtype=dtype).reshape(-1, 3)
    if len(a) == 0:
        return "[]"
    s = (f"({fmt}, {fmt}, {fmt}), " * len(a)) % tuple(a.ravel().tolist())
    return "[" + s[:-2] + "]"


def _float32_down(a: np.ndarray) -> np.ndarray:
    """float32 values not above the float64 ones (a rounded-up width would overlap a neighbour)."""
    a = np.asarray(a, dtype=np.float64)
    f = a.astype(np.float32)
    up = f.astype(np.float64) > a
    f[up] = np.nextafter(f[up], np.float32(-np.inf))
    return f


def _scalar_text(a: np.ndarray, fmt: str = "%.9g") -> str:
    a = np.asarray(a).ravel()
    if len(a) == 0:
        return "[]"
    s = ((fmt + ", ") * len(a)) % tuple(a.tolist())
    return "[" + s[:-2] + "]"


class UsdWriter:
    """Write a time-sampled USD stage of balls, one frame at a time.

    Args:
        path: output ``.usd`` or ``.usda`` file.
        fps: frames per second (time codes per second) [1/s].
        instancer: also write a PointInstancer of spheres.
        exact: also write the float64 centres and radii as primvars (see the module docstring).
        edges: also write a ``BasisCurves`` prim of the diagram's edges (``write_frame(edges=)``).
        edge_width: its curve width [m] (default: a tenth of the first frame's smallest radius).
        kind: what wrote the stage ("granular", "packing", "sph"), in its customLayerData.
        root: name of the root Xform prim.
    """

    _STREAMS = ("extent", "points", "widths", "velocities", "ids")
    _INST_STREAMS = ("i_positions", "i_scales", "i_proto", "i_ids")
    _EXACT_STREAMS = ("x_centers", "x_radii")
    _EDGE_STREAMS = ("e_extent", "e_counts", "e_points")

    def __init__(self, path, *, fps: float, instancer: bool = False, root: str = "World", exact: bool = False,
                 kind: str = "granular", edges: bool = False, edge_width: float | None = None, _resume=None):
        self.path = Path(path)
        if self.path.suffix.lower() not in SUFFIXES:
            raise ValueError(f"USD output must end in {' or '.join(SUFFIXES)}, got {str(path)!r}")
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be positive, got {fps!r}")
        if not _NAME.match(root):
            raise ValueError(f"root prim name {root!r} is not a valid USD identifier")
        self.fps = float(fps)
        self.instancer = bool(instancer)
        self.exact = bool(exact)
        self.edges = bool(edges)
        if edge_width is not None and not (np.isfinite(edge_width) and edge_width > 0):
            raise ValueError(f"edge_width must be positive, got {edge_width!r}")
        self.edge_width = None if edge_width is None else float(edge_width)
        self.kind = str(kind)  # what wrote the stage (customLayerData "vdswarp")
        self.root = root
        self.parts = self.path.with_name(self.path.name + ".parts")
        self._lock_fd = None
        names = (self._STREAMS + (self._INST_STREAMS if self.instancer else ())
                 + (self._EXACT_STREAMS if self.exact else ()) + (self._EDGE_STREAMS if self.edges else ()))
        self._files = {}
        self.closed = False
        if _resume is None:
            self.run_id = uuid.uuid4().hex
            self._create_parts()
            self.meshes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
            self.first_frame = None
            self.last_frame = None
            try:
                self._files = {k: open(self.parts / k, "w", encoding="ascii") for k in names}
            except BaseException:
                self.discard()
                raise
        else:
            meta = _resume
            if not self.parts.is_dir():
                raise ValueError(f"cannot resume USD output: {self.parts} is missing")
            self._lock_fd = self._lock_existing()
            try:
                self.run_id = self._check_resumable(meta, names)
                self.first_frame = meta["first_frame"]
                self.last_frame = meta["last_frame"]
                self.meshes = {}
                for name in meta["meshes"]:
                    with np.load(self.parts / f"mesh_{name}.npz") as z:
                        self.meshes[name] = (z["vertices"], z["faces"])
                for k in names:  # every stream is at least as long as recorded: truncation only cuts
                    f = open(self.parts / k, "r+", encoding="ascii")
                    self._files[k] = f
                    f.truncate(int(meta["sizes"][k]))
                    f.seek(int(meta["sizes"][k]))
            except BaseException:
                self.abort()
                raise

    # -- the parts folder ----------------------------------------------------------------------------
    def _create_parts(self) -> None:
        """Make the parts folder (id, locked lock file) under a temporary name and rename it into
        place: another writer never sees it half made."""
        check_output_path(self.path, "USD output")
        if self.parts.exists() or self.parts.is_symlink():
            self._remove_stale_parts()
        # named before it exists: an interrupt right after the mkdir still removes it
        tmp = self.parts.with_name(f".{self.parts.name}.{self.run_id[:12]}.tmp")
        try:
            os.mkdir(tmp)
            (tmp / "id").write_text(self.run_id + "\n", encoding="ascii")
            self._lock_fd = os.open(tmp / "lock", os.O_RDWR | os.O_CREAT, 0o666)
            if fcntl is not None:
                fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            os.write(self._lock_fd, f"{os.getpid()}\n".encode())
            try:
                os.rename(tmp, self.parts)
            except OSError:  # another writer made it since the check
                raise ValueError(self._busy_message("?")) from None
        except BaseException:
            self._release()
            shutil.rmtree(tmp, ignore_errors=True)
            raise

    def _busy_message(self, pid) -> str:
        return (f"{self.parts} is in use by another running writer (pid {pid}): wait for it to finish "
                "or choose another output")

    def _lock_existing(self) -> int | None:
        """Lock ``parts/lock`` of an existing folder (made if missing); ValueError if a live writer
        holds it. Returns the descriptor (None without fcntl)."""
        if fcntl is None:
            return None
        fd = os.open(self.parts / "lock", os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            os.close(fd)
            raise ValueError(self._busy_message(pid)) from None
        except BaseException:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return fd

    def _release(self) -> None:
        """Give up the lock (closing the descriptor releases the flock)."""
        fd, self._lock_fd = getattr(self, "_lock_fd", None), None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)

    def __del__(self):
        self._release()

    def _check_resumable(self, meta: dict, names) -> str:
        """The run id, once the folder is shown to be the checkpoint's run with every stream at
        least as long as it records; else ValueError (nothing is changed)."""
        run_id = meta.get("id")
        try:
            on_disk = (self.parts / "id").read_text(encoding="ascii").strip()
        except OSError:
            on_disk = None
        if not run_id or on_disk != run_id:
            raise ValueError(f"cannot resume USD output: {self.parts} belongs to another run than the "
                             "checkpoint (it was rewritten after it)")
        for k in names:
            want = int(meta["sizes"][k])
            try:
                have = (self.parts / k).stat().st_size
            except OSError:
                raise ValueError(f"cannot resume USD output: stream {self.parts / k} is missing") from None
            if have < want:
                raise ValueError(f"cannot resume USD output: stream {self.parts / k} holds {have} bytes, "
                                 f"fewer than the {want} the checkpoint records")
        for name in meta["meshes"]:
            if not (self.parts / f"mesh_{name}.npz").is_file():
                raise ValueError(f"cannot resume USD output: {self.parts / f'mesh_{name}.npz'} is missing")
        return run_id

    def _remove_stale_parts(self) -> None:
        """Remove the parts folder of an earlier (interrupted, dead) run; refuse anything else."""
        ours = {*self._STREAMS, *self._INST_STREAMS, *self._EXACT_STREAMS, *self._EDGE_STREAMS, "id", "lock"}

        def is_ours(e):
            n = e.name
            return n in ours or (n.startswith("mesh_") and n.endswith(".npz")) or (
                n.startswith(".mesh_") and n.endswith(".tmp.npz"))  # a mesh being written when killed

        entries = list(self.parts.iterdir()) if self.parts.is_dir() and not self.parts.is_symlink() else None
        if entries is None or any(not e.is_file() or e.is_symlink() or not is_ours(e) for e in entries):
            raise ValueError(f"{self.parts} exists and is not the parts folder of a vdswarp USD output: "
                             "move it away or choose another --output")
        fd = self._lock_existing() if (self.parts / "lock").exists() else None
        try:
            shutil.rmtree(self.parts)
        finally:
            if fd is not None:
                os.close(fd)

    # -- content -----------------------------------------------------------------------------------
    def add_mesh(self, name: str, vertices, faces) -> None:
        """A static triangle mesh prim ``/World/<name>`` (vertices [m] (V, 3), faces (F, 3))."""
        if not _NAME.match(name) or name in ("balls", "instancer", "edges"):
            raise ValueError(f"mesh name {name!r} is not a valid, free USD prim name")
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"mesh {name!r}: face indices out of range for {len(v)} vertices")
        self.meshes[name] = (v, f)
        with atomic_path(self.parts / f"mesh_{name}.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, vertices=v, faces=f)

    def write_frame(self, frame: int, positions, radii, *, velocities=None, ids=None, edges=None) -> None:
        """Append one frame (time code ``frame``): positions [m] (n, 3), radii [m] (n,); with
        ``edges=True`` at construction, ``edges`` = (vertex counts (K,), control points (P, 3) [m])
        of cubic Bézier curves (None: no curves this frame)."""
        if self.closed:
            raise ValueError("UsdWriter is closed")
        frame = int(frame)
        if self.last_frame is not None and frame <= self.last_frame:
            raise ValueError(f"frames must increase: {frame} after {self.last_frame}")
        x = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        r = np.asarray(radii, dtype=np.float64).reshape(-1)
        n = len(x)
        if r.shape != (n,):
            raise ValueError(f"radii must have shape ({n},), got {r.shape}")
        v = np.zeros((n, 3)) if velocities is None else np.asarray(velocities).reshape(n, 3)
        ids = np.arange(n) if ids is None else np.asarray(ids).reshape(n)
        if edges is not None and not self.edges:
            raise ValueError("write_frame: edges given, but the writer was made without edges=True")
        if self.edges:
            counts, cpts = (np.zeros(0, np.int64), np.zeros((0, 3))) if edges is None else edges
            counts = np.asarray(counts, dtype=np.int64).reshape(-1)
            cpts = np.asarray(cpts, dtype=np.float64).reshape(-1, 3)
            if counts.sum() != len(cpts) or (counts < 4).any() or ((counts - 1) % 3 != 0).any():
                raise ValueError(f"write_frame: edge curves need 3k + 1 >= 4 points each, summing to "
                                 f"the {len(cpts)} points given")
            if self.edge_width is None:
                self.edge_width = 0.1 * float(r.min()) if n else 1e-3
        if n:
            lo = (x - r[:, None]).min(axis=0)
            hi = (x + r[:, None]).max(axis=0)
        else:
            lo = hi = np.zeros(3)
        key = f"        {frame}: "
        pts = _vec3_text(x)
        f = self._files
        f["extent"].write(key + _vec3_text(np.stack([lo, hi])) + ",\n")
        f["points"].write(key + pts + ",\n")
        f["widths"].write(key + _scalar_text(_float32_down(2.0 * r)) + ",\n")
        f["velocities"].write(key + _vec3_text(v) + ",\n")
        f["ids"].write(key + _scalar_text(ids.astype(np.int64), "%d") + ",\n")
        if self.exact:
            f["x_centers"].write(key + _vec3_text(x, "%.17g", np.float64) + ",\n")
            f["x_radii"].write(key + _scalar_text(r, "%.17g") + ",\n")
        if self.instancer:
            f["i_positions"].write(key + pts + ",\n")
            f["i_scales"].write(key + _vec3_text(np.repeat(r[:, None], 3, axis=1)) + ",\n")
            f["i_proto"].write(key + _scalar_text(np.zeros(n, dtype=np.int64), "%d") + ",\n")
            f["i_ids"].write(key + _scalar_text(ids.astype(np.int64), "%d") + ",\n")
        if self.edges:
            elo, ehi = (cpts.min(axis=0), cpts.max(axis=0)) if len(cpts) else (np.zeros(3), np.zeros(3))
            f["e_extent"].write(key + _vec3_text(np.stack([elo, ehi])) + ",\n")
            f["e_counts"].write(key + _scalar_text(counts, "%d") + ",\n")
            f["e_points"].write(key + _vec3_text(cpts) + ",\n")
        if self.first_frame is None:
            self.first_frame = frame
        self.last_frame = frame

    # -- checkpoint / resume ---------------------------------------------------------------------
    def checkpoint(self) -> dict:
        """Flush the streams; a dict (JSON-able) that :meth:`resume` restores the writer from."""
        for fh in self._files.values():
            fh.flush()
            os.fsync(fh.fileno())
        return {
            "path": os.path.abspath(self.path),
            "id": self.run_id,
            "fps": self.fps,
            "instancer": self.instancer,
            "exact": self.exact,
            "edges": self.edges,
            "edge_width": self.edge_width,
            "kind": self.kind,
            "root": self.root,
            "first_frame": self.first_frame,
            "last_frame": self.last_frame,
            "sizes": {k: fh.tell() for k, fh in self._files.items()},
            "meshes": list(self.meshes),
        }

    @classmethod
    def resume(cls, meta: dict, path=None) -> UsdWriter:
        """Reopen a writer from :meth:`checkpoint`'s dict (frames after it are dropped).

        Args:
            meta: the dict of :meth:`checkpoint`.
            path: the output now (default: the absolute path the checkpoint recorded); its parts
                folder must be the checkpoint's run (same id) with no stream shorter than recorded.

        Raises:
            ValueError: the folder is missing, another run's, in use, or shorter than recorded.
        """
        return cls(
            meta["path"] if path is None else path, fps=meta["fps"], instancer=meta["instancer"],
            root=meta["root"], exact=meta.get("exact", False), kind=meta.get("kind", "granular"),
            edges=meta.get("edges", False), edge_width=meta.get("edge_width"), _resume=meta
        )

    # -- assembly ----------------------------------------------------------------------------------
    def close(self) -> Path:
        """Assemble the stage atomically at ``path`` and remove the parts folder; returns the path."""
        if self.closed:
            return self.path
        for fh in self._files.values():
            fh.close()
        start = 0 if self.first_frame is None else self.first_frame
        end = start if self.last_frame is None else self.last_frame
        meta = {"vdswarp": self.kind, "frames": 0 if self.first_frame is None else end - start + 1}
        with atomic_path(self.path) as tmp:
            with open(tmp, "w", encoding="ascii") as out:
                out.write(
                    "#usda 1.0\n(\n"
                    f'    defaultPrim = "{self.root}"\n'
                    f"    startTimeCode = {start}\n"
                    f"    endTimeCode = {end}\n"
                    f"    timeCodesPerSecond = {self.fps:.9g}\n"
                    f"    framesPerSecond = {self.fps:.9g}\n"
                    "    metersPerUnit = 1\n"
                    '    upAxis = "Z"\n'
                    f"    customLayerData = {{\n        string vdswarp = '{json.dumps(meta)}'\n    }}\n"
                    ")\n\n"
                    f'def Xform "{self.root}"\n{{\n'
                )
                out.write('    def Points "balls"\n    {\n')
                if self.instancer:
                    out.write('        token visibility = "invisible"\n')
                self._attr(out, "float3[] extent", "extent")
                self._attr(out, "point3f[] points", "points")
                out.write('        float[] widths (\n            interpolation = "vertex"\n        )\n')
                self._attr(out, "float[] widths", "widths")
                self._attr(out, "vector3f[] velocities", "velocities")
                self._attr(out, "int64[] ids", "ids")
                if self.exact:
                    for decl, stream in (("double3[] primvars:vdswarp:centers", "x_centers"),
                                         ("double[] primvars:vdswarp:radii", "x_radii")):
                        out.write(f'        {decl} (\n            interpolation = "vertex"\n        )\n')
                        self._attr(out, decl, stream)
                out.write("    }\n")
                for name, (v, f) in self.meshes.items():
                    lo, hi = (v.min(axis=0), v.max(axis=0)) if len(v) else (np.zeros(3), np.zeros(3))
                    out.write(
                        f'\n    def Mesh "{name}"\n    {{\n'
                        f"        float3[] extent = {_vec3_text(np.stack([lo, hi]))}\n"
                        f"        int[] faceVertexCounts = {_scalar_text(np.full(len(f), 3), '%d')}\n"
                        f"        int[] faceVertexIndices = {_scalar_text(f, '%d')}\n"
                        f"        point3f[] points = {_vec3_text(v)}\n"
                        '        uniform token subdivisionScheme = "none"\n'
                        "        color3f[] primvars:displayColor = [(0.7, 0.75, 0.8)]\n"
                        "        float[] primvars:displayOpacity = [0.35]\n"
                        "    }\n"
                    )
                if self.edges:
                    out.write(
                        '\n    def BasisCurves "edges"\n    {\n'
                        '        uniform token type = "cubic"\n'
                        '        uniform token basis = "bezier"\n'
                        '        uniform token wrap = "nonperiodic"\n'
                        f"        float[] widths = [{self.edge_width or 1e-3:.9g}] (\n"
                        '            interpolation = "constant"\n        )\n'
                        "        color3f[] primvars:displayColor = [(0.9, 0.35, 0.1)]\n"
                    )
                    self._attr(out, "float3[] extent", "e_extent")
                    self._attr(out, "int[] curveVertexCounts", "e_counts")
                    self._attr(out, "point3f[] points", "e_points")
                    out.write("    }\n")
                if self.instancer:
                    out.write(
                        '\n    def PointInstancer "instancer"\n    {\n'
                        f"        rel prototypes = </{self.root}/instancer/prototypes/sphere>\n"
                    )
                    self._attr(out, "point3f[] positions", "i_positions")
                    self._attr(out, "float3[] scales", "i_scales")
                    self._attr(out, "int[] protoIndices", "i_proto")
                    self._attr(out, "int64[] ids", "i_ids")
                    out.write(
                        '        def Scope "prototypes"\n        {\n'
                        '            def Sphere "sphere"\n            {\n'
                        "                double radius = 1\n"
                        "            }\n        }\n    }\n"
                    )
                out.write("}\n")
        shutil.rmtree(self.parts, ignore_errors=True)
        self._release()
        self.closed = True
        return self.path

    def _attr(self, out, decl: str, stream: str) -> None:
        out.write(f"        {decl}.timeSamples = {{\n")
        with open(self.parts / stream, encoding="ascii") as fh:
            shutil.copyfileobj(fh, out, 1 << 20)
        out.write("        }\n")

    def abort(self) -> None:
        """Close the streams without writing the stage (the parts folder stays for a resume)."""
        for fh in self._files.values():
            fh.close()
        self._release()
        self.closed = True

    def discard(self) -> None:
        """Close the streams and remove the parts folder (an unfinished output nothing resumes)."""
        for fh in self._files.values():
            fh.close()
        if self._lock_fd is not None or fcntl is None:  # the folder is ours to remove
            shutil.rmtree(self.parts, ignore_errors=True)
        self._release()
        self.closed = True
