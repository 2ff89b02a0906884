"""The dam-break scene on the CPU at a coarse resolution: invariants, outputs, and the surge front
against Martin & Moyce (1952)'s measurements (n^2 = 2, loose bounds for a coarse SPH slab)."""

import csv
import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "dam_break.py"


def _scene():
    spec = importlib.util.spec_from_file_location("dam_break_scene", SCENE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# Martin & Moyce 1952, a = 2.25 in, n^2 = 2: (T, Z)
MARTIN_MOYCE = np.array(
    [
        [0.41, 1.11],
        [0.84, 1.22],
        [1.19, 1.44],
        [1.43, 1.67],
        [1.63, 1.89],
        [1.83, 2.11],
        [1.98, 2.33],
        [2.20, 2.56],
        [2.32, 2.78],
        [2.51, 3.00],
        [2.65, 3.22],
        [2.83, 3.44],
        [2.98, 3.67],
    ]
)


def test_dam_break_front_and_outputs(tmp_path):
    mod = _scene()
    csv_path = tmp_path / "front.csv"
    out = tmp_path / "db.npz"
    args = mod.build_parser().parse_args(
        [
            "--device",
            "cpu",
            "--resolution",
            "6",
            "--depth-layers",
            "2",
            "--num-frames",
            "45",
            "--quiet",
            "--front-csv",
            str(csv_path),
            "--output",
            str(out),
        ]
    )
    res = mod.run(args)
    mod.check_invariants(res["model"], res["state"])
    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["T", "Z"] and len(rows) == 46
    T = np.array([float(r["T"]) for r in rows])
    Z = np.array([float(r["Z"]) for r in rows])
    assert T[0] == 0.0 and abs(Z[0] - 1.0) < 0.02
    assert (np.diff(Z) > -0.02).all()  # the front advances
    zi = np.interp(MARTIN_MOYCE[:, 0], T, Z)
    late = MARTIN_MOYCE[:, 0] > 1.4
    rel = zi[late] / MARTIN_MOYCE[late, 1] - 1.0
    assert np.abs(rel).max() < 0.2, list(
        zip(MARTIN_MOYCE[late, 0], zi[late], MARTIN_MOYCE[late, 1], strict=True)
    )
    with np.load(out) as z:
        assert z["positions"].shape == (46, res["state"].count, 3)
        assert z["radii"].shape == (res["state"].count,)
        np.testing.assert_allclose(z["times"][-1], 45 * 0.005)


def test_dam_break_cli_and_usd(tmp_path):
    pytest.importorskip("pxr")
    out = tmp_path / "db.usd"
    p = subprocess.run(
        [
            sys.executable,
            str(SCENE),
            "--device",
            "cpu",
            "--resolution",
            "4",
            "--depth-layers",
            "1",
            "--num-frames",
            "3",
            "--output",
            str(out),
            "--seed",
            "2",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    assert "ETA" in p.stderr and "ball-steps/s" in p.stderr
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(out))
    pts = UsdGeom.Points(stage.GetPrimAtPath("/dam_break/balls"))
    assert len(pts.GetPointsAttr().Get(3)) == 4 * 8 * 1
    bad = subprocess.run(
        [sys.executable, str(SCENE), "--resolution", "1", "--device", "cpu", "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and "--resolution" in bad.stderr
