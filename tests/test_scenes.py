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


@pytest.mark.parametrize("name", ["bunny", "cup"])
def test_mesh_scene_inside_tests_the_distance(name, tmp_path):
    """A ball whose centre is outside the mesh but whose surface is in it counts as a violation."""
    import importlib

    mod = importlib.import_module(f"vdswarp.scenes.{name}")
    sc = mod.build(_args(mod, tmp_path, name))
    mesh = sc.model.mesh
    k = np.argsort(mesh.area_faces)[-20:]  # large faces: their centre is far from other faces
    c = np.asarray(mesh.triangles_center)[k]
    n = np.asarray(mesh.face_normals)[k]
    r = np.full(len(k), 0.001)
    assert not sc.inside(c + n * (0.5 * r)[:, None], r).any()
    x = c + n * (1.001 * r)[:, None]
    ok = (x > sc.model.box[0] + r[:, None]).all(axis=1) & (x < sc.model.box[1] - r[:, None]).all(axis=1)
    assert sc.inside(x, r)[ok].all() and ok.sum() > 5


@pytest.mark.parametrize("balls", [250, 1000])
def test_cube_places_every_ball(balls, tmp_path):
    """--balls 250 gave 246 and --balls 1000 565, silently: the block now grows with the count."""
    import importlib

    mod = importlib.import_module("vdswarp.scenes.cube")
    args = _args(mod, tmp_path, "cube")
    args.balls = balls
    sc = mod.build(args)
    x = sc.state.positions.numpy()
    r = sc.state.radii.numpy()
    assert sc.state.count == balls
    assert sc.inside(x.astype(np.float64), r.astype(np.float64)).all()


def _run_script(name, *argv, timeout=120):
    return subprocess.run(
        [sys.executable, str(REPO / "scenes" / f"{name}.py"), *argv],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.parametrize(
    ("flag", "value"), [("--seed", "-1"), ("--num-frames", "0"), ("--balls", "x"), ("--ratio", "0.5")]
)
def test_script_argument_errors_are_one_line_naming_the_flag(flag, value):
    rc = _run_script("plane", flag, value)
    assert rc.returncode == 2
    lines = rc.stderr.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0] and "Traceback" not in rc.stderr, rc.stderr


def test_script_interrupt_is_one_line_and_130(tmp_path):
    import signal
    import time

    out = tmp_path / "p.usd"
    cmd = [sys.executable, str(REPO / "scenes" / "plane.py"), "--num-frames", "100000", "--output", str(out)]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    t = time.time()
    line = proc.stderr.readline()  # "plane: N balls, ..." once the run starts
    assert line.startswith("plane:"), line
    time.sleep(max(0.0, 1.0 - (time.time() - t)))
    proc.send_signal(signal.SIGINT)
    err = proc.stderr.read()
    assert proc.wait(timeout=60) == 130
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "plane: interrupted", err
    assert not out.exists()


@pytest.mark.parametrize(
    ("name", "prims"), [("plane", {"ground"}), ("cup", {"cup", "box"}), ("bunny", {"bunny", "box"})]
)
def test_every_container_is_in_the_usd(name, prims, tmp_path):
    import importlib

    from pxr import Usd, UsdGeom

    mod = importlib.import_module(f"vdswarp.scenes.{name}")
    run_scene(mod.build, _args(mod, tmp_path, name, frames=1), name)
    stage = Usd.Stage.Open(str(tmp_path / f"{name}.usd"))
    meshes = {p.GetName() for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)}
    assert prims <= meshes, meshes


@pytest.mark.parametrize(("name", "drawn"), [("cup", ["cup"]), ("bunny", ["bunny"]), ("plane", [])])
def test_preview_draws_only_the_container(name, drawn, tmp_path, monkeypatch):
    """The catch box around the cup (and the bunny's box) is in the USD, but drawn in the preview it
    hid the container (the ray-caster blends one transparent layer)."""
    import importlib

    from vdswarp import preview

    mod = importlib.import_module(f"vdswarp.scenes.{name}")
    sc = mod.build(_args(mod, tmp_path, name))
    seen = {}
    monkeypatch.setattr(preview, "render", lambda x, r, path, meshes=(), **kw: seen.setdefault("m", meshes))
    preview.render_scene(sc, tmp_path / "p.png")
    assert [id(m) for m in seen["m"]] == [id(sc.meshes[k]) for k in drawn]
    assert len(sc.meshes) > len(drawn)


