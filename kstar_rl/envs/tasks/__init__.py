"""The task registry: one short module per task."""

from __future__ import annotations

from kstar_rl.envs.task import Task
from kstar_rl.envs.tasks.aloha_handover_item_easy import AlohaHandoverItemEasy
from kstar_rl.envs.tasks.aloha_lift_plate import AlohaLiftPlate
from kstar_rl.envs.tasks.handover_item_easy import HandoverItemEasy
from kstar_rl.envs.tasks.lift_ball import LiftBall
from kstar_rl.envs.tasks.pick_laptop import PickLaptop
from kstar_rl.envs.tasks.push_box import PushBox
from kstar_rl.envs.tasks.sweep_dustpan import SweepDustpan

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
    )
}


def make_task(name: str) -> Task:
    """A fresh instance of the named task."""
    try:
        return TASKS[name]()
    except KeyError:
        raise ValueError(f"unknown task {name!r}; expected one of {sorted(TASKS)}") from None
