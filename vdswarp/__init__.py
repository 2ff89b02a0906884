"""vdswarp: the Voronoi diagram of balls, sphere packing and granular simulation on NVIDIA Warp.

Public entry points (one canonical import path each):

- :mod:`vdswarp.voronoi` -- ``build(centers, radii) -> Diagram``, ``Diagram.update(new_centers)``
- :mod:`vdswarp.io` -- ``read_balls``, ``write_balls`` (XYZR text and ``.npz``)
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
