"""The one rule every open registry applies to a new entry (robots, graph convolutions)."""

from __future__ import annotations

from collections.abc import Callable, MutableMapping


def add_factory(
    registry: MutableMapping[str, Callable], kind: str, name: str, factory, signature: str
) -> None:
    """Put ``factory`` under ``name``; refused, naming the value: a name that is not an
    identifier, a name taken, a factory that is not callable (``signature`` says how it is
    called)."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"a {kind}'s name must be an identifier, got {name!r}")
    if name in registry:
        raise ValueError(f"{kind} {name!r} is already registered")
    if not callable(factory):
        raise TypeError(f"a {kind} factory must be callable {signature}, got {factory!r}")
    registry[name] = factory
