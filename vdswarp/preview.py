"""PNG previews of a ball simulation frame, ray-cast with Warp (``kernels/render.py``).

``render(centers, radii, path, meshes=...)`` writes an RGB PNG (zlib + struct, no image library);
``render_scene(scene, path)`` draws a scene's current state with its container meshes. Colours
follow the radius (small balls orange, large ones blue), so a polydisperse mix is easy to read.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np
import warp as wp

from . import _warp
from .io import atomic_write

__all__ = ["render", "render_scene", "write_png"]


def write_png(path, rgb: np.ndarray) -> None:
    """Write an (h, w, 3) uint8 image as PNG, atomically."""
    img = np.ascontiguousarray(rgb, dtype=np.uint8)
    h, w, _ = img.shape
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(tag, data):
        return (
            struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
        )

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    atomic_write(path, png)


def _radius_colors(r: np.ndarray) -> np.ndarray:
    lo, hi = float(r.min()), float(r.max())
    s = (r - lo) / (hi - lo) if hi > lo else np.full(len(r), 0.5)
    small = np.array([0.95, 0.55, 0.15])
    large = np.array([0.15, 0.4, 0.85])
    return (1 - s)[:, None] * small + s[:, None] * large


def render(
    centers,
    radii,
    path,
    *,
    meshes=(),
    eye=None,
    target=None,
    fov: float = 40.0,
    width: int = 640,
    height: int = 480,
    ground: float | None = 0.0,
    device: str = "cpu",
) -> np.ndarray:
    """Ray-cast balls (and triangle meshes) to a PNG at ``path``; returns the (h, w, 3) uint8 image.

    Args:
        centers: [m] (n, 3); radii: [m] (n,).
        meshes: trimesh meshes drawn half transparent.
        eye, target: camera position and look-at point [m] (default: from the balls' bounds).
        fov: vertical field of view [degrees].
        ground: height of a checkered ground plane [m] (None: none).
    """
    _warp.init()
    c = np.asarray(centers, dtype=np.float32).reshape(-1, 3)
    r = np.asarray(radii, dtype=np.float32).reshape(-1)
    if width < 8 or height < 8:
        raise ValueError(f"image must be at least 8 x 8 pixels, got {width} x {height}")
    if len(r) == 0:
        c = np.zeros((1, 3), np.float32) - 1e6
        r = np.full(1, 1e-9, np.float32)
    lo = (c - r[:, None]).min(axis=0)
    hi = (c + r[:, None]).max(axis=0)
    for m in meshes:
        lo = np.minimum(lo, m.bounds[0])
        hi = np.maximum(hi, m.bounds[1])
    if target is None:
        target = 0.5 * (lo + hi)
    if eye is None:
        size = float(np.linalg.norm(hi - lo))
        eye = np.asarray(target) + size * np.array([0.9, -1.3, 1.0])
    eye = np.asarray(eye, dtype=np.float64)
    fwd = np.asarray(target, dtype=np.float64) - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    dev = device
    lowers = wp.array(c - r[:, None], dtype=wp.vec3, device=dev)
    uppers = wp.array(c + r[:, None], dtype=wp.vec3, device=dev)
    bvh = wp.Bvh(lowers, uppers)
    mesh_id, has_mesh, keep = wp.uint64(0), 0, None
    if len(meshes):
        vs, fs, off = [], [], 0
        for m in meshes:
            vs.append(np.asarray(m.vertices, dtype=np.float32))
            fs.append(np.asarray(m.faces, dtype=np.int32) + off)
            off += len(m.vertices)
        keep = wp.Mesh(
            points=wp.array(np.vstack(vs), dtype=wp.vec3, device=dev),
            indices=wp.array(np.vstack(fs).reshape(-1), dtype=int, device=dev),
        )
        mesh_id, has_mesh = keep.id, 1
    from .kernels import render as _kr

    img = wp.zeros(width * height, dtype=wp.vec3, device=dev)
    light = np.array([0.4, -0.3, 0.85])
    light /= np.linalg.norm(light)
    wp.launch(
        _kr.render_pixels,
        dim=width * height,
        inputs=[
            bvh.id,
            wp.array(c, dtype=wp.vec3, device=dev),
            wp.array(r, dtype=float, device=dev),
            wp.array(_radius_colors(r).astype(np.float32), dtype=wp.vec3, device=dev),
            mesh_id,
            has_mesh,
            float(ground) if ground is not None else -1.0e30,
            wp.vec3(*eye),
            wp.vec3(*fwd),
            wp.vec3(*right),
            wp.vec3(*up),
            float(np.tan(np.radians(fov) / 2.0)),
            width,
            height,
            wp.vec3(*light),
        ],
        outputs=[img],
        device=dev,
    )
    rgb = (np.clip(img.numpy().reshape(height, width, 3), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    del keep
    write_png(path, rgb)
    return rgb


def render_scene(scene, path, **kwargs) -> np.ndarray:
    """Render a :class:`vdswarp.scenes._common.Scene`'s current state with its meshes."""
    st = scene.state
    kw = {}
    if scene.camera is not None:
        kw["eye"], kw["target"] = scene.camera
    kw.update(kwargs)
    names = scene.meshes if scene.preview_meshes is None else scene.preview_meshes
    meshes = [scene.meshes[k] for k in names]
    return render(st.positions.numpy(), st.radii.numpy(), path, meshes=meshes, **kw)
