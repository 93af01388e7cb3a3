"""Public names of a package, imported from their modules on first use (PEP 562).

A package's ``__init__`` lists what it exports and where each name lives; nothing is
imported until a name is used, so ``import bio2haptic`` stays as quick as the command
line needs (``bio2haptic --version`` never loads the numerical stack).
"""

from __future__ import annotations

import importlib


def lazy_exports(package: str, where: dict[str, str]):
    """``__getattr__`` and ``__dir__`` for a package exporting ``name -> module`` (relative to it)."""

    def __getattr__(name: str):
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(where[name], package), name)

    def __dir__():
        return sorted(where)

    return __getattr__, __dir__
