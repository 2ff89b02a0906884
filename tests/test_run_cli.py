"""``vdswarp run``: default scene, scene paths, timings JSON, checkpoint + resume == uninterrupted."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from vdswarp import cli
from vdswarp.granular import GranularSolver


def _last_points(path):
    st = Usd.Stage.Open(str(path))
    a = UsdGeom.Points(st.GetPrimAtPath("/World/balls")).GetPointsAttr()
    return np.array(a.Get(a.GetTimeSamples()[-1])), a.GetTimeSamples()


def test_default_is_cup_with_preview_and_timings(tmp_path):
    out = tmp_path / "c.usd"
    assert (
        cli.main(
            [
                "run",
                "--balls",
                "60",
                "--num-frames",
                "2",
                "--output",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    t = json.loads((tmp_path / "c.timings.json").read_text())
    assert t["scene"] == "cup" and t["balls"] == 60
    assert {"sph", "diagram", "resolve", "write"} <= set(t["phases"]["seconds"])
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"


def test_scene_path_and_errors(tmp_path, capsys):
    out = tmp_path / "p.usd"
    assert (
        cli.main(
            [
                "run",
                "scenes/plane.py",
                "--balls",
                "40",
                "--num-frames",
                "1",
                "--output",
                str(out),
                "--quiet",
                "--no-preview",
                "--contacts",
                "grid",
            ]
        )
        == 0
    )
    assert out.is_file()
    assert cli.main(["run", "nosuch"]) == 2
    assert "unknown scene" in capsys.readouterr().err
    assert cli.main(["run", "cup", "--output", str(tmp_path / "x.obj")]) == 2


def test_resume_equals_uninterrupted(tmp_path, monkeypatch):
    common = [
        "run",
        "cylinder",
        "--balls",
        "80",
        "--num-frames",
        "4",
        "--quiet",
        "--no-preview",
        "--checkpoint-every",
        "2",
    ]
    a = tmp_path / "a.usd"
    assert cli.main(common + ["--output", str(a)]) == 0
    b = tmp_path / "b.usd"
    real = GranularSolver.step
    calls = {"n": 0}

    def failing(self, state, dt):
        calls["n"] += 1
        if calls["n"] > 13:  # during frame 4, after the checkpoint at frame 2
            raise KeyboardInterrupt
        return real(self, state, dt)

    monkeypatch.setattr(GranularSolver, "step", failing)
    assert cli.main(common + ["--output", str(b)]) == 130
    assert not b.exists() and (tmp_path / "b.ckpt.npz").exists()
    monkeypatch.setattr(GranularSolver, "step", real)
    # resumed with the output spelled another way (the same file)
    assert cli.main(common + ["--output", str(tmp_path) + "/./b.usd", "--resume"]) == 0
    xa, ta = _last_points(a)
    xb, tb = _last_points(b)
    assert ta == tb == [0.0, 1.0, 2.0, 3.0, 4.0]
    np.testing.assert_array_equal(xa, xb)
    with pytest.raises(SystemExit):
        cli.main(["run", "cylinder", "--num-frames", "x"])
