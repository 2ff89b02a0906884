"""Thin wrapper of :mod:`vdswarp.scenes.bunny` (the scene ships inside the package, so ``vdswarp run bunny``
works from an installed copy too). Run: ``python scenes/bunny.py --num-frames 10 --output bunny.usd``."""

import sys

from vdswarp.scenes.bunny import main

if __name__ == "__main__":
    sys.exit(main())
