"""Modules outside the package that register tasks, experts, scenes, robots or encoders.

A recipe's ``imports=[my_lab.tasks]`` (or `load_plugins`) imports them before the settings are
checked, so a registered task name is a valid ``task``. The names also go into the environment
variable ``KSTAR_RL_IMPORTS``, which processes started with ``spawn`` (collection and evaluation
workers) inherit: a registry lookup that misses imports them there too (`load_plugins()`), so a
task registered in the main process exists in every worker.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Sequence

IMPORTS_VARIABLE = "KSTAR_RL_IMPORTS"


def plugin_modules() -> list[str]:
    """The modules named in ``KSTAR_RL_IMPORTS`` (comma-separated), in order."""
    return [m.strip() for m in os.environ.get(IMPORTS_VARIABLE, "").split(",") if m.strip()]


def load_plugins(modules: Sequence[str] = ()) -> list[str]:
    """Import ``modules`` and those of ``KSTAR_RL_IMPORTS`` (each once), and add ``modules`` to
    the variable for worker processes. Returns every module imported so far by this rule.

    A module that is not a dotted name, or that fails to import, raises `ImportError` naming it.
    """
    for module in modules:
        if not isinstance(module, str) or not all(p.isidentifier() for p in module.split(".")):
            raise ImportError(f"a plugin must be a dotted module name, got {module!r}")
    names = list(dict.fromkeys([*plugin_modules(), *modules]))
    for name in names:
        try:
            importlib.import_module(name)
        except Exception as error:
            raise ImportError(f"plugin module {name!r} failed to import: {error}") from error
    if names:  # only modules that imported
        os.environ[IMPORTS_VARIABLE] = ",".join(names)
    return names
