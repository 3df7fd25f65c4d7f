"""Keypoint vision encoder: a small CNN whose feature maps become image positions by a spatial
softmax (Levine et al. 2016; robomimic's and Diffusion Policy's image encoders).

Why beside the ViT: the ViT's output is the mean of its tokens, which keeps what is in a view
but only weakly where it is; a policy that must place a gripper on a 4 cm object seen a few
pixels wide needs the where. Here each of ``config.keypoints`` maps per camera is turned into a
probability over pixels and then into its expected (x, y) in [-1, 1], so positions are the
features themselves. The keypoints of all cameras go through one MLP to ``config.hidden``
(H_V). Cameras share the CNN; the MLP tells their keypoints apart by their place in its input.
"""

from __future__ import annotations

import torch
from torch import nn

from kstar_rl.modules.config import VisionConfig
from kstar_rl.modules.layers import activation, mlp
from kstar_rl.modules.vision_input import encoder_input, input_channels


class SpatialSoftmax(nn.Module):
    """``[N, K, H, W]`` maps -> ``[N, K, 2]``: each map's expected pixel position (x, y) in
    [-1, 1] under the softmax of its values over the pixels, with a learned temperature."""

    def __init__(self, height: int, width: int):
        super().__init__()
        ys, xs = torch.meshgrid(
            torch.linspace(-1, 1, height), torch.linspace(-1, 1, width), indexing="ij"
        )
        self.register_buffer("grid", torch.stack([xs.flatten(), ys.flatten()], -1))  # [HW, 2]
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        weights = torch.softmax(maps.flatten(2) / self.log_temperature.exp(), -1)  # [N, K, HW]
        return weights @ self.grid


class KeypointEncoder(nn.Module):
    def __init__(self, config: VisionConfig, workspace: torch.Tensor):
        super().__init__()
        c = config
        if c.image_size % 2:
            raise ValueError(f"the keypoint encoder needs an even image_size, got {c.image_size}")
        self.config = c
        width = c.keypoint_channels
        self.features = nn.Sequential(
            nn.Conv2d(input_channels(c), width, 5, stride=2, padding=2),
            activation(c.activation),
            nn.Conv2d(width, width, 3, padding=1),
            activation(c.activation),
            nn.Conv2d(width, width, 3, padding=1),
            activation(c.activation),
            nn.Conv2d(width, c.keypoints, 1),
        )
        side = c.image_size // 2
        self.spatial_softmax = SpatialSoftmax(side, side)
        points = 2 * c.keypoints * len(c.cameras)
        self.head = mlp([points, c.hidden, c.hidden], c.activation)
        self.norm = nn.LayerNorm(c.hidden)
        self.register_buffer("workspace", torch.as_tensor(workspace, dtype=torch.float32))
        self.out_dim = c.hidden

    def keypoints(self, rgb: dict, depth: dict | None = None, points: dict | None = None):
        """``[B, V, K, 2]``: each camera's keypoints, (x, y) in [-1, 1] of its image."""
        x, b, v = encoder_input(self.config, self.workspace, self.training, rgb, depth, points)
        return self.spatial_softmax(self.features(x)).unflatten(0, (b, v))

    def forward(self, rgb: dict, depth: dict | None = None, points: dict | None = None):
        """Per camera: rgb ``[B, H, W, 3]`` uint8, depth ``[B, H, W]`` (m), points
        ``[B, H, W, 3]`` (world frame)."""
        return self.norm(self.head(self.keypoints(rgb, depth, points).flatten(1)))
