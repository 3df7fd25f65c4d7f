"""Robots by name: ``make_robot("panda")``, ``make_robot("aloha")``; `register_robot` adds one."""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

from kstar_rl.plugins import load_plugins
from kstar_rl.registries import add_factory
from kstar_rl.robots.aloha import make_aloha
from kstar_rl.robots.description import BimanualRobot
from kstar_rl.robots.panda import make_panda

ROBOTS: dict[str, Callable[[], BimanualRobot]] = {"panda": make_panda, "aloha": make_aloha}


@cache
def make_robot(name: str) -> BimanualRobot:
    """The named robot (built once per process and shared: treat it as read-only)."""
    if name not in ROBOTS:
        load_plugins()  # a worker process: the parent's plugins register it here too
    try:
        factory = ROBOTS[name]
    except KeyError:
        raise ValueError(f"unknown robot {name!r}; expected one of {sorted(ROBOTS)}") from None
    return factory()


def register_robot(name: str, factory: Callable[[], BimanualRobot]) -> None:
    """Make ``make_robot(name)`` build ``factory()`` (once per process). Its tasks also need
    a scene: `kstar_rl.envs.register_scene`."""
    add_factory(ROBOTS, "robot", name, factory, "with no arguments")
