"""Edge geometry (points at a radius, Bézier arcs) of a :class:`~vdswarp.voronoi.Diagram`."""

from __future__ import annotations

import numpy as np
import warp as wp

from .kernels import apollonius as K


def _edge_inputs(d, edges):
    """Edge arrays (closed vertex-less ellipses appended as edges with no vertex)."""
    eb = np.concatenate([d.edge_balls, d.closed_edges]).astype(np.int32)
    ev = np.concatenate([d.edge_vertices, -np.ones((len(d.closed_edges), 2), dtype=np.int64)]).astype(np.int32)
    ed = np.concatenate([d.edge_dirs, np.ones(len(d.closed_edges))])
    ids = np.arange(len(eb)) if edges is None else np.asarray(edges, dtype=np.int64).ravel()
    if len(ids) and (ids.min() < 0 or ids.max() >= len(eb)):
        bad = int(ids[(ids < 0) | (ids >= len(eb))][0])
        raise ValueError(f"edge index {bad} out of range: the diagram has {len(d.edge_balls)} edges and "
                         f"{len(d.closed_edges)} closed edges (indices 0..{len(eb) - 1})")
    dev = "cpu"
    return (
        ids,
        [
            wp.array(d.centers, dtype=wp.vec3d, device=dev),
            wp.array(d.radii, dtype=wp.float64, device=dev),
            wp.array(eb[ids], dtype=wp.vec3i, device=dev),
            wp.array(ev[ids], dtype=wp.vec2i, device=dev),
            wp.array(ed[ids], dtype=wp.float64, device=dev),
            wp.array(d.vertex_centers.reshape(-1, 3), dtype=wp.vec3d, device=dev),
            wp.array(d.vertex_radii, dtype=wp.float64, device=dev),
        ],
    )


def _far_radius(d):
    if len(d.centers) == 0:
        return 1.0
    return float(np.linalg.norm(np.ptp(d.centers, axis=0)) + 2.0 * d.radii.max() + 1.0)


def _edge_points_at_radius(d, radius, edges):
    ids, inputs = _edge_inputs(d, edges)
    m = len(ids)
    if m == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    out_p = wp.zeros((m, 2), dtype=wp.vec3d, device="cpu")
    out_n = wp.zeros(m, dtype=int, device="cpu")
    wp.launch(K.edge_points_at_radius, m, inputs + [radius, _far_radius(d), out_p, out_n], device="cpu")
    cnt = out_n.numpy()
    pts = out_p.numpy()
    sel = np.arange(2)[None, :] < cnt[:, None]
    return np.repeat(ids, cnt), pts[sel]


def _edge_bezier(d, edges, max_radius, pieces):
    ids, inputs = _edge_inputs(d, edges)
    pieces = max(int(pieces), 1)
    m = len(ids) * pieces
    if m == 0:
        z = np.zeros((0, 3))
        return np.zeros(0, dtype=np.int64), z, z, z, np.zeros(0)
    t_far = float(max_radius) if max_radius is not None else _far_radius(d)
    out_p = wp.zeros((m, 3), dtype=wp.vec3d, device="cpu")
    out_w = wp.zeros(m, dtype=wp.float64, device="cpu")
    wp.launch(K.edge_bezier_pieces, m, inputs + [t_far, pieces, out_p, out_w], device="cpu")
    P = out_p.numpy()
    w = out_w.numpy()
    eid = np.repeat(ids, pieces)
    ok = w > 0
    return eid[ok], P[ok, 0], P[ok, 1], P[ok, 2], w[ok]
