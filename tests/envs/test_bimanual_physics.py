"""Tasks that need both arms, by physics alone: one arm doing its part of the expert's plan,
while the other stays where it started, does not succeed (or, for push_box, falls short)."""

import numpy as np
import pytest

from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert
from kstar_rl.envs.experts.base import expert_rng


def one_arm_rollout(env, idle_arm: int | None, seed: int) -> tuple[bool, np.ndarray]:
    """(success at any step, final object state [n_objects, 7])."""
    expert = make_expert(env)
    obs, _ = env.reset(seed=seed)
    expert.reset(expert_rng(seed))
    start = obs["tcp_pose"].copy()
    success = False
    while (action := expert.act(obs)) is not None:
        if idle_arm is not None:  # that arm keeps its starting pose and stays open
            action[8 * idle_arm : 8 * idle_arm + 7] = start[idle_arm]
            action[8 * idle_arm + 7] = 1.0
        obs, _, terminated, _, info = env.step(action)
        success |= bool(info["success"])
        if terminated:
            break
    return success, obs["object_state"]


@pytest.mark.parametrize("task", ["aloha_lift_plate", "pick_laptop"])
def test_one_arm_alone_fails(task):
    env = BimanualEnv(task)
    for seed in (0, 1):
        assert one_arm_rollout(env, None, seed)[0], f"{task} seed {seed}: the expert fails"
        for idle in (0, 1):
            assert not one_arm_rollout(env, idle, seed)[0], f"{task} succeeded with arm {idle} idle"
    env.close()


def test_one_arm_cannot_push_the_box_as_far_as_two():
    """Alone, an arm mostly turns the 50 kg box about its far end instead of sliding it."""
    env = BimanualEnv("push_box")
    push = None
    travel = {}
    for idle in (None, 0, 1):
        runs = []
        for seed in (0, 1, 2):
            start = env.reset(seed=seed)[0]["object_state"][0, :3].copy()
            push = env.task.frame.direction([0, 1, 0])
            success, final = one_arm_rollout(env, idle, seed)
            runs.append(((final[0, :3] - start) @ push, success))
        travel[idle] = runs
    assert all(ok for _, ok in travel[None])
    both = np.mean([t for t, _ in travel[None]])
    for idle in (0, 1):
        assert np.mean([t for t, _ in travel[idle]]) < 0.7 * both
    env.close()
