"""Generators of small ball sets with closed vertex-less edges and far-only faces (numpy only).

Shared by the tests (``test_voronoi.py``), ``benchmarks/completeness.py`` and
``benchmarks/gpu_check.py`` (which runs where pytest is not installed).
"""

from __future__ import annotations

import numpy as np


def groove_set(rng):
    """Two large overlapping balls, small balls around the circle where they cut (each small one
    closes loops with both), and tiny balls on the small ones: balls on two or more closed
    edges, some of them also on vertices."""
    k = int(rng.integers(6, 16))
    ang = rng.uniform(0, 2 * np.pi, k)
    rad = rng.uniform(0.3, 0.6, k)
    small = np.column_stack([rng.normal(0, 0.08, k), rad * np.cos(ang), rad * np.sin(ang)])
    rs = rng.uniform(0.08, 0.2, k)
    m = int(rng.integers(2, 8))
    host = rng.integers(0, k, m)
    u = rng.normal(size=(m, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    tiny = small[host] + u * rs[host, None] * rng.uniform(0.8, 1.2, (m, 1))
    c = np.vstack([[-0.9, 0, 0], [0.9, 0, 0], small, tiny])
    return c, np.concatenate([[1.0, 1.0], rs, rng.uniform(0.02, 0.08, m)])


def satellite_set(rng):
    """Small balls on the surface of a big one, half of them clustered round the first."""
    k = int(rng.integers(4, 14))
    u = rng.normal(size=(k, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    u[k // 2:] = u[0] + 0.2 * rng.normal(size=(k - k // 2, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    c = np.vstack([[0, 0, 0], u * rng.uniform(0.9, 1.15, (k, 1))])
    return c, np.concatenate([[1.0], rng.uniform(0.05, 0.3, k)])
