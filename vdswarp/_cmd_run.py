"""``vdswarp run [SCENE] [scene flags]``: run a granular scene (default: the cup, the main job).

SCENE is a packaged scene name (``cup``, ``plane``, ``cube``, ``cylinder``, ``bunny``), a path
``scenes/NAME.py`` (a repository script whose stem names a packaged scene runs that scene; any
other ``.py`` file is loaded and must define ``add_arguments(parser)`` and ``build(args) -> Scene``),
or nothing (the cup). The scene's flags follow; ``vdswarp run SCENE --help`` lists them.
"""

from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path

from .cli import UserError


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


def resolve_scene(spec: str | None):
    """The scene module for ``spec`` (None: the default cup); raises UserError if unknown."""
    from .scenes import DEFAULT, SCENES

    if spec is None:
        return importlib.import_module(f"vdswarp.scenes.{DEFAULT}")
    path = Path(spec)
    if spec.endswith(".py"):
        if not path.is_file():
            raise UserError(f"scene file {spec!r} not found (packaged scenes: {', '.join(SCENES)})")
        if path.stem in SCENES:
            return importlib.import_module(f"vdswarp.scenes.{path.stem}")
        s = importlib.util.spec_from_file_location(f"vdswarp_user_scene_{path.stem}", path)
        mod = importlib.util.module_from_spec(s)
        s.loader.exec_module(mod)
        if not (hasattr(mod, "add_arguments") and hasattr(mod, "build")):
            raise UserError(f"{spec}: a scene file must define add_arguments(parser) and build(args)")
        return mod
    if spec in SCENES:
        return importlib.import_module(f"vdswarp.scenes.{spec}")
    raise UserError(f"unknown scene {spec!r} (packaged scenes: {', '.join(SCENES)}, or a path to NAME.py)")


def _run(args) -> int:
    from .scenes._common import scene_main

    argv = list(args.argv)
    spec = None
    if argv and not argv[0].startswith("-"):
        spec = argv.pop(0)
    mod = resolve_scene(spec)
    main = getattr(mod, "main", None)
    if main is None or not hasattr(main, "make_parser"):
        name = Path(spec).stem if spec else "scene"
        main = scene_main(name, getattr(mod, "DESCRIPTION", name), mod.add_arguments, mod.build)
    parser = main.make_parser(prog=f"vdswarp run {spec or ''}".strip())
    sargs = parser.parse_args(argv)
    from .scenes._common import run_scene

    run_scene(mod.build, sargs, main.scene_name)
    return 0
