import subprocess
import sys

import numpy as np

from vdswarp.cli import main


def test_voronoi_summary_and_vertices_file(tmp_path, capsys, shared):
    out = tmp_path / "v.txt"
    nb = tmp_path / "n.txt"
    npz = tmp_path / "d.npz"
    rc = main(["voronoi", str(shared / "data/balls/voropp_pack_six_cube_poly.xyzr"),
               "--vertices", str(out), "--neighbors", str(nb), "--output", str(npz)])
    assert rc == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("balls 159, vertices ") and line.endswith(" s")
    rows = np.loadtxt(out)
    q = rows[:, :4].astype(int)
    assert (np.diff(q, axis=1) > 0).all()  # ascending indices
    keys = [tuple(x) for x in rows[:, [0, 1, 2, 3, 7]]]
    assert keys == sorted(keys)  # sorted by quadruple, then R
    z = np.load(npz)
    assert z["vertex_balls"].shape == (len(rows), 4)
    pairs = np.loadtxt(nb, dtype=int)
    assert (pairs[:, 0] < pairs[:, 1]).all()


def test_voronoi_bad_file_one_line_error(tmp_path, capsys):
    p = tmp_path / "bad.xyzr"
    p.write_text("0 0 0 1\n0 0 1\n")
    rc = main(["voronoi", str(p)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and f"{p}:2:" in err[0]


def test_voronoi_output_not_written_on_error(tmp_path):
    out = tmp_path / "v.txt"
    p = tmp_path / "bad.xyzr"
    p.write_text("0 0 0 -1\n")
    assert main(["voronoi", str(p), "--vertices", str(out)]) == 2
    assert not out.exists()


def test_console_script_help():
    for args in (["--help"], ["voronoi", "--help"]):
        r = subprocess.run([sys.executable, "-m", "vdswarp.cli", *args], capture_output=True, text=True)
        assert r.returncode == 0 and "usage:" in r.stdout


def test_random_balls_command(capsys):
    assert main(["voronoi", "--random", "200", "--seed", "3"]) == 0
    assert capsys.readouterr().out.startswith("balls 200,")


def test_threads_option(capsys):
    assert main(["voronoi", "--random", "300", "--threads", "2"]) == 0
    two = capsys.readouterr().out.split(",")[:4]
    assert main(["voronoi", "--random", "300", "--threads", "1"]) == 0
    assert capsys.readouterr().out.split(",")[:4] == two
    assert main(["voronoi", "--random", "300", "--threads", "0"]) == 2
    assert "--threads must be >= 1" in capsys.readouterr().err


def test_outputs_checked_before_any_is_written(tmp_path, capsys):
    # a missing folder is an error (never created), and a bad later output leaves no earlier one
    v = tmp_path / "v.txt"
    rc = main(["voronoi", "--random", "30", "--vertices", str(tmp_path / "nodir" / "v.txt")])
    assert rc == 2 and "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "nodir").exists()
    (tmp_path / "adir.npz").mkdir()
    rc = main(["voronoi", "--random", "30", "--vertices", str(v), "--output", str(tmp_path / "adir.npz")])
    assert rc == 2 and "is a directory" in capsys.readouterr().err
    assert not v.exists()


def test_output_files_follow_the_umask(tmp_path):
    import os

    old = os.umask(0o022)
    try:
        v = tmp_path / "v.txt"
        assert main(["voronoi", "--random", "20", "--vertices", str(v), "--quiet"]) == 0
    finally:
        os.umask(old)
    assert (v.stat().st_mode & 0o777) == 0o644


def test_vertices_file_keeps_full_precision_at_tiny_scale(tmp_path):
    from vdswarp import voronoi
    from vdswarp.io import write_balls

    rng = np.random.default_rng(2)
    c, r = rng.uniform(0, 6e-9, (30, 3)), rng.uniform(0.5e-9, 1.5e-9, 30)
    write_balls(tmp_path / "b.xyzr", c, r)
    assert main(["voronoi", str(tmp_path / "b.xyzr"), "--vertices", str(tmp_path / "v.txt"), "--quiet"]) == 0
    rows = np.loadtxt(tmp_path / "v.txt").reshape(-1, 8)
    d = voronoi.build(c, r)
    np.testing.assert_allclose(rows[:, 4:7], d.vertex_centers, rtol=1e-15, atol=0)
    np.testing.assert_allclose(rows[:, 7], d.vertex_radii, rtol=1e-15, atol=0)


def test_build_reports_progress_per_round():
    from vdswarp import voronoi
    from vdswarp._cmd_voronoi import random_balls

    lines = []
    d = voronoi.build(*random_balls(3000, seed=1), progress=lines.append)
    assert len(lines) == d.stats["rounds"] and "vertices/s" in lines[-1] and "ETA" in lines[-1]


def test_voronoi_usd_has_the_balls_and_the_edge_curves(tmp_path, capsys, shared):
    from pxr import Usd, UsdGeom

    from vdswarp import voronoi
    from vdswarp.io import read_balls

    src = shared / "data/balls/voropp_pack_six_cube_poly.xyzr"
    out = tmp_path / "d.usda"
    assert main(["voronoi", str(src), "--usd", str(out), "--edge-radius", "0.5", "--quiet"]) == 0
    c, r = read_balls(src)
    _, counts, pts = voronoi.build(c, r).edge_curves(max_radius=0.5)
    st = Usd.Stage.Open(str(out))
    balls = UsdGeom.Points(st.GetPrimAtPath("/World/balls"))
    np.testing.assert_allclose(np.array(balls.GetPointsAttr().Get(0)), c, atol=1e-5)
    bc = UsdGeom.BasisCurves(st.GetPrimAtPath("/World/edges"))
    assert list(bc.GetCurveVertexCountsAttr().Get(0)) == list(counts) and len(counts) > 100
    np.testing.assert_allclose(np.array(bc.GetPointsAttr().Get(0)), pts, atol=1e-5)
    # bad values: one-line errors, nothing written
    for extra in (["--usd", str(tmp_path / "x.obj")], ["--usd", str(tmp_path / "y.usd"), "--edge-radius", "0"]):
        assert main(["voronoi", str(src), *extra]) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "x.obj").exists() and not (tmp_path / "y.usd").exists()


# -- outputs: links, FIFOs, devices, folder paths, empty paths, the input ---------------------------

BALLS5 = "0 0 0 1\n3 0 0 1\n0 3 0 1\n0 0 3 1\n2 2 2 1\n"


def test_outputs_that_are_a_link_a_fifo_and_a_device_stay_what_they_are(tmp_path):
    import os
    import stat
    import threading

    b = tmp_path / "b.xyzr"
    b.write_text(BALLS5)
    nul, fifo, link, target = tmp_path / "nul", tmp_path / "fifo", tmp_path / "link", tmp_path / "t.npz"
    try:
        os.mknod(nul, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    except (PermissionError, OSError):
        nul.symlink_to(os.devnull)  # not root: a link to the null device (kept, the device written)
    os.mkfifo(fifo)
    target.write_text("old")
    link.symlink_to(target.name)
    got = []
    reader = threading.Thread(target=lambda: got.append(open(fifo).read()), daemon=True)
    reader.start()
    rc = main(["voronoi", str(b), "--vertices", str(nul), "--neighbors", str(fifo), "--output", str(link),
               "--quiet"])
    reader.join(30)
    assert rc == 0
    assert stat.S_ISCHR(os.stat(nul).st_mode) and stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert link.is_symlink() and os.readlink(link) == target.name
    assert np.load(target)["vertex_balls"].shape == (3, 4)
    assert got[0].splitlines()[:2] == ["0 1", "0 2"] and len(got[0].splitlines()) == 10


def test_vertices_to_a_descriptor_path_follow_what_was_printed(tmp_path):
    # `vdswarp voronoi b --vertices /dev/stdout > out.txt`, with a link of our own to the descriptor
    import os
    import subprocess
    import sys

    if not os.path.isdir("/proc/self/fd"):
        import pytest

        pytest.skip("no /proc/self/fd")
    b = tmp_path / "b.xyzr"
    b.write_text(BALLS5)
    so = tmp_path / "so"
    so.symlink_to("/proc/self/fd/1")
    with open(tmp_path / "out.txt", "w") as out:
        r = subprocess.run([sys.executable, "-m", "vdswarp.cli", "voronoi", str(b), "--vertices", str(so),
                            "--neighbors", str(so)], stdout=out, stderr=subprocess.PIPE, text=True)
    assert r.returncode == 0, r.stderr
    lines = (tmp_path / "out.txt").read_text().splitlines()
    assert len(lines) == 3 + 10 + 1 and lines[0].startswith("0 1 2 4 ") and lines[3] == "0 1"
    assert lines[-1].startswith("balls 5, vertices 3")


def test_folder_path_and_empty_paths_are_errors(tmp_path, capsys):
    b = tmp_path / "b.xyzr"
    b.write_text(BALLS5)
    for flag in ("--vertices", "--neighbors", "--output", "--usd"):
        for value, needle in ((str(tmp_path / "newdir") + "/", "is a folder path, expected a file"),
                              ("", "empty path")):
            assert main(["voronoi", str(b), flag, value]) == 2, (flag, value)
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and flag in err[0] and needle in err[0]
    assert main(["voronoi", ""]) == 2
    assert "BALLS: empty path" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.xyzr"]


def test_an_output_is_never_the_input(tmp_path, capsys, monkeypatch):
    import os

    monkeypatch.chdir(tmp_path)
    b = tmp_path / "in.xyzr"
    b.write_text(BALLS5)
    (tmp_path / "sym.txt").symlink_to(b)
    os.link(b, tmp_path / "hard.txt")
    v = tmp_path / "v.txt"
    for flag in ("--vertices", "--neighbors", "--output"):
        for out in ("in.xyzr", "./in.xyzr", str(b), "sym.txt", "hard.txt"):
            other = "--vertices" if flag != "--vertices" else "--neighbors"
            assert main(["voronoi", "in.xyzr", other, str(v), flag, out]) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and "is the input BALLS in.xyzr" in err[0] and flag in err[0]
    assert b.read_text() == BALLS5 and not v.exists()


def test_run_shared_output_checks(tmp_path, capsys, monkeypatch):
    # run's outputs: "" is not the default name (NAME.usd here), and a folder path is not a file
    monkeypatch.chdir(tmp_path)
    for argv in (["plane", "--output", ""], ["plane", "--output", f"{tmp_path}/x.usd/"],
                 ["plane", "--output", f"{tmp_path}/x.usd", "--preview", ""]):
        assert main(["run", *argv, "--num-frames", "1"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and ("empty path" in err[0] or "is a folder path" in err[0])
    assert list(tmp_path.iterdir()) == []


def test_two_outputs_may_not_be_one_file_but_may_share_a_device(tmp_path, capsys):
    import os
    import stat

    b = tmp_path / "b.xyzr"
    b.write_text(BALLS5)
    v = tmp_path / "v.txt"
    (tmp_path / "lv.txt").symlink_to(v.name)
    for other in (f"{tmp_path}/./v.txt", str(tmp_path / "lv.txt")):
        assert main(["voronoi", str(b), "--vertices", str(v), "--neighbors", other]) == 2
        assert "name the same file" in capsys.readouterr().err
    assert not v.exists()
    nul = tmp_path / "nul"
    try:
        os.mknod(nul, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    except (PermissionError, OSError):
        nul.symlink_to(os.devnull)
    assert main(["voronoi", str(b), "--vertices", str(nul), "--neighbors", str(nul), "--quiet"]) == 0


def test_build_of_an_empty_list_is_zero_balls():
    from vdswarp import voronoi

    d = voronoi.build([], [])
    assert d.num_balls == 0 and len(d.vertex_radii) == 0
