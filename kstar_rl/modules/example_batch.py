"""Synthetic training batches shaped like keyframe windows: for tests, benchmarks, smoke runs."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from kstar_rl.keys import (
    ACTION,
    ACTION_IS_PAD,
    DEPTH,
    GRIPPER,
    JOINT_POS,
    OBJECT_STATE,
    OBSERVATION,
    POINTS,
    RGB,
    TARGET_JOINT_POS,
    TCP_POSE,
)
from kstar_rl.robots import Kinematics, make_robot


def policy_batch(
    robot_name: str = "panda",
    batch: int = 4,
    history: int = 2,
    chunk: int = 2,
    seed: int = 0,
    cameras: tuple[str, ...] = (),
    image_size: int = 32,
) -> TensorDict:
    """Random in-limit joints with consistent FK poses; actions are FK poses of random joints."""
    generator = torch.Generator().manual_seed(seed)
    robot = make_robot(robot_name)
    fk = Kinematics(robot)
    low, high = (torch.as_tensor(x, dtype=torch.float32) for x in robot.joint_limits.T)
    home = torch.as_tensor(robot.home, dtype=torch.float32)

    def joints(*shape):
        q = home + 0.3 * torch.randn(*shape, robot.n_joints, generator=generator)
        return torch.minimum(torch.maximum(q, low), high)

    def poses(q):
        out = fk(q)
        return torch.cat([out.tcp_positions, out.tcp_quaternions()], -1)  # [..., 2, 7]

    t = history + 1
    q_obs, q_target = joints(batch, t), joints(batch, chunk)
    gripper_target = (torch.rand(batch, chunk, 2, generator=generator) > 0.5).float()
    action = torch.cat([poses(q_target), gripper_target.unsqueeze(-1)], -1).flatten(-2)
    obj = torch.zeros(batch, t, 1, 7)
    obj[..., :3] = torch.tensor([0.2, 0.0, 0.8]) + 0.05 * torch.randn(
        batch, t, 1, 3, generator=generator
    )
    obj[..., 3] = 1.0
    observation = {
        JOINT_POS: q_obs,
        GRIPPER: torch.rand(batch, t, 2, generator=generator),
        TCP_POSE: poses(q_obs),
        OBJECT_STATE: obj,
    }
    if cameras:
        size = (batch, t, image_size, image_size)
        observation[RGB] = {
            c: torch.randint(0, 255, (*size, 3), generator=generator, dtype=torch.uint8)
            for c in cameras
        }
        observation[DEPTH] = {c: torch.rand(size, generator=generator) for c in cameras}
        observation[POINTS] = {c: torch.rand((*size, 3), generator=generator) for c in cameras}
    return TensorDict(
        {
            OBSERVATION: observation,
            ACTION: action,
            TARGET_JOINT_POS: q_target,
            ACTION_IS_PAD: torch.zeros(batch, chunk, dtype=torch.bool),
        },
        batch_size=[batch],
    )
