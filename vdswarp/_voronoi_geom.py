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


def _edge_curves(d, max_radius, pieces):
    """Cubic Bézier curves of the edges drawn within empty-sphere radius R (see
    :meth:`~vdswarp.voronoi.Diagram.edge_curves`)."""
    empty = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    if d.num_balls == 0:
        return empty
    R = float(max_radius) if max_radius is not None else 2.0 * float(d.radii.max())
    if not (np.isfinite(R) and R > 0):
        raise ValueError(f"edge_curves: max_radius must be positive and finite, got {max_radius!r}")
    pieces = max(int(pieces), 1)
    ne = len(d.edge_balls)
    ev = d.edge_vertices
    tv = np.where(ev >= 0, d.vertex_radii[np.maximum(ev, 0)] if len(d.vertex_radii) else 0.0, -np.inf)
    finite = (ev >= 0).all(axis=1) & (tv <= R).all(axis=1)
    one_end = (ev[:, 0] >= 0) & (ev[:, 1] < 0) & (tv[:, 0] <= R)
    no_end = (ev < 0).all(axis=1)
    ids = np.concatenate([np.nonzero(finite | one_end | no_end)[0], ne + np.arange(len(d.closed_edges))])
    eid, P0, P1, P2, w = _edge_bezier(d, ids, R, pieces)
    if len(eid) == 0:
        return empty
    # every kept edge has all its pieces (a piece is dropped only with its whole trisector)
    k = len(eid) // pieces
    eid = eid.reshape(k, pieces)[:, 0]
    P0, P1, P2 = (a.reshape(k, pieces, 3) for a in (P0, P1, P2))
    w = w.reshape(k, pieces)
    keep = np.ones(k, dtype=bool)
    # an edge with one end on an ellipse (near-parabolic, cut at the far radius) is drawn by
    # edge_bezier as a full turn: not drawn here; nor are vertex-less edges beyond R, or empty arcs
    first = P0[:, 0]
    last = P2[:, -1]
    span = np.linalg.norm(P0 - P2, axis=2).sum(axis=1)
    loop = np.linalg.norm(first - last, axis=1) <= 1e-9 * (1.0 + span)
    is_one = np.isin(eid, np.nonzero(one_end)[0])
    keep &= ~(loop & is_one) & (span > 0)
    closed = eid >= ne
    if closed.any():
        c = d.centers[d.closed_edges[eid[closed] - ne, 0]]
        rr = d.radii[d.closed_edges[eid[closed] - ne, 0]]
        t = np.linalg.norm(P0[closed] - c[:, None, :], axis=2) - rr[:, None]
        keep[np.nonzero(closed)[0][(t > R * (1.0 + 1e-9)).any(axis=1)]] = False
    eid, P0, P1, P2, w = eid[keep], P0[keep], P1[keep], P2[keep], w[keep]
    # rational quadratic -> cubic: handles k (P1 - P0), k (P1 - P2), k = 4 w / (3 (1 + w)):
    # exact for w = 1 (a parabola arc), the classic approximation of a circular arc otherwise
    kk = (4.0 * w / (3.0 * (1.0 + w)))[..., None]
    Q1 = P0 + kk * (P1 - P0)
    Q2 = P2 + kk * (P1 - P2)
    m = len(eid)
    pts = np.empty((m, 3 * pieces + 1, 3))
    pts[:, 0:-1:3] = P0
    pts[:, 1::3] = Q1
    pts[:, 2::3] = Q2
    pts[:, -1] = P2[:, -1]
    return eid, np.full(m, 3 * pieces + 1, dtype=np.int64), pts.reshape(-1, 3)
