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


SMALL = ["--device", "cpu", "--resolution", "4", "--depth-layers", "1", "--seed", "2"]


def _cli(*argv, timeout=300):
    return subprocess.run(
        [sys.executable, str(SCENE), *argv], capture_output=True, text=True, timeout=timeout
    )


def test_dam_break_cli_and_usd(tmp_path):
    """The USD follows the export spec (vdswarp.usd.UsdWriter): Points with per-frame positions,
    widths = 2 r, velocities and ids; the tank as a Mesh; defaultPrim, units, up axis, time codes."""
    pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom

    out = tmp_path / "db.usd"
    frames, frame_dt = 3, 0.005
    p = _cli(*SMALL, "--num-frames", str(frames), "--output", str(out))
    assert p.returncode == 0, p.stderr
    # stderr is a pipe, not a terminal: full progress lines with rate and ETA, never "\r"
    assert "\r" not in p.stderr
    prog = [ln for ln in p.stderr.splitlines() if ln.startswith("frame ")]
    assert len(prog) == frames and all("ball-steps/s" in ln and "ETA" in ln for ln in prog)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["db.usd"]  # no parts folder, no temp file

    stage = Usd.Stage.Open(str(out))
    assert stage.GetDefaultPrim().GetPath() == "/World"
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert stage.GetTimeCodesPerSecond() == pytest.approx(1.0 / frame_dt)
    assert stage.GetFramesPerSecond() == pytest.approx(1.0 / frame_dt)
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, float(frames))

    pts = UsdGeom.Points(stage.GetPrimAtPath("/World/balls"))
    assert pts
    n = 4 * 8 * 1
    a, r = 0.1, 0.1 / 8
    times = pts.GetPointsAttr().GetTimeSamples()
    assert times == [float(k) for k in range(frames + 1)]
    assert pts.GetVelocitiesAttr().GetTimeSamples() == times
    assert pts.GetIdsAttr().GetTimeSamples() == times
    x0 = np.asarray(pts.GetPointsAttr().Get(0))
    x3 = np.asarray(pts.GetPointsAttr().Get(frames))
    v0 = np.asarray(pts.GetVelocitiesAttr().Get(0))
    v3 = np.asarray(pts.GetVelocitiesAttr().Get(frames))
    assert x0.shape == x3.shape == v3.shape == (n, 3)
    assert np.isfinite(x3).all() and np.isfinite(v3).all()
    assert np.abs(v0).max() == 0.0  # released from rest
    assert v3[:, 2].mean() < -0.05  # the column falls: velocities are the simulation's
    assert not np.allclose(x0, x3)
    for t in times:
        np.testing.assert_array_equal(np.asarray(pts.GetIdsAttr().Get(t)), np.arange(n))
        w = np.asarray(pts.GetWidthsAttr().Get(t))
        assert w.shape == (n,) and np.all(w <= 2 * r) and np.allclose(w, 2 * r, rtol=1e-6)
    assert pts.GetWidthsInterpolation() == UsdGeom.Tokens.vertex
    # the column starts in [0, a] x [0, depth] x [0, 2a] (lattice jitter 0.01 r)
    assert x0[:, 0].max() + r <= a + 0.02 * r and x0[:, 2].max() + r <= 2 * a + 0.02 * r

    tank = UsdGeom.Mesh(stage.GetPrimAtPath("/World/tank"))
    assert tank
    v = np.asarray(tank.GetPointsAttr().Get(), dtype=np.float64)
    faces = np.asarray(tank.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    assert list(tank.GetFaceVertexCountsAttr().Get()) == [3] * 12
    np.testing.assert_allclose(v.min(axis=0), [0, 0, 0], atol=1e-7)
    np.testing.assert_allclose(v.max(axis=0), [5 * a, 2 * r, 3 * a], rtol=1e-6)
    # closed and outward: the signed volume is the box's
    tri = v[faces]
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    assert vol == pytest.approx(5 * a * 2 * r * 3 * a, rel=1e-6)
    # every ball (all frames) lies inside the tank mesh's box
    for t in times:
        x = np.asarray(pts.GetPointsAttr().Get(t))
        assert (x >= v.min(axis=0) + r - 1e-6).all() and (x <= v.max(axis=0) - r + 1e-6).all()


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--num-frames", "0"], "--num-frames"),
        (["--num-frames", "-2"], "--num-frames"),
        (["--frame-dt", "0"], "--frame-dt"),
        (["--width", "nan"], "--width"),
        (["--resolution", "1"], "--resolution"),
        (["--depth-layers", "0"], "--depth-layers"),
        (["--output", "{tmp}/x.usdc"], "--output"),
        (["--output", "{tmp}/missing/x.usd"], "--output"),
        (["--output", "{tmp}/missing/x.npz"], "--output"),
        (["--front-csv", "{tmp}/missing/f.csv", "--output", "{tmp}/ok.usd"], "--front-csv"),
    ],
)
def test_dam_break_bad_flags_are_one_line_errors(tmp_path, capsys, argv, flag):
    """Bad flags: one stderr line naming the flag, exit status 2, nothing written or created."""
    mod = _scene()
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    if "--output" not in argv:
        argv += ["--output", str(tmp_path / "db.usd")]
    try:
        rc = mod.main([*SMALL, "--num-frames", "2", *argv] if "--num-frames" not in argv else [*SMALL, *argv])
    except SystemExit as e:  # argparse
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dam_break: error:") and flag in lines[0], err
    assert list(tmp_path.iterdir()) == []


