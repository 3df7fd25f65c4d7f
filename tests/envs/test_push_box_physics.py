"""The 50 kg box needs both arms: one arm alone, pushing the same strokes, moves it less."""

import numpy as np

from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert
from kstar_rl.envs.experts.base import expert_rng


def push_travel(env, idle_arm: int | None, seed: int) -> tuple[float, bool]:
    expert = make_expert(env)
    obs, _ = env.reset(seed=seed)
    expert.reset(expert_rng(seed))
    start, home = obs["object_state"][0, :3].copy(), obs["tcp_pose"].copy()
    success = False
    while (action := expert.act(obs)) is not None:
        if idle_arm is not None:  # that arm keeps its home pose
            action[8 * idle_arm : 8 * idle_arm + 7] = home[idle_arm]
        obs, _, terminated, _, info = env.step(action)
        success |= bool(info["success"])
        if terminated:
            break
    push = env.task.frame.direction([0, 1, 0])
    return float((obs["object_state"][0, :3] - start) @ push), success


def test_one_arm_cannot_push_the_box_as_far_as_two():
    """Alone, an arm mostly turns the box about its far end instead of sliding it."""
    env = BimanualEnv("push_box")
    seeds = (0, 1, 2)
    both = [push_travel(env, None, s) for s in seeds]
    assert all(ok for _, ok in both)
    for idle in (0, 1):
        alone = [push_travel(env, idle, s) for s in seeds]
        assert np.mean([t for t, _ in alone]) < 0.7 * np.mean([t for t, _ in both])
    env.close()
