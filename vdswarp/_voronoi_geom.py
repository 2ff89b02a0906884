"""Edge geometry (points at a radius, Bézier arcs) and the incremental update of a diagram."""

from __future__ import annotations

import numpy as np


def _edge_points_at_radius(d, radius, edges):
    raise NotImplementedError


def _edge_bezier(d, edges, max_radius, pieces):
    raise NotImplementedError


def _update(d, new_centers, new_radii):
    raise NotImplementedError
