import functools

import torch
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs

from kstar_rl.envs import make_torchrl_env


def test_check_env_specs_with_cameras():
    env = make_torchrl_env(
        "handover_item_easy", cameras=("front", "left_wrist"), image_size=16, depth=True
    )
    check_env_specs(env)
    td = env.rollout(2)
    assert td["observation", "rgb", "front"].shape == (2, 16, 16, 3)
    assert td["next", "observation", "joint_pos"].shape == (2, 14)
    assert td["next", "ik_failure"].shape == (2, 2)
    assert td["next", "success"].dtype == torch.bool
    env.close()


def test_parallel_env():
    env = ParallelEnv(2, functools.partial(make_torchrl_env, "lift_ball"))
    try:
        check_env_specs(env)
        td = env.rollout(2)
        assert td["next", "observation", "object_state"].shape == (2, 2, 1, 7)
    finally:
        env.close()
