"""A recipe's settings: their defaults from the library's dataclasses, and checks of what
only a recipe knows, run before it collects, trains or writes anything.

`register_schema` puts a settings dataclass (`TrainSettings`, `EvalSettings`) into Hydra's
config store with the recipe's own keys beside it, so a recipe's yaml lists only what it
chooses differently from the dataclass's defaults; the dataclass's ``__post_init__`` checks
its values. What the dataclass cannot know (plugin imports, paths that must exist, a task
among the registered ones) is declared as `Setting` rules: Hydra passes an override such as
``episodes=abc`` through as a string, and `check_settings` raises one `SettingsError` listing
every bad setting with its value and what was expected.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from kstar_rl.plugins import load_plugins


class SettingsError(ValueError):
    """One or more recipe settings with a value the recipe cannot use."""


BAD_SETTINGS_STATUS = 2  # the exit status of a recipe refusing its settings (as argparse's)


def exits_on_bad_settings(function: Callable) -> Callable:
    """Wrap a recipe's hydra ``main``: a `SettingsError` prints as its message alone and the
    process exits with status 2; ``HYDRA_FULL_ERROR=1`` lets it raise, traceback and all."""

    @functools.wraps(function)
    def wrapped(*args, **kwargs):
        try:
            return function(*args, **kwargs)
        except SettingsError as error:
            if os.environ.get("HYDRA_FULL_ERROR") == "1":
                raise
            print(error, file=sys.stderr)
            sys.exit(BAD_SETTINGS_STATUS)

    return wrapped


@dataclass(frozen=True)
class Setting:
    """What one setting accepts.

    kind: ``int``, ``float``, ``bool``, ``str``, ``dict`` or ``list`` (a list's items are checked
    against ``item`` when given). minimum: the smallest number allowed. choices: the values
    allowed (for a list: its items'), or a function giving them when the check runs (a
    registry's names, after the recipe's ``imports`` registered theirs). nullable: ``null``
    is allowed. exists: a path (or list of paths) that must exist.
    """

    kind: type
    minimum: float | None = None
    choices: Sequence[Any] | Callable[[], Sequence[Any]] | None = None
    nullable: bool = False
    exists: bool = False
    item: type | None = None

    def problem(self, value: Any) -> str | None:
        """Why ``value`` is refused, or None."""
        if value is None:
            return None if self.nullable else "expected a value, got null"
        values = value if self.kind is list else [value]
        if self.kind is list:
            if isinstance(value, str) or not isinstance(value, Sequence):
                return f"expected a list, got {value!r}"
        for one in values:
            reason = self._item_problem(one, self.item if self.kind is list else self.kind)
            if reason:
                return reason
        return None

    def _item_problem(self, value: Any, kind: type | None) -> str | None:
        if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
            return f"expected an integer, got {value!r}"
        if kind is float and (isinstance(value, bool) or not isinstance(value, (int, float))):
            return f"expected a number, got {value!r}"
        if kind is bool and not isinstance(value, bool):
            return f"expected true or false, got {value!r}"
        if kind is str and not isinstance(value, str):
            return f"expected a string, got {value!r}"
        if kind is dict and not isinstance(value, Mapping):
            return f"expected a mapping of names to values, got {value!r}"
        if self.minimum is not None and isinstance(value, (int, float)) and value < self.minimum:
            return f"expected >= {self.minimum}, got {value!r}"
        choices = self.choices() if callable(self.choices) else self.choices
        if choices is not None and value not in choices:
            return f"expected one of {list(choices)}, got {value!r}"
        if self.exists and not _exists(str(value)):
            return f"no such file or directory: {value!r}"
        return None


def _exists(path: str) -> bool:
    return "://" in path or os.path.exists(path)  # URLs are checked when opened


def check_settings(settings: Mapping[str, Any], rules: Mapping[str, Setting], recipe: str) -> None:
    """Raise a `SettingsError` naming every setting of ``settings`` its rule refuses. The
    ``imports`` setting, when the recipe has one, is imported first (`load_plugins`), so that
    the tasks and robots its modules register count as choices."""
    problems = []
    if "imports" in rules and rules["imports"].problem(settings.get("imports")) is None:
        try:
            load_plugins(list(settings.get("imports") or ()))
        except ImportError as error:
            problems.append(f"  imports: {error}")
    for name, rule in rules.items():
        reason = rule.problem(settings.get(name))
        if reason:
            problems.append(f"  {name}: {reason}")
    if problems:
        raise SettingsError(f"{recipe}: bad settings\n" + "\n".join(problems))


COUNT = Setting(int, minimum=1)
SEED = Setting(int, minimum=0)
FLAG = Setting(bool)
IMPORTS = Setting(list, item=str)  # modules that register tasks, robots, encoders (plugins)


def register_schema(
    name: str, settings_class: type, exclude: Sequence[str] = (), **recipe_keys: Any
) -> None:
    """Register ``settings_class``'s fields (but ``exclude``'s, which the recipe sets itself)
    with their defaults (a field without one is required: ``???``), and the recipe's own
    ``recipe_keys`` with theirs (a recipe key of a field's name gives it the recipe's
    form, e.g. a mapping where the dataclass takes pairs), as Hydra config ``name``, for a
    recipe's yaml to start from (``defaults: [<name>, _self_]``). Every key is typed ``Any``:
    the values are checked by the dataclass and `check_settings`, whose errors name the
    setting, not by OmegaConf; a key neither has is refused by Hydra."""
    defaults = schema_defaults(settings_class, exclude, **recipe_keys)
    fields = [
        (key, Any, dataclasses.field(default_factory=lambda v=value: _plain(v)))
        for key, value in defaults.items()
    ]
    ConfigStore.instance().store(name=name, node=dataclasses.make_dataclass(name, fields))


def schema_defaults(
    settings_class: type, exclude: Sequence[str] = (), **recipe_keys: Any
) -> dict[str, Any]:
    """What `register_schema` gives each key when a yaml does not set it (``???``: required)."""
    values = {}
    for field in dataclasses.fields(settings_class):
        if field.name in exclude:
            continue
        if field.default_factory is not dataclasses.MISSING:
            values[field.name] = field.default_factory()
        else:
            values[field.name] = MISSING if field.default is dataclasses.MISSING else field.default
    return {**values, **recipe_keys}


def _plain(value: Any) -> Any:
    """A fresh copy in OmegaConf's terms (a tuple as a list)."""
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value
