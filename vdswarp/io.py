"""Reading and writing ball sets (XYZR text, ``.npz``) and atomic file output.

XYZR text format (the thesis's): UTF-8 text (a leading byte-order mark is skipped), one ball per
line, ``x y z r`` separated by ASCII spaces or tabs; ``#`` starts a comment (whole line or
trailing); blank lines are ignored. Numbers are ASCII decimal or scientific notation (``-1.5``,
``.5``, ``2e-3``); ``nan`` and ``inf`` are read only to be rejected as not finite. Indices of balls
are the 0-based order of the data lines.

Outputs: :func:`atomic_path` and :func:`atomic_write` write a regular file atomically (a temporary
file beside it, renamed into place). A symbolic link is kept and its target written atomically.
A FIFO, a character device (``/dev/null``, a terminal) and the ``/dev/stdout``-like paths of an
open descriptor (``/dev/fd/N``, ``/proc/self/fd/N``) are written straight through, not atomically;
any other kind of file (a socket, a block device) is refused.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import secrets
import shutil
import stat
import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = [
    "BallFileError",
    "OutputPathError",
    "read_balls",
    "write_balls",
    "validate_balls",
    "atomic_write",
    "atomic_path",
    "check_output_path",
    "check_not_input",
    "resolve_output",
]

#: a number of an XYZR file: ASCII decimal or scientific notation, or nan / inf (rejected later
#: as not finite, with their own message); Python's float() alone also takes "1_000", non-ASCII
#: digits and surrounding Unicode spaces
_NUMBER = re.compile(r"[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|nan|inf|infinity)",
                     re.IGNORECASE | re.ASCII)


class BallFileError(ValueError):
    """A ball file is malformed; the message names the file, the line and the bad value."""


def _check_values(path, lineno, values, raw):
    x, y, z, r = values
    for name, v in zip(("x", "y", "z", "r"), values, strict=True):
        if not math.isfinite(v):
            raise BallFileError(f"{path}:{lineno}: {name} = {raw[name]!r} is not finite")
    if r < 0.0:
        raise BallFileError(f"{path}:{lineno}: negative radius r = {raw['r']!r}")


def read_xyzr(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read an XYZR text file.

    Returns:
        (centers, radii): float64 arrays of shape (n, 3) and (n,).

    Raises:
        BallFileError: naming file, line and value for a malformed line, a wrong column count,
            a non-finite number or a negative radius.
    """
    path = Path(path)
    rows = []
    with open(path, encoding="utf-8-sig", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            text = line.split("#", 1)[0].strip(" \t\r\n")
            if not text:
                continue
            odd = next((ch for ch in text if ch.isspace() and ch not in " \t"), None)
            if odd is not None:
                raise BallFileError(
                    f"{path}:{lineno}: separator {odd!r} (U+{ord(odd):04X}) in {text!r}: "
                    "separate the columns by spaces or tabs"
                )
            parts = text.split()
            if len(parts) != 4:
                raise BallFileError(
                    f"{path}:{lineno}: expected 4 columns 'x y z r', found {len(parts)}: {text!r}"
                )
            vals = []
            for name, tok in zip("xyzr", parts, strict=True):
                if not _NUMBER.fullmatch(tok):
                    raise BallFileError(
                        f"{path}:{lineno}: {name} = {tok!r} is not a number (ASCII decimal or "
                        "scientific notation expected)"
                    )
                vals.append(float(tok))
            _check_values(path, lineno, vals, dict(zip("xyzr", parts, strict=True)))
            rows.append(vals)
    a = np.asarray(rows, dtype=np.float64).reshape(-1, 4)
    return np.ascontiguousarray(a[:, :3]), np.ascontiguousarray(a[:, 3])


def read_npz(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a ``.npz`` with arrays ``centers`` (n, 3) and ``radii`` (n,)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            if "centers" not in z or "radii" not in z:
                raise BallFileError(f"{path}: .npz must hold arrays 'centers' and 'radii' (has {list(z)})")
            c = np.asarray(z["centers"], dtype=np.float64)
            r = np.asarray(z["radii"], dtype=np.float64)
    except (OSError, ValueError) as e:
        if isinstance(e, BallFileError):
            raise
        raise BallFileError(f"{path}: not a readable .npz file ({e})") from None
    validate_balls(c, r, source=str(path))
    return np.ascontiguousarray(c), np.ascontiguousarray(r)


def _real_array(a, name: str, source: str) -> np.ndarray:
    """``a`` as float64; complex, boolean, string and other non-numeric values are errors (numpy
    would drop imaginary parts with only a warning, and parse strings)."""
    try:
        raw = np.asarray(a)
    except (TypeError, ValueError) as e:  # ragged nesting
        raise BallFileError(f"{source}: {name} is not a numeric array ({e})") from None
    if raw.dtype.kind not in "iufO":
        names = {"c": "complex", "b": "boolean", "U": "string", "S": "bytes"}
        what = names.get(raw.dtype.kind, str(raw.dtype))
        raise BallFileError(f"{source}: {name} must be real numbers, got {what} values (dtype {raw.dtype})")
    if raw.dtype.kind == "O" and any(isinstance(v, (complex, np.complexfloating, str, bytes, bool, np.bool_))
                                     for v in raw.ravel()):
        raise BallFileError(f"{source}: {name} must be real numbers")
    try:
        return np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise BallFileError(f"{source}: {name} is not a numeric array ({e})") from None


def validate_balls(centers, radii, *, source: str = "input") -> tuple[np.ndarray, np.ndarray]:
    """Check shapes and values of a ball set; return float64 contiguous copies.

    Args:
        centers: ball centres, shape (n, 3), real numbers; an empty sequence is 0 balls.
        radii: ball radii, shape (n,), finite and >= 0.

    Raises:
        BallFileError: naming the first bad ball (0-based index) and value, a wrong shape or a
            non-real dtype (complex, boolean, strings).
    """
    c = _real_array(centers, "centers", source)
    r = _real_array(radii, "radii", source)
    if c.shape == (0,):  # [] or np.array([]): 0 balls
        c = c.reshape(0, 3)
    if c.ndim != 2 or c.shape[1] != 3:
        raise BallFileError(f"{source}: centers must have shape (n, 3), got {c.shape}")
    if r.shape != (c.shape[0],):
        raise BallFileError(f"{source}: radii must have shape ({c.shape[0]},), got {r.shape}")
    bad = ~np.isfinite(c).all(axis=1) | ~np.isfinite(r)
    if bad.any():
        i = int(np.argmax(bad))
        raise BallFileError(f"{source}: ball {i} has a non-finite value: center {c[i]}, radius {r[i]}")
    if (r < 0).any():
        i = int(np.argmax(r < 0))
        raise BallFileError(f"{source}: ball {i} has a negative radius r = {float(r[i])!r}")
    return np.ascontiguousarray(c), np.ascontiguousarray(r)


def read_balls(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a ball set from ``.xyzr``/``.txt`` (text) or ``.npz``; see module docstring."""
    path = Path(path)
    if not path.exists():
        raise BallFileError(f"{path}: no such file")
    if path.suffix.lower() == ".npz":
        return read_npz(path)
    return read_xyzr(path)


class OutputPathError(ValueError):
    """An output path cannot be written: it is empty, names a folder, its folder is missing, it
    is the input, or it is a kind of file that is not written (a socket, a block device)."""


#: paths of an open file descriptor (the target of /dev/stdout, /dev/fd/N): written through
_FD_PATH = re.compile(r"/(?:dev/fd/(\d+)|proc/(self|thread-self|\d+)(?:/task/\d+)?/fd/(\d+))")


def _own_fd(path) -> int | None:
    """The descriptor number if ``path`` is one of this process's open descriptors."""
    m = _FD_PATH.fullmatch(str(path))
    if m is None:
        return None
    if m.group(1) is not None:
        return int(m.group(1))
    if m.group(2) in ("self", "thread-self") or int(m.group(2)) == os.getpid():
        return int(m.group(3))
    return None


def _path_text(path, what: str) -> str:
    """The text of an output path; an empty one or one ending in a separator (or ``.``/``..``)
    is an error: ``Path`` would drop the trailing slash and write a file of the folder's name."""
    s = os.fsdecode(os.fspath(path))
    if s == "":
        raise OutputPathError(f"{what}: empty path, expected a file")
    seps = os.sep + (os.altsep or "")
    if s[-1] in seps or os.path.basename(s) in (".", ".."):
        raise OutputPathError(f"{what} {s}: is a folder path, expected a file")
    return s


def resolve_output(path: str | os.PathLike, what: str = "output") -> tuple[Path, bool]:
    """Where an output goes and how it is written.

    Returns:
        (target, stream): ``target`` is ``path`` with every symbolic link followed to its final
        target (which may not exist yet); ``stream`` is True for what is written straight through
        (a FIFO, a character device, an open descriptor's path such as ``/dev/stdout``), False for a
        regular file written atomically.

    Raises:
        OutputPathError: an empty or folder path, a folder, a link loop, a socket, a block device.
    """
    s = _path_text(path, what)
    p = os.path.abspath(s)
    fd = False
    for _ in range(64):
        p = os.path.join(os.path.realpath(os.path.dirname(p)), os.path.basename(p))
        if _FD_PATH.fullmatch(p):  # a "magic" link of /proc: what it names is written through
            fd = True
            break
        if not os.path.islink(p):
            break
        p = os.path.join(os.path.dirname(p), os.readlink(p))
    else:
        raise OutputPathError(f"{what} {s}: too many levels of symbolic links")
    try:
        st = os.stat(p)
    except FileNotFoundError:
        if fd:
            raise OutputPathError(f"{what} {s}: is not an open file descriptor") from None
        return Path(p), False
    except OSError as e:
        raise OutputPathError(f"{what} {s}: cannot be written ({e.strerror})") from None
    if stat.S_ISREG(st.st_mode):
        return Path(p), fd
    if stat.S_ISDIR(st.st_mode):
        raise OutputPathError(f"{what} {s}: is a directory")
    if stat.S_ISCHR(st.st_mode) or stat.S_ISFIFO(st.st_mode):
        return Path(p), True
    if stat.S_ISSOCK(st.st_mode):
        kind = "socket"
    else:
        kind = "block device" if stat.S_ISBLK(st.st_mode) else "special file"
    raise OutputPathError(f"{what} {s}: is a {kind}, not a regular file: give a file path")


def check_output_path(path: str | os.PathLike, what: str = "output") -> Path:
    """``path`` as a Path if a file can be written there; else :class:`OutputPathError` naming
    it. Call it for every output before long work starts.

    Errors: an empty path, a path ending in a separator, a folder, a missing or unwritable folder
    (of a symbolic link's target), a socket or block device. A symbolic link is fine (its target
    is written), so are a FIFO and a character device (written through, not atomically).
    """
    return _checked_output(path, what)[0]


def _checked_output(path, what: str) -> tuple[Path, Path, bool]:
    """:func:`check_output_path`'s checks; returns (the path as given, its resolved target,
    stream) so that a writer resolves the path once."""
    target, stream = resolve_output(path, what)
    s = os.fsdecode(os.fspath(path))  # (checked by resolve_output)
    if stream:
        if not os.access(target, os.W_OK):
            raise OutputPathError(f"{what} {s}: is not writable")
        return Path(s), target, True
    parent = target.parent
    if not parent.is_dir():
        if os.path.abspath(s) == str(target):
            raise OutputPathError(f"{what} {s}: the directory {os.path.dirname(s) or '.'} does not exist")
        raise OutputPathError(f"{what} {s}: the directory {parent} of the link's target does not exist")
    if not os.access(parent, os.W_OK):
        raise OutputPathError(f"{what} {s}: the directory {parent} is not writable")
    return Path(s), target, False


def _same_file(a, b) -> bool:
    """Whether two paths name one file: the same resolved path or the same inode (a hard link)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (or cannot be looked at)
        return False


def check_not_input(outputs, inputs) -> None:
    """Raise :class:`OutputPathError` if an output names an input file (after symbolic links,
    or as a hard link of it): writing it would destroy the input.

    Args:
        outputs: ``(flag, path)`` pairs; None or "" paths are skipped (the caller checks those).
        inputs: ``(label, path)`` pairs, e.g. ``("BALLS", "in.xyzr")``.

    Outputs that are written through (a FIFO, a character device such as a terminal that is also
    the input ``/dev/stdin``) are no files to overwrite and are not compared.
    """
    ins = [(label, p) for label, p in inputs if p]
    for flag, out in outputs:
        if not out:
            continue
        try:
            target, stream = resolve_output(out, flag)
        except OutputPathError:
            continue  # check_output_path reports it
        if stream and not (os.path.exists(target) and stat.S_ISREG(os.stat(target).st_mode)):
            continue
        for label, inp in ins:
            if _same_file(target, inp):
                shown, given = os.fsdecode(os.fspath(out)), os.fsdecode(os.fspath(inp))
                raise OutputPathError(
                    f"{flag} {shown}: is the input {label} {given}: give the output another name"
                )


def _file_mode() -> int:
    """Mode of a new file under this process's umask (mkstemp itself creates files 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a path to write ``path``'s contents to.

    A regular file (or a new one): a temporary file beside it (beside a symbolic link's target:
    the link is kept), renamed onto it on success; on any exception the temporary file is removed
    and ``path`` is left untouched. The folder must exist (:class:`OutputPathError` otherwise:
    nothing is created); a new file gets the mode of a new file under the umask.

    A FIFO, a character device or an open descriptor's path (``/dev/stdout``): ``path`` itself, to
    write straight through (not atomic: a failure leaves what was written). Other non-regular
    files are refused (see :func:`check_output_path`).
    """
    _, path, stream = _checked_output(path, "output")
    fd = _own_fd(path) if stream else None
    if fd is not None:
        # /dev/stdout and the like: written through this process's descriptor after the body, so
        # the bytes go where the descriptor is (a file that the shell opened with > or >> too:
        # reopening it by name would start at its beginning) and in order with what was printed
        with tempfile.TemporaryDirectory(prefix="vdswarp-") as d:
            tmp = Path(d) / path.name
            tmp.touch()
            yield tmp
            for f in (sys.stdout, sys.stderr):
                with contextlib.suppress(Exception):
                    f.flush()
            with open(tmp, "rb") as src, os.fdopen(os.dup(fd), "wb") as dst:
                shutil.copyfileobj(src, dst)
        return
    if stream:
        yield path
        return
    tmp = None
    try:
        # the name is known before the file exists, so an interrupt (Ctrl-C, SIGTERM raised as an
        # exception) at any point after it is made still removes it
        for _ in range(100):
            tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp{path.suffix}"
            try:
                os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
                break
            except FileExistsError:
                tmp = None
        else:
            raise FileExistsError(f"no free temporary name beside {path}")
        yield tmp
        os.chmod(tmp, _file_mode())
        os.replace(tmp, path)
    except BaseException:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        raise


def atomic_write(path: str | os.PathLike, data: str | bytes) -> None:
    """Write text or bytes to ``path`` atomically (temp file + rename)."""
    with atomic_path(path) as tmp:
        mode = "wb" if isinstance(data, bytes) else "w"
        with open(tmp, mode) as f:
            f.write(data)


def write_balls(path: str | os.PathLike, centers, radii, *, header: str | None = None) -> None:
    """Write a ball set atomically as XYZR text (any suffix but ``.npz``) or ``.npz``."""
    c, r = validate_balls(centers, radii, source=str(path))
    path = Path(path)
    if path.suffix.lower() == ".npz":
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, centers=c, radii=r)
        return
    lines = []
    if header:
        lines += [f"# {h}" for h in header.splitlines()]
    a = np.column_stack([c, r])
    lines += [f"{x:.17g} {y:.17g} {z:.17g} {w:.17g}" for x, y, z, w in a]
    atomic_write(path, "\n".join(lines) + ("\n" if lines else ""))