def test_grid_overlap_check_matches_brute_force():
    # the end-of-run invariant check of large scenes uses a cell list (brute force was O(n^2):
    # ~7 minutes after a 100k-ball run); both must give the same largest overlap
    from vdswarp.scenes._common import brute_force_max_overlap, grid_max_overlap

    rng = np.random.default_rng(3)
    for n, ratio in ((2, 1), (40, 1), (700, 10), (1500, 1), (1200, 30)):
        x = rng.uniform(0, 2.0 * n ** (1 / 3), (n, 3))
        r = 0.15 * rng.uniform(1.0, ratio, n)
        np.testing.assert_allclose(grid_max_overlap(x, r, chunk=997), brute_force_max_overlap(x, r), atol=1e-12)
    # no overlap at all, and one overlapping pair across a cell boundary
    x = np.array([[0.0, 0, 0], [3.0, 0, 0], [5.9, 0.1, 0.05]])
    r = np.array([1.0, 1.0, 1.5])
    assert grid_max_overlap(x[:2], r[:2]) == brute_force_max_overlap(x[:2], r[:2]) == 0.0
    np.testing.assert_allclose(grid_max_overlap(x, r), brute_force_max_overlap(x, r), atol=1e-12)


@pytest.mark.parametrize("name", sorted(SCENES))
def test_scenes_place_every_ball_at_ratio_10(name, tmp_path):
    # the bunny's pour block was thinner than 2 r_max at --ratio 10: --balls 80 gave 37 balls of
    # ratio 5, silently; every scene places all balls, of the asked ratio, or says it cannot
    import importlib

    mod = importlib.import_module(f"vdswarp.scenes.{name}")
    args = _args(mod, tmp_path, name, frames=1)
    args.balls, args.ratio = 80, 10.0
    scene = mod.build(args)
    r = scene.state.radii.numpy()
    assert len(r) == 80 and r.max() / r.min() > 8.0


def test_edges_flag_writes_the_diagram_and_leaves_the_run_unchanged(tmp_path):
    import importlib

    from pxr import Usd, UsdGeom

    from vdswarp import voronoi

    mod = importlib.import_module("vdswarp.scenes.plane")
    (tmp_path / "e").mkdir()
    a = run_scene(mod.build, _args(mod, tmp_path, "plane", frames=2), "plane")
    b = run_scene(mod.build, _args(mod, tmp_path / "e", "plane", frames=2, extra=("--edges",)), "plane")
    sa = Usd.Stage.Open(str(a.output))
    sb = Usd.Stage.Open(str(b.output))
    pa = UsdGeom.Points(sa.GetPrimAtPath("/World/balls")).GetPointsAttr()
    pb = UsdGeom.Points(sb.GetPrimAtPath("/World/balls")).GetPointsAttr()
    np.testing.assert_array_equal(np.array(pa.Get(2)), np.array(pb.Get(2)))
    assert not sa.GetPrimAtPath("/World/edges")
    bc = UsdGeom.BasisCurves(sb.GetPrimAtPath("/World/edges"))
    assert bc.GetPointsAttr().GetTimeSamples() == [0.0, 1.0, 2.0]
    # frame 2's curves are those of the diagram of frame 2's balls
    x = np.array(pb.Get(2), dtype=np.float64)
    widths = UsdGeom.Points(sb.GetPrimAtPath("/World/balls")).GetWidthsAttr().Get(2)
    r = np.array(widths, dtype=np.float64) / 2
    r_true = b.scene.state.radii.numpy().astype(np.float64)
    np.testing.assert_allclose(r, r_true, rtol=1e-6)
    _, counts, pts = voronoi.build(x, r_true).edge_curves()
    assert list(bc.GetCurveVertexCountsAttr().Get(2)) == list(counts) and len(counts) > 0
    np.testing.assert_allclose(np.array(bc.GetPointsAttr().Get(2)), pts, atol=1e-6)


@pytest.mark.parametrize("name", sorted(SCENES))
@pytest.mark.parametrize(("balls", "ratio"), [(1, 1.0), (5, 2.0), (10, 2.0)])
def test_scenes_place_a_few_balls(name, balls, ratio, tmp_path):
    # the start block's height grew with the count, so a few balls got a block thinner than one
    # ball: cup --balls 5 placed 0, --balls 10 placed 6, cylinder --ratio 1 --balls 1 failed
    import importlib

    mod = importlib.import_module(f"vdswarp.scenes.{name}")
    args = _args(mod, tmp_path, name, frames=1)
    args.balls, args.ratio = balls, ratio
    scene = mod.build(args)
    x = scene.state.positions.numpy().astype(np.float64)
    r = scene.state.radii.numpy().astype(np.float64)
    assert len(r) == balls and scene.inside(x, r).all()