def test_dam_break_num_frames_zero_cli(tmp_path):
    """The reported failure: ``--num-frames 0`` was accepted with exit 0."""
    out = tmp_path / "db.usd"
    p = _cli(*SMALL, "--num-frames", "0", "--output", str(out))
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.count("\n") == 1 and "--num-frames" in p.stderr, p.stderr
    assert list(tmp_path.iterdir()) == []
    # run() called directly (no argparse) refuses it too
    mod = _scene()
    args = mod.build_parser().parse_args([*SMALL, "--output", str(out)])
    args.num_frames = 0
    with pytest.raises(ValueError, match="--num-frames"):
        mod.run(args)
    assert list(tmp_path.iterdir()) == []


def test_dam_break_quiet_and_failure_leave_nothing(tmp_path, capsys, monkeypatch):
    """--quiet prints nothing; a failing run (invariant) writes no USD, CSV or parts folder."""
    pytest.importorskip("pxr")
    mod = _scene()
    out, csv_path = tmp_path / "db.usda", tmp_path / "front.csv"
    argv = [*SMALL, "--num-frames", "2", "--output", str(out), "--front-csv", str(csv_path)]
    assert mod.main([*argv, "--quiet"]) == 0
    cap = capsys.readouterr()
    assert cap.err == "" and cap.out == ""
    assert sorted(x.name for x in tmp_path.iterdir()) == ["db.usda", "front.csv"]
    for x in tmp_path.iterdir():
        x.unlink()

    def broken(model, state, **kw):
        raise AssertionError("1 balls outside the tank, e.g. ball 0")

    monkeypatch.setattr(mod, "check_invariants", broken)
    assert mod.main(argv) == 1
    err = capsys.readouterr().err
    assert err.splitlines()[-1].startswith("dam_break: error: invariant violated:")
    assert list(tmp_path.iterdir()) == []


def test_dam_break_progress_on_a_terminal(monkeypatch, capsys):
    """On a terminal the progress line updates in place (\\r); elsewhere ~10 full lines."""
    mod = _scene()

    def run(tty):
        monkeypatch.setattr(sys.stderr, "isatty", lambda: tty, raising=False)
        prog = mod.CountLines(40, quiet=False)
        for f in range(1, 41):
            prog.show(f, f"frame {f}/40")
        prog.close()
        return capsys.readouterr().err

    err = run(True)
    assert err.count("\r") == 40 and err.endswith("frame 40/40\n")
    err = run(False)
    assert "\r" not in err and err.splitlines() == [f"frame {f}/40" for f in range(4, 41, 4)]
