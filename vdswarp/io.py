"""Reading and writing ball sets (XYZR text, ``.npz``) and atomic file output.

XYZR text format (the thesis's): one ball per line, ``x y z r`` separated by whitespace; ``#``
starts a comment (whole line or trailing); blank lines are ignored. Indices of balls are the
0-based order of the data lines.
"""

from __future__ import annotations

import contextlib
import math
import os
import secrets
from pathlib import Path

import numpy as np

__all__ = ["BallFileError", "read_balls", "write_balls", "atomic_write", "atomic_path"]


class BallFileError(ValueError):
    """A ball file is malformed; the message names the file, the line and the bad value."""


def _check_values(path, lineno, values, raw):
    x, y, z, r = values
    for name, v in zip(("x", "y", "z", "r"), values):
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
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            parts = text.split()
            if len(parts) != 4:
                raise BallFileError(
                    f"{path}:{lineno}: expected 4 columns 'x y z r', found {len(parts)}: {text!r}"
                )
            vals = []
            for name, tok in zip("xyzr", parts):
                try:
                    vals.append(float(tok))
                except ValueError:
                    raise BallFileError(f"{path}:{lineno}: {name} = {tok!r} is not a number") from None
            _check_values(path, lineno, vals, dict(zip("xyzr", parts)))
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


def validate_balls(centers, radii, *, source: str = "input") -> tuple[np.ndarray, np.ndarray]:
    """Check shapes and values of a ball set; return float64 contiguous copies.

    Raises:
        BallFileError: naming the first bad ball (0-based index) and value.
    """
    c = np.asarray(centers, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64)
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
    """An output path cannot be written: its folder is missing or it names a folder."""


def check_output_path(path: str | os.PathLike, what: str = "output") -> Path:
    """``path`` as a Path if a file can be written there (its folder exists, it is not a folder);
    else :class:`OutputPathError` naming it. Call it for every output before long work starts."""
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{what} {path}: is a directory")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputPathError(f"{what} {path}: the directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise OutputPathError(f"{what} {path}: the directory {parent} is not writable")
    return path


def _file_mode() -> int:
    """Mode of a new file under this process's umask (mkstemp itself creates files 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    On any exception the temporary file is removed and ``path`` is left untouched. The folder of
    ``path`` must exist (:class:`OutputPathError` otherwise: nothing is created); the file gets
    the mode of a new file under the umask.
    """
    path = check_output_path(path)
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
