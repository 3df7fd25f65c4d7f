"""Importing a dependency without the parts of it a low-dim evaluation never calls.

Every spawned or Ray evaluation worker pays the import of the whole evaluation path. Two
dependencies import heavy packages at import time for code the library never runs:
torch_geometric imports transformers for two type names (inside ``try ... except
ImportError``), and pytorch-kinematics imports ``matplotlib.pyplot`` for the plots of its own IK
solver (the library solves IK with PlaCo). `without` and `deferred` load such a dependency
while the heavy package is absent or stands in lazily; neither changes what the process sees
afterwards (tests/test_light_imports.py).
"""

from __future__ import annotations

import importlib
import sys
import types
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def without(name: str) -> Iterator[None]:
    """Within the block, ``import name...`` raises ImportError, so a dependency's
    ``try: import name except ImportError`` takes its fallback; a process that imported
    ``name`` before keeps it, and ``name`` imports normally after the block."""
    blocked = name not in sys.modules
    if blocked:
        sys.modules[name] = None  # the import system's marker for "not importable"
    try:
        yield
    finally:
        if blocked:
            del sys.modules[name]


def _standing_in(name: str) -> bool:
    """Whether ``name``'s top package is a `DeferredModule` now (its importer is loading)."""
    return isinstance(sys.modules.get(name.partition(".")[0]), DeferredModule)


class DeferredModule(types.ModuleType):
    """A stand-in for module ``name`` that imports the real one on first attribute use.

    While the stand-in is installed, reading an attribute gives the stand-in of the submodule
    of that name, so ``from package import submodule`` binds a stand-in too; once the block
    is over, the real module (or, for a name that is not a submodule, the real attribute) is
    imported when the binding is first used.
    """

    def __init__(self, name: str):
        super().__init__(name, f"deferred import of {name}")
        object.__setattr__(self, "_resolved", None)

    def _real(self):
        resolved = object.__getattribute__(self, "_resolved")
        if resolved is None:
            name = object.__getattribute__(self, "__name__")
            if _standing_in(name):
                raise ImportError(f"{name} is deferred while its importer loads; use it after")
            parent, _, attr = name.rpartition(".")
            try:
                resolved = importlib.import_module(name)
            except ModuleNotFoundError:
                if not parent:
                    raise
                resolved = getattr(importlib.import_module(parent), attr)
            object.__setattr__(self, "_resolved", resolved)
        return resolved

    def __getattr__(self, attr: str):
        name = object.__getattribute__(self, "__name__")
        if object.__getattribute__(self, "_resolved") is None and _standing_in(name):
            if attr.startswith("__"):  # the import system's probes (``__path__``...)
                raise AttributeError(attr)
            return DeferredModule(f"{name}.{attr}")
        return getattr(self._real(), attr)

    def __call__(self, *args, **kwargs):
        return self._real()(*args, **kwargs)


@contextmanager
def deferred(name: str) -> Iterator[None]:
    """Within the block, ``import name`` and ``from name import x`` bind `DeferredModule`
    stand-ins instead of loading ``name`` (for a dependency that imports it unconditionally
    but uses it only in code the library never calls). Nothing changes when ``name`` was
    imported before; after the block ``name`` imports normally, and the stand-ins bound
    meanwhile load it on first use."""
    standing_in = name not in sys.modules
    if standing_in:
        sys.modules[name] = DeferredModule(name)
    try:
        yield
    finally:
        if standing_in and isinstance(sys.modules.get(name), DeferredModule):
            del sys.modules[name]
