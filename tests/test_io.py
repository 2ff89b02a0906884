import numpy as np
import pytest

from vdswarp.io import BallFileError, atomic_write, read_balls, write_balls


def test_xyzr_comments_blank_lines(tmp_path):
    p = tmp_path / "a.xyzr"
    p.write_text("# header\n\n1 2 3 0.5\n  4 5 6 1.5  # trailing comment\n\n")
    c, r = read_balls(p)
    np.testing.assert_array_equal(c, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(r, [0.5, 1.5])


@pytest.mark.parametrize(
    "line, needle",
    [
        ("1 2 3", "expected 4 columns"),
        ("1 2 3 4 5", "expected 4 columns"),
        ("1 2 x 4", "z = 'x' is not a number"),
        ("1 2 nan 4", "not finite"),
        ("1 inf 3 4", "not finite"),
        ("1 2 3 -0.5", "negative radius"),
    ],
)
def test_bad_lines_name_file_line_value(tmp_path, line, needle):
    p = tmp_path / "bad.xyzr"
    p.write_text(f"0 0 0 1\n# ok\n{line}\n")
    with pytest.raises(BallFileError) as e:
        read_balls(p)
    assert f"{p}:3:" in str(e.value) and needle in str(e.value)


def test_npz_roundtrip_and_text_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    c, r = rng.normal(size=(10, 3)), rng.uniform(0.1, 1, 10)
    for name in ("b.npz", "b.xyzr"):
        write_balls(tmp_path / name, c, r)
        c2, r2 = read_balls(tmp_path / name)
        np.testing.assert_array_equal(c, c2)
        np.testing.assert_array_equal(r, r2)


def test_npz_bad_contents(tmp_path):
    p = tmp_path / "x.npz"
    np.savez(p, foo=np.zeros(3))
    with pytest.raises(BallFileError, match="centers"):
        read_balls(p)
    np.savez(p, centers=np.zeros((2, 3)), radii=np.array([1.0, -1.0]))
    with pytest.raises(BallFileError, match="ball 1 has a negative radius"):
        read_balls(p)


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    p = tmp_path / "out.xyzr"
    atomic_write(p, "old\n")
    with pytest.raises(BallFileError):
        write_balls(p, np.zeros((1, 3)), np.array([np.nan]))
    assert p.read_text() == "old\n"
    assert [f.name for f in tmp_path.iterdir()] == ["out.xyzr"]
