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
