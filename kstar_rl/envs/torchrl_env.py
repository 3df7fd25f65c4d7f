"""`make_torchrl_env`: a task as a TorchRL environment.

The gymnasium env is wrapped with TorchRL's ``GymWrapper``; an info reader with explicit specs
turns ``info`` (success, IK failures, collisions, physics steps) into tensordict entries, and
observations move under ``"observation"`` (``("observation", "joint_pos")``,
``("observation", "rgb", "front")``), TorchRL's schema.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gymnasium as gym
import torch
from torchrl.data import Composite, Unbounded
from torchrl.envs import GymWrapper, RenameTransform, TransformedEnv, default_info_dict_reader

from kstar_rl.envs.registration import env_id
from kstar_rl.keys import (
    ACTION_CLIPPED,
    IK_FAILURE,
    OBSERVATION,
    PHYSICS_STEPS,
    SELF_COLLISION,
    SUCCESS,
    TABLE_COLLISION,
)

INFO_KEYS = (
    SUCCESS,
    IK_FAILURE,
    SELF_COLLISION,
    TABLE_COLLISION,
    PHYSICS_STEPS,
    ACTION_CLIPPED,
)


def _info_spec(n_arms: int, device, extra: dict[str, torch.dtype]) -> Composite:
    flag = Unbounded(shape=(), dtype=torch.bool, device=device)
    return Composite(
        success=flag.clone(),
        ik_failure=Unbounded(shape=(n_arms,), dtype=torch.bool, device=device),
        self_collision=flag.clone(),
        table_collision=flag.clone(),
        physics_steps=Unbounded(shape=(), dtype=torch.int64, device=device),
        action_clipped=flag.clone(),
        **{key: Unbounded(shape=(), dtype=dtype, device=device) for key, dtype in extra.items()},
        device=device,
    )


def make_torchrl_env(
    task: str,
    device: str | torch.device = "cpu",
    wrappers: Sequence[Callable[[gym.Env], gym.Env]] = (),
    **env_kwargs,
) -> TransformedEnv:
    """A TorchRL env for ``task`` (a task name); ``env_kwargs`` go to its env class
    (`BimanualEnv`, or `GymAlohaEnv` for gym-aloha's tasks).

    ``wrappers`` are applied to the gymnasium env in order (see `kstar_rl.envs.episode_wrappers`);
    the ``info`` entries they declare in ``info_entries`` are read like the env's own.

    Example:
        >>> from kstar_rl.envs import make_torchrl_env
        >>> env = make_torchrl_env("lift_ball")
        >>> td = env.rollout(2)
        >>> td["next", "success"].shape
        torch.Size([2])
    """
    gym_env = gym.make(env_id(task), disable_env_checker=True, **env_kwargs)
    # what the task's env class adds to info (`GymAlohaEnv`: gym-aloha's stage), then wrappers'
    extra: dict[str, torch.dtype] = dict(getattr(gym_env.unwrapped, "info_entries", {}))
    for wrap in wrappers:
        gym_env = wrap(gym_env)
        extra.update(getattr(gym_env, "info_entries", {}))
    env = GymWrapper(gym_env, device=device)
    n_arms = len(gym_env.unwrapped.robot.arm_names)
    env.set_info_dict_reader(
        default_info_dict_reader([*INFO_KEYS, *extra], spec=_info_spec(n_arms, device, extra))
    )
    observation_keys = list(gym_env.observation_space.spaces)
    return TransformedEnv(
        env,
        RenameTransform(
            in_keys=observation_keys,
            out_keys=[(OBSERVATION, key) for key in observation_keys],
            create_copy=False,
        ),
    )
