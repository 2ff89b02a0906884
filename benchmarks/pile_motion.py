"""How still a settled pile is: motion of the balls in a window of frames of a scene's USD.

Reads the time-sampled ``UsdGeom.Points`` of a file written by a scene (e.g. ``vdswarp run
--num-frames 200 --output cup200.usd``) and prints, for the frames ``--start`` to the last, the
range of the centre of mass's height (volume-weighted) and the balls' displacement over every
``--every`` frames (median, 90th percentile, largest) and per frame (mean).

    vdswarp run --num-frames 200 --output cup200.usd --no-preview --quiet
    python benchmarks/pile_motion.py cup200.usd --start 150
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("usd")
    ap.add_argument("--start", type=int, default=150, help="first frame of the window")
    ap.add_argument("--every", type=int, default=10, help="frames per displacement")
    a = ap.parse_args(argv)
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(a.usd)
    prims = [p for p in stage.Traverse() if p.IsA(UsdGeom.Points)]
    if not prims:
        raise SystemExit(f"{a.usd}: no UsdGeom.Points")
    pts = UsdGeom.Points(prims[0])
    times = [t for t in pts.GetPointsAttr().GetTimeSamples() if t >= a.start]
    if len(times) <= a.every:
        raise SystemExit(f"{a.usd}: fewer than {a.every + 1} frames from frame {a.start}")
    x = np.array([np.array(pts.GetPointsAttr().Get(t)) for t in times], dtype=np.float64)
    vol = (np.array(pts.GetWidthsAttr().Get(times[0]), dtype=np.float64) / 2.0) ** 3
    com = (x[:, :, 2] * vol).sum(axis=1) / vol.sum()
    step = np.linalg.norm(x[a.every:] - x[:-a.every], axis=2)
    frame = np.linalg.norm(x[1:] - x[:-1], axis=2).mean(axis=1)
    print(f"frames {int(times[0])}-{int(times[-1])}, {x.shape[1]} balls (radii "
          f"{vol.min() ** (1 / 3) * 1e3:.2f}-{vol.max() ** (1 / 3) * 1e3:.2f} mm)")
    print(f"centre of mass height {com.min() * 1e3:.3f}-{com.max() * 1e3:.3f} mm")
    print(f"displacement per {a.every} frames: median {np.median(step) * 1e3:.3f} mm, "
          f"90th percentile {np.quantile(step, 0.9) * 1e3:.3f} mm, largest {step.max() * 1e3:.3f} mm")
    print(f"mean displacement per frame {frame.min() * 1e3:.3f}-{frame.max() * 1e3:.3f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
