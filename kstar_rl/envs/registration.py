"""Registries open to code outside the package: tasks (with their experts), scenes, and the
gymnasium ids (``kstar_rl/LiftBall-v0`` and so on).

A new task is a `Task` subclass (and, to collect demonstrations, an `Expert` subclass) in the
user's own module::

    from kstar_rl.envs import register_task
    register_task(TouchBlock, TouchBlockExpert)

after which every part that takes a task name (`BimanualEnv`, `make_torchrl_env`, collection,
training's stores, evaluation) accepts ``"touch_block"``. Worker processes started with
``spawn`` import the package afresh: name the module in `kstar_rl.plugins.load_plugins` (or a
recipe's ``imports``) and they import it too.
A new robot's table, lights and cameras are a `SceneConfig` given to `register_scene`.
"""

from __future__ import annotations

import gymnasium as gym

from kstar_rl.envs.experts import EXPERTS, Expert
from kstar_rl.envs.scene import SCENES, SceneConfig
from kstar_rl.envs.task import Task
from kstar_rl.envs.tasks import TASKS
from kstar_rl.plugins import load_plugins

NAMESPACE = "kstar_rl"


def env_id(task: str) -> str:
    """The gymnasium id of a task name (``"lift_ball"`` -> ``"kstar_rl/LiftBall-v0"``)."""
    if task not in TASKS:
        load_plugins()  # a worker process: the parent's plugins register it here too
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {sorted(TASKS)}")
    camel = "".join(part.capitalize() for part in task.split("_"))
    return f"{NAMESPACE}/{camel}-v0"


def register_task(
    task: type[Task], expert: type[Expert] | None = None, *, replace: bool = False
) -> None:
    """Add ``task`` (and its scripted ``expert``) under ``task.name``, with its gymnasium id.

    Refused, naming the value: a class that is not a `Task` (or `Expert`), a name that is not
    an identifier, a robot with no registered scene, an expert for another task, or a name
    already taken by another class (unless ``replace``).
    """
    if not (isinstance(task, type) and issubclass(task, Task)):
        raise TypeError(f"task must be a Task subclass, got {task!r}")
    name = getattr(task, "name", None)
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(
            f"{task.__name__}.name must be an identifier like 'lift_ball', got {name!r}"
        )
    if task.robot not in SCENES:
        raise ValueError(
            f"{task.__name__}.robot is {task.robot!r}; registered robots: {sorted(SCENES)} "
            "(add one with register_scene)"
        )
    if expert is not None:
        if not (isinstance(expert, type) and issubclass(expert, Expert)):
            raise TypeError(f"expert must be an Expert subclass, got {expert!r}")
        if getattr(expert, "task_name", None) != name:
            raise ValueError(
                f"{expert.__name__}.task_name is {getattr(expert, 'task_name', None)!r}, "
                f"not the task's name {name!r}"
            )
    if not replace and TASKS.get(name, task) is not task:
        raise ValueError(f"task name {name!r} is taken by {TASKS[name].__name__}")
    TASKS[name] = task
    if expert is not None:
        EXPERTS[name] = expert
    _register_env_id(name, replace)


def register_scene(robot: str, scene: SceneConfig, *, replace: bool = False) -> None:
    """The table, lights and cameras of ``robot``'s tasks (the robot itself comes from
    `kstar_rl.robots`)."""
    if not isinstance(scene, SceneConfig):
        raise TypeError(f"scene must be a SceneConfig, got {scene!r}")
    if robot in SCENES and not replace and SCENES[robot] is not scene:
        raise ValueError(f"robot {robot!r} already has a scene (pass replace=True)")
    SCENES[robot] = scene


def register_all() -> None:
    """Give every registered task its gymnasium id (idempotent); called on import of
    ``kstar_rl.envs``."""
    for name in TASKS:
        _register_env_id(name)


def _register_env_id(name: str, replace: bool = False) -> None:
    if env_id(name) not in gym.registry or replace:
        gym.register(id=env_id(name), entry_point=TASKS[name].entry_point, kwargs={"task": name})


def make_gym_env(task: str, **env_kwargs) -> gym.Env:
    """The bare gymnasium env of a task name (its class is the task's ``entry_point``), as
    collection and the benches drive it; ``env_kwargs`` go to that class."""
    return gym.make(env_id(task), disable_env_checker=True, **env_kwargs).unwrapped
