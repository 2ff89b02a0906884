"""Thin wrapper of :mod:`vdswarp.scenes.cube` (the scene ships inside the package, so ``vdswarp run cube``
works from an installed copy too). Run: ``python scenes/cube.py --num-frames 10 --output cube.usd``."""

import sys

from vdswarp.scenes.cube import main

if __name__ == "__main__":
    sys.exit(main())
