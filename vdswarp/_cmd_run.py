"""``vdswarp run [SCENE] [scene flags]``: run a granular scene (default: the cup, the main job).

SCENE is a packaged scene name (``cup``, ``plane``, ``cube``, ``cylinder``, ``bunny``), ``dam_break``
(the SPH dam break, ``scenes/dam_break.py`` of a checkout, with its own flags), a path to a ``.py``
file, or nothing (the cup). A file is always loaded as that file: the repository's ``scenes/NAME.py``
wrappers import their packaged scene's ``main``, any other file must define ``add_arguments(parser)``
and ``build(args) -> Scene``. The scene's flags follow; ``vdswarp run SCENE --help`` lists them.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

from .cli import UserError

#: scripts of the repository's scenes/ folder that are no granular scene: they define
#: ``SCENE_KIND = "sph"`` and their own ``main(argv, *, prog=None)``
SCRIPTS = ("dam_break",)
REPO_SCENES = Path(__file__).resolve().parents[1] / "scenes"


def add_parser(sub) -> None:
    p = sub.add_parser(
        "run",
        help="run a granular scene (default: balls poured into a cup) and write USD + PNG",
        description=__doc__.split("\n\n")[0],
        add_help=False,
        prefix_chars="\0",
    )
    p.add_argument("argv", nargs="*", help="[SCENE] [scene flags]; --help for the scene's flags")
    p.set_defaults(func=_run)


def _load_file(path: Path, spec: str):
    """Execute a scene file as a module registered in ``sys.modules`` (dataclasses and
    ``from __future__ import annotations`` look their module up there); removed again on failure."""
    name = f"vdswarp_user_scene_{abs(hash(str(path.resolve())))}_{path.stem}"
    s = importlib.util.spec_from_file_location(name, path)
    if s is None or s.loader is None:
        raise UserError(f"scene file {spec!r} cannot be loaded as a Python module")
    mod = importlib.util.module_from_spec(s)
    sys.modules[name] = mod
    try:
        s.loader.exec_module(mod)
    except SyntaxError as e:
        sys.modules.pop(name, None)
        raise UserError(f"scene file {spec}: syntax error at line {e.lineno}: {e.msg}") from None
    except (Exception, SystemExit) as e:  # noqa: BLE001 (the user's module: one line, not a traceback)
        sys.modules.pop(name, None)
        raise UserError(f"scene file {spec} failed to load: {type(e).__name__}: {e}") from None
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return mod


def resolve_scene(spec: str | None):
    """The scene module for ``spec`` (None: the default cup); raises UserError if unknown."""
    from .scenes import DEFAULT, SCENES

    if spec is None:
        return importlib.import_module(f"vdswarp.scenes.{DEFAULT}")
    if spec.endswith(".py"):
        path = Path(spec)
        if not path.is_file():
            raise UserError(f"scene file {spec!r} not found (packaged scenes: {', '.join(SCENES)})")
        return _load_file(path, spec)
    if spec in SCENES:
        return importlib.import_module(f"vdswarp.scenes.{spec}")
    if spec in SCRIPTS:
        path = REPO_SCENES / f"{spec}.py"
        if not path.is_file():
            raise UserError(f"{spec} is an SPH scene of the repository, not installed with the package: "
                            f"run python scenes/{spec}.py in a vdswarp checkout")
        return _load_file(path, spec)
    names = ", ".join(SCENES + SCRIPTS)
    raise UserError(f"unknown scene {spec!r} (packaged scenes: {names}, or a path to NAME.py)")


def _scene_entry(mod, spec: str | None):
    """(main, build) of a granular scene module, or (main, None) of a script with its own main."""
    from .scenes._common import scene_main

    main = getattr(mod, "main", None)
    if getattr(mod, "SCENE_KIND", "granular") != "granular":
        if not callable(main):
            raise UserError(f"{spec}: a {mod.SCENE_KIND} scene script must define main(argv)")
        return main, None
    add, build = getattr(mod, "add_arguments", None), getattr(mod, "build", None)
    if callable(add) and callable(build):
        if hasattr(main, "make_parser") and getattr(main, "build", None) is build:
            return main, build  # a packaged scene module
        name = Path(spec).stem if spec else "scene"
        return scene_main(name, getattr(mod, "DESCRIPTION", name), add, build), build
    if hasattr(main, "make_parser") and callable(getattr(main, "build", None)):
        return main, main.build  # a wrapper importing a packaged scene's main (scenes/NAME.py)
    raise UserError(f"{spec}: a scene file must define add_arguments(parser) and build(args)")


#: (argparse dest, flag) of the scenes' output files and input files (of any scene that has them)
OUTPUT_FLAGS = (("output", "--output"), ("preview", "--preview"), ("front_csv", "--front-csv"))
INPUT_FLAGS = (("mesh", "--mesh"),)


def check_scene_paths(sargs) -> None:
    """The shared output checks on a scene's parsed flags, before the scene runs: an output given
    as "" or as a folder path (``out.usd/``) is an error, not the default (a scene's own checks
    test ``if args.output``, and ``Path`` drops a trailing slash), and no output may be an input
    (``--mesh``). Raises :class:`vdswarp.io.OutputPathError` (one line)."""
    from .io import check_not_input, check_output_path

    outs = []
    for dest, flag in OUTPUT_FLAGS:
        value = getattr(sargs, dest, None)
        if value is None or (dest == "preview" and getattr(sargs, "no_preview", False)):
            continue
        check_output_path(value, flag)
        outs.append((flag, value))
    ins = []
    for dest, flag in INPUT_FLAGS:
        value = getattr(sargs, dest, None)
        if value == "":
            raise UserError(f"{flag}: empty path, expected a file")
        ins.append((flag, value))
    check_not_input(outs, ins)


def _run(args) -> int:
    from .scenes._common import run_scene, terminate_as_interrupt

    argv = list(args.argv)
    spec = None
    if argv and not argv[0].startswith("-"):
        spec = argv.pop(0)
    prog = f"vdswarp run {spec or ''}".strip()
    with terminate_as_interrupt():
        mod = resolve_scene(spec)
        main, build = _scene_entry(mod, spec)
        if build is None:  # a script with its own flags and outputs (the SPH dam break)
            make = getattr(mod, "build_parser", None)
            if callable(make):  # its flags parsed twice: once here for the shared checks
                check_scene_paths(make(prog).parse_args(argv))
            return int(main(argv, prog=prog) or 0)
        sargs = main.make_parser(prog=prog).parse_args(argv)
        check_scene_paths(sargs)
        run_scene(build, sargs, main.scene_name)
    return 0
