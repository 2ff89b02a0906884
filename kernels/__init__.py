"""Warp kernels of vdswarp, one module per physical concern (installed as ``vdswarp.kernels``).

- ``apollonius``: tangent spheres of three and four balls, trisector edges, grid queries, edge tracing
  for the Voronoi diagram of balls.
- ``hashtable``: the open-addressing table that finds the diagram's vertices by key.

A rule for code here: Warp does not short-circuit ``and`` / ``or`` in kernels and functions (every
operand is evaluated, on the CPU and on CUDA), so a guard such as ``if i >= 0 and a[i] > 0`` reads
``a[-1]``, and ``if cheap and expensive(...)`` always pays for ``expensive``. Write hot or guarding
predicates as nested ``if`` statements (``apollonius.region_bits``, ``arc_candidate``: -10% on a
build).
"""
