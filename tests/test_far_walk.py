"""The walk at infinity's pruning test ``far_before`` against a sampled oracle (CPU)."""

from __future__ import annotations

import numpy as np
import warp as wp

from vdswarp import _warp

_warp.init()
from vdswarp.kernels import apollonius as K  # noqa: E402


@wp.kernel
def _eval_far(
    A: wp.array(dtype=wp.vec3d), ra: wp.array(dtype=wp.float64), X: wp.array(dtype=wp.vec3d),
    rx: wp.array(dtype=wp.float64), m: wp.array(dtype=wp.vec3d), e1: wp.array(dtype=wp.vec3d),
    e2: wp.array(dtype=wp.vec3d), rho: wp.array(dtype=wp.float64), T: wp.array(dtype=wp.float64),
    dirs: wp.array(dtype=wp.float64), beta: wp.array(dtype=wp.float64),
    hit: wp.array(dtype=wp.float64), before: wp.array(dtype=int),
):
    i = wp.tid()
    hit[i] = K.far_hit(X[i], rx[i], A[i], ra[i], m[i], e1[i], e2[i], rho[i], T[i], dirs[i])
    before[i] = 0
    if K.far_before(X[i], rx[i], A[i], ra[i], m[i], e1[i], e2[i], rho[i], T[i], dirs[i], wp.cos(beta[i]),
                    wp.sin(beta[i])):
        before[i] = 1


def _cases(rng, k, t_lo, t_hi):
    """Far circles of two balls (as ``walk_far_arcs`` builds them) and balls X near them."""
    A = rng.normal(size=(k, 3))
    B = A + rng.normal(size=(k, 3))
    ra, rb = rng.uniform(0.1, 1.0, k), rng.uniform(0.1, 1.0, k)
    T = np.exp(rng.uniform(np.log(t_lo), np.log(t_hi), k))
    u = B - A
    dab = np.linalg.norm(u, axis=1)
    u /= dab[:, None]
    s = (dab ** 2 + (ra - rb) * (ra + rb + 2 * T)) / (2 * dab)
    m = A + s[:, None] * u
    rho = np.sqrt(np.maximum((ra + T - s) * (ra + T + s), 1e-12))
    w = rng.normal(size=(k, 3))
    e1 = w - (w * u).sum(1)[:, None] * u
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(u, e1)
    dirs = rng.choice([-1.0, 1.0], k)
    # balls around the start sphere's surface (most outside it, as in a walk)
    P0 = m + rho[:, None] * e1
    g = rng.normal(size=(k, 3))
    g /= np.linalg.norm(g, axis=1)[:, None]
    rx = rng.uniform(0.05, 1.0, k)
    X = P0 + g * (T + rx + rng.uniform(0.0, 2.0, k))[:, None]
    beta = rng.uniform(0.0, 2 * np.pi, k)
    return A, ra, X, rx, m, e1, e2, rho, T, dirs, beta


def _run(args):
    k = len(args[0])
    hit = wp.zeros(k, dtype=wp.float64, device="cpu")
    before = wp.zeros(k, dtype=int, device="cpu")
    dt = [wp.vec3d, wp.float64, wp.vec3d, wp.float64, wp.vec3d, wp.vec3d, wp.vec3d, wp.float64, wp.float64,
          wp.float64, wp.float64]
    wp.launch(_eval_far, dim=k, inputs=[wp.array(a, dtype=t, device="cpu") for a, t in zip(args, dt)] + [hit, before],
              device="cpu")
    return hit.numpy(), before.numpy() != 0


def test_far_before_never_prunes_a_ball_met_before_beta():
    rng = np.random.default_rng(5)
    args = _cases(rng, 4000, 2.0, 50.0)
    A, ra, X, rx, m, e1, e2, rho, T, dirs, beta = args
    hit, before = _run(args)
    # oracle: sample the rolling sphere's centre over [0, beta] and test ball-sphere overlap
    ph = np.linspace(0.0, 1.0, 4001)[None, :] * beta[:, None]
    P = m[:, None] + rho[:, None, None] * (np.cos(dirs[:, None] * ph)[..., None] * e1[:, None]
                                           + np.sin(dirs[:, None] * ph)[..., None] * e2[:, None])
    gap = np.linalg.norm(P - X[:, None], axis=2) - rx[:, None] - T[:, None]
    start_out = gap[:, 0] > 1e-9
    met = start_out & (gap.min(axis=1) < -1e-9)
    assert met.sum() > 200 and (start_out & ~met).sum() > 200
    assert before[met].all()
    # and the closed-form angle agrees: a ball met before beta is one far_before keeps
    assert before[start_out & (hit < beta)].all()
    # it prunes: most balls that the sampled arc never meets are rejected
    assert (~before[start_out & ~met & (gap.min(axis=1) > 1e-3)]).mean() > 0.9


def test_far_before_at_the_far_radius():
    # spheres of 1e4 x the extent (the walk's far radius): the test stays conservative
    rng = np.random.default_rng(6)
    args = _cases(rng, 4000, 1e4, 1e5)
    hit, before = _run(args)
    beta = args[-1]
    assert (hit < beta).sum() > 100
    assert before[hit < beta].all()
