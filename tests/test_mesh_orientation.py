"""Orientation of closed meshes by ``sph.load_mesh`` (even-odd rule of the closed parts), the repair
notes, and the refusal of meshes whose inside is ambiguous; packing into such meshes."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import trimesh

from vdswarp import packing
from vdswarp.cli import main as cli_main
from vdswarp.sph import load_mesh


def _box(side, centre=(0.0, 0.0, 0.0), inverted=False):
    m = trimesh.creation.box(extents=(side, side, side))
    m.apply_translation(centre)
    if inverted:
        m.invert()
    return m


def _cat(*parts):
    return trimesh.util.concatenate(list(parts))


def _sphere(r, centre=(0.0, 0.0, 0.0), subdivisions=3):
    m = trimesh.creation.icosphere(subdivisions, radius=r)
    m.apply_translation(centre)
    return m


def _save(tmp_path, mesh, name="m.obj"):
    f = tmp_path / name
    mesh.export(f)
    return f


def _signed_volume(mesh):
    t = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6)


@pytest.mark.parametrize(
    "parts, volume, repaired",
    [
        # an inside-out box and an outward sphere, apart: both are solids (was 259 - 216 = 43)
        ((_box(6, inverted=True), _sphere(2.0, (10, 0, 0))), 216 + _sphere(2.0).volume,
         "turned 1 inside-out closed part(s) of 2 outward"),
        ((_box(12), _box(6, inverted=True)), 1728 - 216, None),  # a hollow box stays hollow
        ((_box(12), _box(6)), 1728 - 216, "face inward"),  # an outward inner box becomes the cavity
        ((_box(12, inverted=True), _box(6)), 1728 - 216, "inside-out"),  # an inverted hollow box
        ((_box(12), _box(8), _box(4)), 1728 - 512 + 64, "face inward"),  # a solid in a cavity in a solid
        ((_box(6, inverted=True),), 216, "turned the inside-out mesh outward"),  # reported, not silent
    ],
)
def test_closed_parts_are_oriented_by_the_even_odd_rule(parts, volume, repaired):
    m = load_mesh(_cat(*parts))
    assert _signed_volume(m) == pytest.approx(volume, rel=1e-12)
    rep = m.metadata["mesh_repairs"]
    if repaired is None:
        assert rep == []
    else:
        assert repaired in " ".join(rep)
    assert m.is_winding_consistent


def test_mixed_winding_is_repaired_without_networkx(monkeypatch):
    """Every second face reversed: ``trimesh.repair.fix_winding`` needed networkx (not installed:
    ModuleNotFoundError); the winding is now made consistent by a union-find over the edges."""
    monkeypatch.setitem(sys.modules, "networkx", None)  # any import of it fails
    s = trimesh.creation.icosphere(3, radius=6.0)
    f = np.asarray(s.faces).copy()
    f[::2] = f[::2, ::-1]
    m = load_mesh(trimesh.Trimesh(np.asarray(s.vertices), f, process=False))
    assert _signed_volume(m) == pytest.approx(s.volume, rel=1e-12)
    np.testing.assert_array_equal(np.asarray(m.faces), np.asarray(s.faces))
    assert len(m.metadata["mesh_repairs"]) == 1 and "640 of 1280 faces" in m.metadata["mesh_repairs"][0]


def test_an_oriented_mesh_is_left_as_it_is():
    s = trimesh.creation.icosphere(2, radius=3.0)
    m = load_mesh(s)
    np.testing.assert_array_equal(np.asarray(m.faces), np.asarray(s.faces))
    assert m.metadata["mesh_repairs"] == []


def test_crossing_parts_and_self_intersections_are_refused(tmp_path, capsys):
    # two overlapping cubes (the volume was 1024 for a union of 768)
    ovl = _save(tmp_path, _cat(_box(8), _box(8, centre=(4, 0, 0))), "ovl.obj")
    with pytest.raises(ValueError, match="self-intersecting"):
        load_mesh(ovl)
    assert cli_main(["pack", "mesh", str(ovl), "--radius", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "self-intersecting" in err
    # one part: an icosphere whose top vertex is pushed through the bottom
    s = trimesh.creation.icosphere(2, radius=5.0)
    v = np.asarray(s.vertices).copy()
    v[np.argmax(v[:, 2])] *= -1.5
    through = _save(tmp_path, trimesh.Trimesh(v, np.asarray(s.faces), process=False), "through.obj")
    with pytest.raises(ValueError, match="self-intersecting"):
        packing.MeshContainer(through)
    # a dent that does not reach the other side is a valid mesh
    v = np.asarray(s.vertices).copy()
    v[np.argmax(v[:, 2])] *= -0.5
    packing.MeshContainer(_save(tmp_path, trimesh.Trimesh(v, np.asarray(s.faces), process=False), "dent.obj"))


def test_a_flat_closed_part_is_refused():
    # a tetrahedron flattened into a plane: closed and manifold, but it encloses no volume
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, 0]])
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    with pytest.raises(ValueError, match="encloses no volume"):
        load_mesh(trimesh.Trimesh(v, f, process=False))


def test_packing_an_inside_out_part_fills_both_parts(tmp_path, capsys):
    """An inside-out box plus an outward sphere: only the sphere got balls, container_volume was
    the signed sum (8^3 - sphere) and the volume fraction above 1, with exit 0."""
    sphere = _sphere(3.0, (12, 0, 0))
    f = _save(tmp_path, _cat(_box(8, inverted=True), sphere), "two_inv.obj")
    st = tmp_path / "s.json"
    out = tmp_path / "b.xyzr"
    assert cli_main(["pack", "mesh", str(f), "--rmin", "1", "--rmax", "3", "--stats", str(st), "--output",
                     str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "note:" in err and "inside-out" in err
    s = json.loads(st.read_text())
    assert s["container_volume"] == pytest.approx(512 + sphere.volume, rel=1e-8)  # OBJ digits
    assert 0.3 < s["volume_fraction"] < 1
    assert len(s["mesh_repairs"]) == 1
    c = np.loadtxt(out, ndmin=2)[:, :3]
    assert (c[:, 0] < 4).any() and (c[:, 0] > 9).any()  # balls in the box and in the sphere


def test_volume_fraction_above_one_raises():
    box = packing.Box(10.0, 10.0, 10.0)
    box.volume = 100.0  # a broken container volume must not pass silently
    with pytest.raises(RuntimeError, match="volume fraction .* > 1"):
        packing.pack(box, radius=4.0)
