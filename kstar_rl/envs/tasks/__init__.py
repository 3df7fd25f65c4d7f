"""The task registry: one short module per task."""

from __future__ import annotations

import inspect

from kstar_rl.envs.arm_variation import OPTIONS as ARM_VARIATION_OPTIONS
from kstar_rl.envs.arm_variation import ArmVariation
from kstar_rl.envs.task import Task
from kstar_rl.envs.tasks.aloha_handover_item_easy import AlohaHandoverItemEasy
from kstar_rl.envs.tasks.aloha_lift_plate import AlohaLiftPlate
from kstar_rl.envs.tasks.gym_aloha import AlohaInsertion, AlohaTransferCube
from kstar_rl.envs.tasks.handover_item_easy import HandoverItemEasy
from kstar_rl.envs.tasks.lift_ball import LiftBall
from kstar_rl.envs.tasks.pick_laptop import PickLaptop
from kstar_rl.envs.tasks.push_box import PushBox
from kstar_rl.envs.tasks.sweep_dustpan import SweepDustpan
from kstar_rl.plugins import load_plugins

TASKS: dict[str, type[Task]] = {
    t.name: t
    for t in (
        LiftBall,
        PushBox,
        HandoverItemEasy,
        PickLaptop,
        SweepDustpan,
        AlohaHandoverItemEasy,
        AlohaLiftPlate,
        AlohaTransferCube,
        AlohaInsertion,
    )
}


def check_task_options(name: str, options: dict) -> None:
    """Raise naming the task or option when ``name`` is unknown or takes no such option."""
    if name not in TASKS:
        load_plugins()  # a worker process: the parent's plugins register it here too
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; expected one of {sorted(TASKS)}")
    accepted = [*inspect.signature(TASKS[name]).parameters, *ARM_VARIATION_OPTIONS]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise ValueError(
            f"task {name!r} has no option {', '.join(map(repr, unknown))}; "
            f"its options are {sorted(accepted) or 'none'}"
        )


def make_task(name: str, **options) -> Task:
    """A fresh instance of the named task; ``options`` go to its constructor (e.g.
    ``make_task("sweep_dustpan", grasp_assist=True)``), except the arm-variation options every
    task accepts (``start_posture``, ``ik_posture``: `kstar_rl.envs.arm_variation`)."""
    check_task_options(name, options)
    variation = {k: options.pop(k) for k in ARM_VARIATION_OPTIONS if k in options}
    task = TASKS[name](**options)
    task.arm_variation = ArmVariation(**variation)
    return task
