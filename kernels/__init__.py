"""Warp kernels of vdswarp, one module per physical concern (installed as ``vdswarp.kernels``).

- ``apollonius``: tangent spheres of three and four balls, trisector edges, grid queries, edge tracing
  for the Voronoi diagram of balls.
"""
