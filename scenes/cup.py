"""Balls poured into a cup (thesis Figure 7.20); a thin wrapper of :mod:`vdswarp.scenes.cup`.

Run: ``python scenes/cup.py --num-frames 45 --output cup.usd`` (or ``vdswarp run scenes/cup.py``).
"""

import sys

from vdswarp.scenes.cup import main

if __name__ == "__main__":
    sys.exit(main())
