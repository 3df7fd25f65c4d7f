"""The value checks every settings dataclass shares (`TrainSettings`, `EvalSettings`,
`CollectionConfig`, `ReproduceSettings`), so a bad count reads the same whichever refuses it."""

from __future__ import annotations

from typing import Any


def check_integers(owner: Any, names: tuple[str, ...], least: int, nullable: bool = False) -> None:
    """Raise naming the first of ``owner``'s fields ``names`` that is not an integer
    ``>= least`` (``None`` passes when ``nullable``; a bool is not an integer)."""
    for name in names:
        value = getattr(owner, name)
        if nullable and value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
