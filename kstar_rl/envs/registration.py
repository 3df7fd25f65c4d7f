"""Gymnasium ids for the tasks: ``kstar_rl/LiftBall-v0`` and so on."""

from __future__ import annotations

import gymnasium as gym

from kstar_rl.envs.tasks import TASKS

NAMESPACE = "kstar_rl"
ENTRY_POINT = "kstar_rl.envs.env:BimanualEnv"


def env_id(task: str) -> str:
    """The gymnasium id of a task name (``"lift_ball"`` -> ``"kstar_rl/LiftBall-v0"``)."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {sorted(TASKS)}")
    camel = "".join(part.capitalize() for part in task.split("_"))
    return f"{NAMESPACE}/{camel}-v0"


def register_all() -> None:
    """Register every task (idempotent); called on import of ``kstar_rl.envs``."""
    for name in TASKS:
        if env_id(name) not in gym.registry:
            gym.register(id=env_id(name), entry_point=ENTRY_POINT, kwargs={"task": name})
