"""`make_env`: a task as a TorchRL environment.

The gymnasium env is wrapped with TorchRL's ``GymWrapper``; an info reader with explicit specs
turns ``info`` (success, IK failures, collisions, physics steps) into tensordict entries, and
observations move under ``"observation"`` (``("observation", "joint_pos")``,
``("observation", "rgb", "front")``), TorchRL's schema.
"""

from __future__ import annotations

import gymnasium as gym
import torch
from torchrl.data import Composite, Unbounded
from torchrl.envs import GymWrapper, RenameTransform, TransformedEnv, default_info_dict_reader

from kstar_rl.envs.registration import env_id

INFO_KEYS = (
    "success",
    "ik_failure",
    "self_collision",
    "table_collision",
    "physics_steps",
    "action_clipped",
)


def _info_spec(n_arms: int, device) -> Composite:
    flag = Unbounded(shape=(), dtype=torch.bool, device=device)
    return Composite(
        success=flag.clone(),
        ik_failure=Unbounded(shape=(n_arms,), dtype=torch.bool, device=device),
        self_collision=flag.clone(),
        table_collision=flag.clone(),
        physics_steps=Unbounded(shape=(), dtype=torch.int64, device=device),
        action_clipped=flag.clone(),
        device=device,
    )


def make_env(task: str, device: str | torch.device = "cpu", **env_kwargs) -> TransformedEnv:
    """A TorchRL env for ``task`` (a task name); ``env_kwargs`` go to `BimanualEnv`.

    Example:
        >>> from kstar_rl.envs import make_env
        >>> env = make_env("lift_ball")
        >>> td = env.rollout(2)
        >>> td["next", "success"].shape
        torch.Size([2])
    """
    gym_env = gym.make(env_id(task), disable_env_checker=True, **env_kwargs)
    env = GymWrapper(gym_env, device=device)
    n_arms = len(gym_env.unwrapped.robot.arm_names)
    env.set_info_dict_reader(
        default_info_dict_reader(list(INFO_KEYS), spec=_info_spec(n_arms, device))
    )
    observation_keys = list(gym_env.observation_space.spaces)
    return TransformedEnv(
        env,
        RenameTransform(
            in_keys=observation_keys,
            out_keys=[("observation", key) for key in observation_keys],
            create_copy=False,
        ),
    )
