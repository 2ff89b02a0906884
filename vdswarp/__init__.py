"""vdswarp: the Voronoi diagram of balls, sphere packing and granular simulation on NVIDIA Warp.

Public entry points (one canonical import path each):

- :mod:`vdswarp.voronoi` -- ``build(centers, radii) -> Diagram``, ``Diagram.insert``, ``Diagram.update``
- :mod:`vdswarp.io` -- ``read_balls``, ``write_balls`` (XYZR text and ``.npz``)
- :mod:`vdswarp.sph` -- the SPH solver; :mod:`vdswarp.packing`, :mod:`vdswarp.granular`
"""

import importlib.util as _ilu
import sys as _sys
from pathlib import Path as _Path

__version__ = "0.1.0"
__all__ = ["__version__"]


def _map_source_kernels() -> None:
    """In a source checkout ``kernels/`` sits beside ``vdswarp/``; the installed distribution maps it
    to ``vdswarp.kernels``. A source tree always uses its own ``kernels/``, also where it shadows an
    install of another checkout (whose kernels would not match this tree's Python)."""
    if "vdswarp.kernels" in _sys.modules:
        return
    here = _Path(__file__).resolve().parent
    src = here.parent / "kernels" / "__init__.py"
    if (here / "kernels").is_dir() or not src.is_file():
        return  # an installed wheel (vdswarp/kernels) or no source tree: the normal import
    spec = _ilu.spec_from_file_location("vdswarp.kernels", src, submodule_search_locations=[str(src.parent)])
    mod = _ilu.module_from_spec(spec)
    _sys.modules["vdswarp.kernels"] = mod
    spec.loader.exec_module(mod)


_map_source_kernels()
