"""The command line: thin click parsers over ``aobake.bake()`` and the tools beside it.

``aobake MESH [OPTIONS]`` bakes (``bake_command``); ``aobake batch`` bakes many assets
(``batch_command``); ``convergence``, ``compose-normals``, ``light`` and ``preview`` are in
``tool_commands``. A first argument that is not a command name is taken as the mesh of the
default ``bake`` command (``group``). Library errors end in one line and exit status 1
(``exits``).
"""

from aobake.cli import batch_command, tool_commands  # noqa: F401  (they register their commands)
from aobake.cli.bake_command import bake
from aobake.cli.group import main

__all__ = ["main", "bake"]
