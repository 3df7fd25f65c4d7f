"""Env keyframe actions <-> the diffusion model's continuous action representation.

Env action per arm (8): TCP position (world, m), (w, x, y, z) quaternion, gripper opening.
Model action per arm (10, method §1): position min-max normalised to [-1, 1] by the dataset's
TCP bounds, the rotation's first two columns (the continuous 6-D representation), gripper
mapped to [-1, 1]. The one place where the two meet.
"""

from __future__ import annotations

import torch
from torch import nn

from kstar_rl.robots.kinematics_library import pk

matrix_to_quaternion = pk.transforms.matrix_to_quaternion
matrix_to_rotation_6d = pk.transforms.matrix_to_rotation_6d
quaternion_to_matrix = pk.transforms.quaternion_to_matrix
rotation_6d_to_matrix = pk.transforms.rotation_6d_to_matrix

ENV_ARM_DIM = 8
MODEL_ARM_DIM = 10
RANGE_EPS = 1e-6


def rotation_to_6d(rotation: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 3]`` -> ``[..., 6]``: the first two columns, column after column."""
    return matrix_to_rotation_6d(rotation.transpose(-1, -2))


def rotation_from_6d(d6: torch.Tensor) -> torch.Tensor:
    """Inverse of `rotation_to_6d` (Gram-Schmidt), differentiable."""
    return rotation_6d_to_matrix(d6).transpose(-1, -2)


class ActionCodec(nn.Module):
    """Encodes ``[..., 8 * arms]`` env actions as ``[..., 10 * arms]`` and back.

    Args:
        position_low, position_high: ``[arms, 3]`` TCP position bounds (dataset statistics).
    """

    def __init__(self, position_low: torch.Tensor, position_high: torch.Tensor):
        super().__init__()
        low = torch.as_tensor(position_low, dtype=torch.float32)
        high = torch.as_tensor(position_high, dtype=torch.float32)
        if low.ndim != 2 or low.shape[-1] != 3 or low.shape != high.shape:
            raise ValueError(f"position bounds must be [arms, 3], got {low.shape}, {high.shape}")
        self.register_buffer("position_low", low)
        self.register_buffer("position_high", high)
        self.arms = low.shape[0]

    @property
    def env_dim(self) -> int:
        return ENV_ARM_DIM * self.arms

    @property
    def model_dim(self) -> int:
        return MODEL_ARM_DIM * self.arms

    def _span(self) -> torch.Tensor:
        return (self.position_high - self.position_low).clamp(min=RANGE_EPS)

    def normalize_position(self, position: torch.Tensor) -> torch.Tensor:
        """``[..., arms, 3]`` world positions -> [-1, 1]."""
        return 2 * (position - self.position_low) / self._span() - 1

    def encode(self, action: torch.Tensor) -> torch.Tensor:
        if action.shape[-1] != self.env_dim:
            raise ValueError(f"env actions must have {self.env_dim} numbers, got {action.shape}")
        arm = action.unflatten(-1, (self.arms, ENV_ARM_DIM))
        position = self.normalize_position(arm[..., :3])
        rotation = quaternion_to_matrix(nn.functional.normalize(arm[..., 3:7], dim=-1))
        gripper = arm[..., 7:8] * 2 - 1
        return torch.cat([position, rotation_to_6d(rotation), gripper], -1).flatten(-2)

    def encode_pose(self, position: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
        """``[..., arms, 3]``, ``[..., arms, 3, 3]`` -> ``[..., arms, 9]`` (no gripper): H_R."""
        return torch.cat([self.normalize_position(position), rotation_to_6d(rotation)], -1)

    def decode(self, encoded: torch.Tensor) -> torch.Tensor:
        if encoded.shape[-1] != self.model_dim:
            raise ValueError(
                f"model actions must have {self.model_dim} numbers, got {encoded.shape}"
            )
        arm = encoded.unflatten(-1, (self.arms, MODEL_ARM_DIM))
        position = (arm[..., :3] + 1) / 2 * self._span() + self.position_low
        quaternion = matrix_to_quaternion(rotation_from_6d(arm[..., 3:9]))
        quaternion = torch.where(quaternion[..., :1] < 0, -quaternion, quaternion)
        gripper = ((arm[..., 9:10] + 1) / 2).clamp(0, 1)
        return torch.cat([position, quaternion, gripper], -1).flatten(-2)
