"""Scripted experts, one per task, and the rollout that records demonstrations."""

from kstar_rl.envs.experts.aloha_handover_item_easy import AlohaHandoverItemExpert
from kstar_rl.envs.experts.aloha_insertion import AlohaInsertionExpert
from kstar_rl.envs.experts.aloha_lift_plate import AlohaLiftPlateExpert
from kstar_rl.envs.experts.aloha_transfer_cube import AlohaTransferCubeExpert
from kstar_rl.envs.experts.base import CLOSED, OPEN, Episode, Expert, keyframe, rollout
from kstar_rl.envs.experts.handover_item_easy import HandoverItemExpert
from kstar_rl.envs.experts.lift_ball import LiftBallExpert
from kstar_rl.envs.experts.pick_laptop import PickLaptopExpert
from kstar_rl.envs.experts.push_box import PushBoxExpert
from kstar_rl.envs.experts.sweep_dustpan import SweepDustpanExpert
from kstar_rl.plugins import load_plugins

EXPERTS: dict[str, type[Expert]] = {
    e.task_name: e
    for e in (
        LiftBallExpert,
        PushBoxExpert,
        HandoverItemExpert,
        PickLaptopExpert,
        SweepDustpanExpert,
        AlohaHandoverItemExpert,
        AlohaLiftPlateExpert,
        AlohaTransferCubeExpert,
        AlohaInsertionExpert,
    )
}


def make_expert(env) -> Expert:
    """The scripted expert for ``env``'s task."""
    if env.task.name not in EXPERTS:
        load_plugins()
    try:
        return EXPERTS[env.task.name](env)
    except KeyError:
        raise ValueError(f"no expert for task {env.task.name!r}; have {sorted(EXPERTS)}") from None


__all__ = ["CLOSED", "EXPERTS", "OPEN", "Episode", "Expert", "keyframe", "make_expert", "rollout"]
