"""Container geometry of the scenes with analytic inside tests (independent of the collision kernels)."""

from __future__ import annotations

import numpy as np


def cup_profile(radius=0.04, height=0.08, wall=0.004, bottom=0.005) -> np.ndarray:
    """The cup wall's cross-section in (rho, z) [m], a closed polygon (k, 2), counter-clockwise."""
    return np.array(
        [
            [0.0, 0.0],
            [radius, 0.0],
            [radius, height],
            [radius - wall, height],
            [radius - wall, bottom],
            [0.0, bottom],
        ]
    )


def cup_mesh(profile: np.ndarray, sections: int = 48):
    """A closed, outward-oriented trimesh of the cup (the profile revolved about z)."""
    import trimesh

    m = trimesh.creation.revolve(profile, sections=sections)
    if not m.is_watertight or m.volume <= 0:
        raise RuntimeError("procedural cup mesh is not closed and outward")
    return m


def polygon_distance(q: np.ndarray, poly: np.ndarray):
    """(distance to the boundary (n,), inside (n,) bool) of 2D points q (n, 2) for a closed polygon."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    e = b - a
    d = q[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("nkj,kj->nk", d, e) / np.einsum("kj,kj->k", e, e), 0.0, 1.0)
    c = a[None] + t[..., None] * e[None]
    dist = np.sqrt(((q[:, None, :] - c) ** 2).sum(axis=2)).min(axis=1)
    y = q[:, 1][:, None]
    cond = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    xint = a[None, :, 0] + (y - a[None, :, 1]) * e[None, :, 0] / np.where(
        e[None, :, 1] == 0, 1.0, e[None, :, 1]
    )
    inside = (cond & (q[:, 0][:, None] < xint)).sum(axis=1) % 2 == 1
    return dist, inside


def winding_number(
    points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, chunk: int = 256
) -> np.ndarray:
    """Generalised winding number of a closed triangle mesh at points (n, 3) (1 inside, 0 outside)."""
    tri = vertices[faces]
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s : s + chunk]
        a = tri[None, :, 0] - p[:, None]
        b = tri[None, :, 1] - p[:, None]
        c = tri[None, :, 2] - p[:, None]
        la, lb, lc = (np.linalg.norm(u, axis=2) for u in (a, b, c))
        num = np.einsum("nkj,nkj->nk", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("nkj,nkj->nk", a, b) * lc
            + np.einsum("nkj,nkj->nk", b, c) * la
            + np.einsum("nkj,nkj->nk", c, a) * lb
        )
        out[s : s + chunk] = 2.0 * np.arctan2(num, den).sum(axis=1) / (4.0 * np.pi)
    return out


def mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, reach: float) -> np.ndarray:
    """Unsigned distance [m] (n,) from points (n, 3) to a triangle mesh, capped at ``reach``.

    Exact closest points (``trimesh.triangles.closest_point``, float64) on the triangles whose
    bounding sphere comes within ``reach`` of a point; points farther than ``reach`` from every
    triangle get ``reach``. Independent of the collision kernels (no ``wp.Mesh``).
    """
    from trimesh.triangles import closest_point

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    cen = tri.mean(axis=1)
    rad = np.sqrt(((tri - cen[:, None]) ** 2).sum(axis=2)).max(axis=1)
    out = np.full(len(p), float(reach))
    for s in range(0, len(p), 256):
        q = p[s : s + 256]
        dc = np.sqrt(((q[:, None, :] - cen[None]) ** 2).sum(axis=2))
        pi, ti = np.nonzero(dc - rad[None] < reach)
        if len(pi) == 0:
            continue
        cp = closest_point(tri[ti], q[pi])
        d = np.sqrt(((cp - q[pi]) ** 2).sum(axis=1))
        np.minimum.at(out, s + pi, d)
    return out


def box_mesh(lo, hi):
    """A closed, outward-oriented trimesh of the axis-aligned box ``[lo, hi]`` [m]."""
    import trimesh

    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return m


def ground_mesh(lo, hi, z: float = 0.0):
    """The ground plane ``z`` as a quad over ``[lo, hi]`` in x and y (two triangles, normal +z)."""
    import trimesh

    v = [[lo[0], lo[1], z], [hi[0], lo[1], z], [hi[0], hi[1], z], [lo[0], hi[1], z]]
    return trimesh.Trimesh(np.asarray(v, dtype=np.float64), [[0, 1, 2], [0, 2, 3]], process=False)
