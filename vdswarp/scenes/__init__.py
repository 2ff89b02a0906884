"""Granular scenes shipped with vdswarp (run them with ``vdswarp run NAME`` or ``python scenes/NAME.py``).

Each module defines ``DESCRIPTION``, ``add_arguments(parser)``, ``build(args) -> Scene`` and
``main(argv)``; the scripts in the repository's ``scenes/`` folder are thin wrappers around them, so
an installed package runs the same scenes. ``SCENES`` lists them; ``DEFAULT`` is the main job.
"""

SCENES = ("cup", "plane", "cube", "cylinder", "bunny")
DEFAULT = "cup"
