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


# -- outputs that are links, FIFOs, devices; folder paths; the input --------------------------------

import os  # noqa: E402
import stat  # noqa: E402
import threading  # noqa: E402

from vdswarp.io import (  # noqa: E402
    OutputPathError,
    atomic_path,
    check_not_input,
    check_output_path,
    validate_balls,
)


def _reader(path, out):
    """Read a FIFO to its end in a thread (a writer's open blocks until a reader opens it)."""
    t = threading.Thread(target=lambda: out.append(open(path, "rb").read()), daemon=True)
    t.start()
    return t


def _char_device(path):
    """A null character device (1, 3) at ``path``, or skip where nodes cannot be made (not root)."""
    try:
        os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    except (PermissionError, AttributeError, OSError) as e:
        pytest.skip(f"cannot make a device node: {e}")


def test_atomic_write_keeps_a_symlink_and_replaces_its_target(tmp_path):
    (tmp_path / "real").mkdir()
    target = tmp_path / "real" / "t.txt"
    target.write_text("old\n")
    link = tmp_path / "link.txt"
    link.symlink_to(target)
    atomic_write(link, "new\n")
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_text() == "new\n"
    assert sorted(p.name for p in (tmp_path / "real").iterdir()) == ["t.txt"]  # no temporary left
    # a dangling link creates its target; a link whose target folder is missing is an error
    (tmp_path / "dangling").symlink_to(tmp_path / "real" / "new.txt")
    atomic_write(tmp_path / "dangling", "x")
    assert (tmp_path / "real" / "new.txt").read_text() == "x" and (tmp_path / "dangling").is_symlink()
    (tmp_path / "broken").symlink_to(tmp_path / "nodir" / "f.txt")
    with pytest.raises(OutputPathError, match="does not exist"):
        check_output_path(tmp_path / "broken")
    assert not (tmp_path / "nodir").exists()


def test_fifo_and_char_device_are_written_through(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    got = []
    t = _reader(fifo, got)
    atomic_write(fifo, "1 2\n")
    t.join(10)
    assert got == [b"1 2\n"] and stat.S_ISFIFO(os.lstat(fifo).st_mode)
    nul = tmp_path / "nul"
    _char_device(nul)
    atomic_write(nul, "discarded\n")
    assert stat.S_ISCHR(os.lstat(nul).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo", "nul"]


def test_open_descriptor_path_writes_at_the_descriptors_offset(tmp_path):
    # what /dev/stdout is when the shell redirects to a file: the bytes go after what the
    # descriptor already wrote (reopening the file by name would overwrite from the start)
    if not os.path.isdir("/proc/self/fd"):
        pytest.skip("no /proc/self/fd")
    f = tmp_path / "shell_out.txt"
    fd = os.open(f, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        os.write(fd, b"first\n")
        link = tmp_path / "my_stdout"
        link.symlink_to(f"/proc/self/fd/{fd}")
        atomic_write(link, "second\n")
        atomic_write(link, "third\n")
        os.write(fd, b"fourth\n")
    finally:
        os.close(fd)
    assert f.read_text() == "first\nsecond\nthird\nfourth\n" and link.is_symlink()


def test_socket_and_folder_paths_are_refused(tmp_path):
    import socket

    s = socket.socket(socket.AF_UNIX)
    try:
        s.bind(str(tmp_path / "sock"))
        with pytest.raises(OutputPathError, match="is a socket"):
            atomic_write(tmp_path / "sock", "x")
    finally:
        s.close()
    for bad in (f"{tmp_path}/newdir/", f"{tmp_path}/.", f"{tmp_path}/a/.."):
        with pytest.raises(OutputPathError, match="is a folder path, expected a file"):
            atomic_write(bad, "x")
    with pytest.raises(OutputPathError, match="empty path"):
        check_output_path("", "--vertices")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sock"]


def test_check_not_input_sees_links_and_other_spellings(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    inp = tmp_path / "in.xyzr"
    inp.write_text("0 0 0 1\n")
    (tmp_path / "sym.xyzr").symlink_to(inp)
    os.link(inp, tmp_path / "hard.xyzr")
    for out in ("in.xyzr", "./in.xyzr", str(inp), "sym.xyzr", "hard.xyzr"):
        with pytest.raises(OutputPathError, match=r"--vertices .*is the input BALLS"):
            check_not_input([("--vertices", out)], [("BALLS", "in.xyzr")])
    check_not_input([("--vertices", "other.xyzr"), ("--output", None)], [("BALLS", "in.xyzr")])


def test_utf8_bom_is_accepted(tmp_path):
    p = tmp_path / "bom.xyzr"
    p.write_bytes(b"\xef\xbb\xbf0 0 0 1\n1 2 3 0.5\n")
    c, r = read_balls(p)
    np.testing.assert_array_equal(c, [[0, 0, 0], [1, 2, 3]])
    np.testing.assert_array_equal(r, [1, 0.5])


@pytest.mark.parametrize(
    "line, needle",
    [
        ("1_000 0 0 1", "x = '1_000' is not a number"),
        ("0 \u0661 0 1", "y = '\u0661' is not a number"),  # Arabic-Indic one
        ("0 0 \uff11 1", "z = '\uff11' is not a number"),  # fullwidth one
        ("0 0 0 0x1", "r = '0x1' is not a number"),
        ("0\xa00 0 1", "separator '\\xa0' (U+00A0)"),
        ("0\x0b0 0 1", "separator '\\x0b' (U+000B)"),
        ("0\x1c0 0 1", "separator '\\x1c' (U+001C)"),
        ("0 0 0 1\u2003", "separator '\\u2003' (U+2003)"),
    ],
)
def test_numbers_are_ascii_and_separators_spaces_or_tabs(tmp_path, line, needle):
    p = tmp_path / "odd.xyzr"
    p.write_text(f"0 0 0 1\n{line}\n", encoding="utf-8")
    with pytest.raises(BallFileError) as e:
        read_balls(p)
    assert f"{p}:2:" in str(e.value) and needle in str(e.value)


def test_ascii_number_forms_and_tabs_are_read(tmp_path):
    p = tmp_path / "ok.xyzr"
    p.write_text("+1.5\t-.5  2.\t1E-3\n1e+2 0 -0 3\n")
    c, r = read_balls(p)
    np.testing.assert_array_equal(c, [[1.5, -0.5, 2.0], [100.0, 0.0, 0.0]])
    np.testing.assert_array_equal(r, [1e-3, 3.0])


def test_validate_balls_empty_and_non_real_input():
    for c, r in (([], []), (np.zeros(0), np.zeros(0)), (np.zeros((0, 3)), [])):
        c2, r2 = validate_balls(c, r)
        assert c2.shape == (0, 3) and r2.shape == (0,)
    with pytest.raises(BallFileError, match="centers must be real numbers, got complex"):
        validate_balls(np.ones((2, 3)) + 1j, [1, 1])
    with pytest.raises(BallFileError, match="radii must be real numbers, got complex"):
        validate_balls(np.ones((1, 3)), [1 + 0j])
    with pytest.raises(BallFileError, match="got string"):
        validate_balls([["1", "2", "3"]], [1])
    with pytest.raises(BallFileError, match="got boolean"):
        validate_balls([[True, False, True]], [1])
    with pytest.raises(BallFileError, match=r"shape \(n, 3\)"):
        validate_balls([[1, 2]], [1])


def test_atomic_path_stream_yields_the_device_itself(tmp_path):
    nul = tmp_path / "nul"
    _char_device(nul)
    with atomic_path(nul) as p:
        assert os.path.samefile(p, nul)
