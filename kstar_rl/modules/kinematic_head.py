"""Joint head and differentiable FK: [H_B, H_G] -> joint angles -> reference TCP poses H_R.

The head predicts the joint angles of both arms at each target keyframe, kept inside the
joint limits by a tanh around the middle of the range. FK (pytorch-kinematics, with its
analytical Jacobian) turns them into TCP poses, encoded like the actions (normalised position
and 6-D rotation) so that the denoiser conditions on them. The diffusion loss's gradient
reaches the head through H_R (tests/modules/test_gradients_and_training.py).
"""

from __future__ import annotations

import torch
from torch import nn

from kstar_rl.modules.action_codec import ActionCodec
from kstar_rl.modules.layers import mlp
from kstar_rl.robots import Kinematics
from kstar_rl.robots.description import BimanualRobot


class KinematicHead(nn.Module):
    def __init__(
        self, robot: BimanualRobot, in_dim: int, hidden: int, chunk: int, codec: ActionCodec
    ):
        super().__init__()
        self.chunk = chunk
        self.n_joints = robot.n_joints
        self.codec = codec
        self.net = mlp([in_dim, hidden, hidden, chunk * robot.n_joints])
        with torch.no_grad():  # start near the middle of the joint ranges
            self.net[-1].weight.mul_(0.1)
            self.net[-1].bias.zero_()
        low, high = (torch.as_tensor(x, dtype=torch.float32) for x in robot.joint_limits.T)
        self.register_buffer("joint_middle", (low + high) / 2)
        self.register_buffer("joint_half_range", (high - low) / 2)
        self.kinematics = Kinematics(robot)
        arms = len(robot.arm_names)
        self.pose_dim = chunk * arms * 9

    def forward(self, feature: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """-> (joint angles ``[B, m, n_joints]``, H_R ``[B, m * arms * 9]``)."""
        raw = self.net(feature).unflatten(-1, (self.chunk, self.n_joints))
        joints = self.joint_middle + self.joint_half_range * torch.tanh(raw)
        fk = self.kinematics.on(joints.device)(joints)
        pose = self.codec.encode_pose(fk.tcp_positions.to(feature), fk.tcp_rotations.to(feature))
        return joints, pose.flatten(1)
