"""USD writer: reopened with pxr (time samples, widths, bounds, units), atomic output, resume."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from vdswarp.usd import UsdWriter


def _frames(k, n=20, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1, 1, (n, 3)) for _ in range(k)], rng.uniform(0.01, 0.1, n)


def test_points_time_samples_widths_bounds_units(tmp_path):
    import trimesh

    out = tmp_path / "a.usd"
    xs, r = _frames(3)
    w = UsdWriter(out, fps=24.0, instancer=True)
    w.add_mesh("box", trimesh.creation.box().vertices, trimesh.creation.box().faces)
    for k, x in enumerate(xs):
        w.write_frame(k, x, r, velocities=x * 2)
        assert not out.exists()  # appears only at the end
    w.close()
    assert not (tmp_path / "a.usd.parts").exists()
    st = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageMetersPerUnit(st) == 1.0 and UsdGeom.GetStageUpAxis(st) == "Z"
    assert st.GetTimeCodesPerSecond() == 24.0
    assert (st.GetStartTimeCode(), st.GetEndTimeCode()) == (0, 2)
    pts = UsdGeom.Points(st.GetPrimAtPath("/World/balls"))
    assert pts.GetPointsAttr().GetTimeSamples() == [0.0, 1.0, 2.0]
    np.testing.assert_allclose(np.array(pts.GetWidthsAttr().Get(1)), 2 * r, rtol=1e-6)
    np.testing.assert_allclose(np.array(pts.GetPointsAttr().Get(2)), xs[2], atol=1e-6)
    np.testing.assert_allclose(np.array(pts.GetVelocitiesAttr().Get(0)), 2 * xs[0], atol=1e-6)
    assert list(pts.GetIdsAttr().Get(0)) == list(range(20))
    bb = UsdGeom.BBoxCache(1, ["default"]).ComputeWorldBound(pts.GetPrim()).ComputeAlignedRange()
    np.testing.assert_allclose(np.array(bb.GetMin()), (xs[1] - r[:, None]).min(0), atol=1e-6)
    np.testing.assert_allclose(np.array(bb.GetMax()), (xs[1] + r[:, None]).max(0), atol=1e-6)
    assert UsdGeom.Mesh(st.GetPrimAtPath("/World/box")).GetFaceVertexCountsAttr().Get() is not None
    inst = UsdGeom.PointInstancer(st.GetPrimAtPath("/World/instancer"))
    assert inst.GetPositionsAttr().GetTimeSamples() == [0.0, 1.0, 2.0]


def test_resume_writes_the_same_file(tmp_path):
    xs, r = _frames(5)
    a = tmp_path / "a.usda"
    w = UsdWriter(a, fps=30)
    for k, x in enumerate(xs):
        w.write_frame(k, x, r)
    w.close()
    b = tmp_path / "b.usda"
    w = UsdWriter(b, fps=30)
    for k in range(3):
        w.write_frame(k, xs[k], r)
    meta = w.checkpoint()
    w.write_frame(3, xs[3] + 1.0, r)  # written after the checkpoint: lost on resume
    w.abort()
    w = UsdWriter.resume(meta)
    for k in range(3, 5):
        w.write_frame(k, xs[k], r)
    w.close()
    assert a.read_text() == b.read_text()


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="must end in"):
        UsdWriter(tmp_path / "x.txt", fps=30)
    with pytest.raises(ValueError, match="fps"):
        UsdWriter(tmp_path / "x.usd", fps=0)
    w = UsdWriter(tmp_path / "x.usd", fps=30)
    w.write_frame(1, np.zeros((1, 3)), np.ones(1))
    with pytest.raises(ValueError, match="increase"):
        w.write_frame(1, np.zeros((1, 3)), np.ones(1))
    w.abort()


def test_widths_round_down_and_exact_primvars(tmp_path):
    out = tmp_path / "p.usd"
    rng = np.random.default_rng(4)
    x, r = rng.uniform(0, 20, (200, 3)), rng.uniform(0.5, 1.5, 200)
    w = UsdWriter(out, fps=1.0, exact=True)
    w.write_frame(0, x, r)
    w.close()
    st = Usd.Stage.Open(str(out))  # kept: a prim is valid only while its stage lives
    prim = st.GetPrimAtPath("/World/balls")
    widths = np.array(UsdGeom.Points(prim).GetWidthsAttr().Get(0), dtype=np.float64)
    assert (widths <= 2 * r).all() and np.allclose(widths, 2 * r, rtol=1e-6)
    pv = UsdGeom.PrimvarsAPI(prim)
    assert pv.GetPrimvar("vdswarp:centers").GetInterpolation() == UsdGeom.Tokens.vertex
    np.testing.assert_array_equal(np.array(pv.GetPrimvar("vdswarp:centers").Get(0)), x)
    np.testing.assert_array_equal(np.array(pv.GetPrimvar("vdswarp:radii").Get(0)), r)


def test_parts_folder_of_something_else_is_never_deleted(tmp_path):
    out = tmp_path / "o.usd"
    parts = tmp_path / "o.usd.parts"
    parts.mkdir()
    (parts / "junk").write_text("mine")
    with pytest.raises(ValueError, match="not the parts folder"):
        UsdWriter(out, fps=30.0)
    assert (parts / "junk").read_text() == "mine"
    # an interrupted run's streams are replaced
    (parts / "junk").unlink()
    (parts / "points").write_text("stale")
    w = UsdWriter(out, fps=30.0)
    w.write_frame(0, np.zeros((1, 3)), np.ones(1))
    w.close()
    assert out.exists() and not parts.exists()


def test_edge_curves_are_basis_curves_and_resume(tmp_path):
    from vdswarp import voronoi

    xs, r = _frames(4, n=30)
    curves = [voronoi.build(x, r).edge_curves()[1:] for x in xs]
    a = tmp_path / "a.usda"
    w = UsdWriter(a, fps=30, edges=True)
    for k, x in enumerate(xs):
        w.write_frame(k, x, r, edges=curves[k] if k != 2 else None)  # frame 2: no curves
    w.close()
    st = Usd.Stage.Open(str(a))
    bc = UsdGeom.BasisCurves(st.GetPrimAtPath("/World/edges"))
    kind = (bc.GetTypeAttr().Get(), bc.GetBasisAttr().Get(), bc.GetWrapAttr().Get())
    assert kind == ("cubic", "bezier", "nonperiodic")
    assert bc.GetWidthsInterpolation() == "constant"
    np.testing.assert_allclose(bc.GetWidthsAttr().Get()[0], 0.1 * r.min(), rtol=1e-6)
    assert bc.GetPointsAttr().GetTimeSamples() == [0.0, 1.0, 2.0, 3.0]
    for k in (0, 3):
        assert list(bc.GetCurveVertexCountsAttr().Get(k)) == list(curves[k][0])
        np.testing.assert_allclose(np.array(bc.GetPointsAttr().Get(k)), curves[k][1], atol=1e-6)
    assert len(bc.GetPointsAttr().Get(2)) == 0
    # checkpoint + resume with edges gives the same file
    b = tmp_path / "b.usda"
    w = UsdWriter(b, fps=30, edges=True)
    for k in range(2):
        w.write_frame(k, xs[k], r, edges=curves[k])
    meta = w.checkpoint()
    w.abort()
    w = UsdWriter.resume(meta)
    for k in range(2, 4):
        w.write_frame(k, xs[k], r, edges=curves[k] if k != 2 else None)
    w.close()
    assert a.read_text() == b.read_text()
    w = UsdWriter(tmp_path / "c.usd", fps=30)
    with pytest.raises(ValueError, match="edges=True"):
        w.write_frame(0, xs[0], r, edges=curves[0])
    w.abort()
    w = UsdWriter(tmp_path / "d.usd", fps=30, edges=True)
    with pytest.raises(ValueError, match="3k \\+ 1"):
        w.write_frame(0, xs[0], r, edges=(np.array([5]), np.zeros((5, 3))))
    w.abort()


def test_resume_checks_the_run_and_never_pads_a_stream(tmp_path):
    """A checkpoint's parts folder replaced by a newer run, or a stream shorter than recorded:
    resume refused (truncate() used to pad it with NUL bytes: an unreadable USD, exit 0)."""
    xs, r = _frames(4)
    out = tmp_path / "a.usd"
    w = UsdWriter(out, fps=30)
    for k in range(3):
        w.write_frame(k, xs[k], r)
    meta = w.checkpoint()
    w.abort()
    points = out.with_name("a.usd.parts") / "points"
    full = points.read_bytes()
    points.write_bytes(full[: len(full) // 2])
    with pytest.raises(ValueError, match="points holds .* fewer than the"):
        UsdWriter.resume(meta)
    assert points.read_bytes() == full[: len(full) // 2]  # untouched, not padded
    points.write_bytes(full)
    w = UsdWriter(out, fps=30)  # a newer run on the same output (it replaces the folder)
    for k in range(4):
        w.write_frame(k, xs[k], r)
    w.abort()
    with pytest.raises(ValueError, match="belongs to another run"):
        UsdWriter.resume(meta)
    # resumed under the output given now, whatever path the checkpoint recorded
    w = UsdWriter(out, fps=30)
    w.write_frame(0, xs[0], r)
    meta = w.checkpoint() | {"path": str(tmp_path / "elsewhere" / "a.usd")}
    w.abort()
    w = UsdWriter.resume(meta, out)
    w.write_frame(1, xs[1], r)
    w.close()
    st = Usd.Stage.Open(str(out))
    assert UsdGeom.Points(st.GetPrimAtPath("/World/balls")).GetPointsAttr().GetTimeSamples() == [0.0, 1.0]


def test_second_writer_on_a_live_output_refuses(tmp_path):
    out = tmp_path / "o.usd"
    x, r = np.zeros((2, 3)), np.ones(2)
    w = UsdWriter(out, fps=30.0)
    w.write_frame(0, x, r)
    with pytest.raises(ValueError, match=f"in use by another running writer \\(pid {os.getpid()}\\)"):
        UsdWriter(out, fps=30.0)
    w.write_frame(1, x, r)  # the first one's streams are intact
    w.close()
    st = Usd.Stage.Open(str(out))
    assert UsdGeom.Points(st.GetPrimAtPath("/World/balls")).GetPointsAttr().GetTimeSamples() == [0.0, 1.0]
    # another process: refused while it lives, replaced once it is dead (SIGKILL: no cleanup)
    code = (f"from vdswarp.usd import UsdWriter; w = UsdWriter({str(out)!r}, fps=30.0); "
            "print('ready', flush=True); input()")
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        with pytest.raises(ValueError, match=f"pid {proc.pid}"):
            UsdWriter(out, fps=30.0)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    w = UsdWriter(out, fps=30.0)
    w.write_frame(0, x, r)
    w.close()
    assert not (tmp_path / "o.usd.parts").exists()
