"""Thin wrapper of :mod:`vdswarp.scenes.plane` (the scene ships inside the package, so ``vdswarp run plane``
works from an installed copy too). Run: ``python scenes/plane.py --num-frames 10 --output plane.usd``."""

import sys

from vdswarp.scenes.plane import main

if __name__ == "__main__":
    sys.exit(main())
