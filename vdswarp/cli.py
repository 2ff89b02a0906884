"""The ``vdswarp`` command line: ``vdswarp SUBCOMMAND ...``.

Each subcommand lives in its own module ``vdswarp._cmd_<name>`` exposing ``add_parser(subparsers)``
(which registers the subparser and sets ``func``). Errors the user can fix exit with status 2 and
one line ``vdswarp: error: ...``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__

#: subcommands in the order ``--help`` lists them
SUBCOMMANDS = ("voronoi", "pack", "run")


class UserError(Exception):
    """An error caused by the user's input; printed as one line, exit status 2."""


class _OneLineParser(argparse.ArgumentParser):
    """Argument errors in one line, ``vdswarp pack: error: ...`` (exit 2), as the other errors;
    subcommand parsers are of this class too."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _OneLineParser(
        prog="vdswarp",
        description="Voronoi diagram of balls, sphere packing and granular simulation on NVIDIA Warp.",
    )
    p.add_argument("--version", action="version", version=f"vdswarp {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        try:
            mod = importlib.import_module(f"vdswarp._cmd_{name}")
        except ModuleNotFoundError as e:
            if e.name != f"vdswarp._cmd_{name}":
                raise
            continue
        mod.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from .io import BallFileError

    try:
        rc = args.func(args)
    except (UserError, BallFileError, FileNotFoundError, IsADirectoryError, PermissionError) as e:
        print(f"vdswarp: error: {e}", file=sys.stderr)
        return 2
    except ValueError as e:  # validation errors raised at the public API boundary
        print(f"vdswarp: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM while a scene runs (exit_code 143)
        print(f"vdswarp: {'terminated' if hasattr(e, 'exit_code') else 'interrupted'}", file=sys.stderr)
        return int(getattr(e, "exit_code", 130))
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
