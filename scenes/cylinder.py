"""Thin wrapper of :mod:`vdswarp.scenes.cylinder` (the scene ships inside the package, so ``vdswarp run cylinder``
works from an installed copy too). Run: ``python scenes/cylinder.py --num-frames 10 --output cylinder.usd``."""

import sys

from vdswarp.scenes.cylinder import main

if __name__ == "__main__":
    sys.exit(main())
