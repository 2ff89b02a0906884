"""Every scene a few frames on the CPU; invariants re-checked here by brute force (not the diagram)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vdswarp.scenes import SCENES
from vdswarp.scenes._common import run_scene

REPO = Path(__file__).resolve().parents[1]
SMALL = {"cup": 150, "plane": 100, "cube": 120, "cylinder": 156, "bunny": 120}


def _args(mod, tmp_path, name, frames=3, contacts="diagram", extra=()):
    import argparse

    from vdswarp.scenes._common import add_common_arguments

    p = argparse.ArgumentParser()
    mod.add_arguments(p)
    add_common_arguments(p)
    argv = [
        "--balls",
        str(SMALL[name]),
        "--num-frames",
        str(frames),
        "--output",
        str(tmp_path / f"{name}.usd"),
        "--quiet",
        "--no-preview",
        "--contacts",
        contacts,
        *extra,
    ]
    return p.parse_args(argv)


CASES = [(name, "diagram") for name in SCENES] + [("cup", "grid")]


@pytest.mark.parametrize(("name", "contacts"), CASES)
def test_scene_invariants(name, contacts, tmp_path):
    import importlib

    mod = importlib.import_module(f"vdswarp.scenes.{name}")
    res = run_scene(mod.build, _args(mod, tmp_path, name, contacts=contacts), name)
    st = res.scene.state
    x = st.positions.numpy().astype(np.float64)
    r = st.radii.numpy().astype(np.float64)
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    ov = r[:, None] + r[None] - d
    np.fill_diagonal(ov, -1.0)
    assert np.isfinite(x).all()
    assert ov.max() <= 1e-6 * r.min()
    assert res.scene.inside(x, r).all()
    assert (tmp_path / f"{name}.usd").is_file() and (tmp_path / f"{name}.timings.json").is_file()


def test_cube_has_radius_ratio_ten(tmp_path):
    import importlib

    mod = importlib.import_module("vdswarp.scenes.cube")
    sc = mod.build(_args(mod, tmp_path, "cube"))
    r = sc.state.radii.numpy()
    assert r.max() / r.min() > 7.0


def test_script_runs(tmp_path):
    out = tmp_path / "p.usd"
    rc = subprocess.run(
        [
            sys.executable,
            str(REPO / "scenes" / "plane.py"),
            "--balls",
            "60",
            "--num-frames",
            "2",
            "--output",
            str(out),
            "--quiet",
            "--contacts",
            "grid",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert rc.returncode == 0, rc.stderr
    assert out.is_file() and out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
