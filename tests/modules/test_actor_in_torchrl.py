"""The actor inside TorchRL: an env rollout and a Collector, with the policy transforms."""

from __future__ import annotations

import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type

from kstar_rl.evaluation import policy_env
from kstar_rl.modules import KStarActor, KStarConfig, KStarDiffuser


def make_policy_env():
    return policy_env("lift_ball", history=2, max_episode_steps=3)


def test_rollout_and_collector():
    torch.manual_seed(0)
    actor = KStarActor(KStarDiffuser(KStarConfig.cpu()).eval())
    env = make_policy_env()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(2, actor)
    assert rollout["action"].shape == (2, 16)
    # the env executes the chunk's first keyframe (the chunk's keyframes differ: this can fail)
    assert torch.equal(rollout["action"], rollout["action_chunk"][:, 0])
    assert not torch.allclose(rollout["action_chunk"][:, 0], rollout["action_chunk"][:, -1])
    assert rollout["predicted_joint_pos"].shape == (2, 2, 14)
    assert rollout["next", "observation", "joint_pos"].shape == (2, 3, 14)
    collector = Collector(
        make_policy_env,
        actor,
        frames_per_batch=2,
        total_frames=2,
        auto_register_policy_transforms=False,
    )
    try:
        batch = next(iter(collector))
    finally:
        collector.shutdown()
    assert batch["action_chunk"].shape == (2, 2, 16)
    assert "success" in batch["next"].keys()
