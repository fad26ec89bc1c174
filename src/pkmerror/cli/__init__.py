"""Command line interface: ``pkmerror <command> --help``.

Each command group lives in its own module and registers itself on :data:`main_group`.
"""

import importlib
import importlib.util

from .app import main, main_group, run

_COMMAND_MODULES = ("basic", "workspace", "sensitivity", "propagate", "analyze", "beyond", "sweep", "draw")
for _name in _COMMAND_MODULES:
    if importlib.util.find_spec(f"{__name__}.{_name}") is not None:
        importlib.import_module(f"{__name__}.{_name}")

__all__ = ["main", "main_group", "run"]
