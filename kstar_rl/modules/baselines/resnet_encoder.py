"""Diffusion Policy's image encoder: ResNet-18 with GroupNorm and a spatial-softmax head.

As in real-stanford/diffusion_policy (robomimic's ``ResNet18Conv`` + ``SpatialSoftmax`` with
``replace_bn_with_gn``) and LeRobot's ``DiffusionRgbEncoder``: the torchvision ResNet-18 layout
(7x7 stride-2 stem, max pool, four stages of two basic blocks) without its pool and classifier,
every BatchNorm a GroupNorm of channels / 16 groups (BatchNorm's running statistics interact
badly with the EMA), then 32 keypoints from a 1x1 convolution and a spatial softmax, and a
linear layer with ReLU to the feature. Written here because the torchvision build on offer does
not import on these machines (docs/policy.md); weights start random, as Diffusion Policy's do.
"""

from __future__ import annotations

import torch
from torch import nn

from kstar_rl.modules.baselines.dp_config import DPVisionConfig
from kstar_rl.modules.keypoints import SpatialSoftmax

GROUP_SIZE = 16  # channels per GroupNorm group


def group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(channels // GROUP_SIZE, channels)


class BasicBlock(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, stride: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False),
            group_norm(out_channels),
            nn.ReLU(inplace=True),
            nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False),
            group_norm(out_channels),
        )
        self.shortcut = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False),
                group_norm(out_channels),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.body(x) + self.shortcut(x))


def resnet18_trunk(width: int) -> tuple[nn.Sequential, int]:
    """The ResNet-18 convolutions (``width`` channels in the first stage, doubled per stage);
    -> (trunk, output channels). Downsamples by 32."""
    layers: list[nn.Module] = [
        nn.Conv2d(3, width, 7, 2, 3, bias=False),
        group_norm(width),
        nn.ReLU(inplace=True),
        nn.MaxPool2d(3, 2, 1),
    ]
    channels = width
    for stage in range(4):
        out = width * 2**stage
        stride = 1 if stage == 0 else 2
        layers += [BasicBlock(channels, out, stride), BasicBlock(out, out, 1)]
        channels = out
    return nn.Sequential(*layers), channels


def crop_side(config: DPVisionConfig) -> int:
    return max(1, round(config.image_size * config.crop_ratio))


class RgbEncoder(nn.Module):
    """``[N, H, W, 3]`` uint8 (or [0, 1] float) views of one camera, scaled to [-1, 1] ->
    ``[N, feature_dim]``.
    Training: a random ``crop_ratio`` crop per image; evaluation: the centre crop."""

    def __init__(self, config: DPVisionConfig):
        super().__init__()
        self.crop = crop_side(config)
        self.trunk, channels = resnet18_trunk(config.width)
        with torch.no_grad():
            side = self.trunk(torch.zeros(1, 3, self.crop, self.crop)).shape[-2:]
        self.keypoints = nn.Conv2d(channels, config.keypoints, 1)
        self.spatial_softmax = SpatialSoftmax(*side)
        self.out = nn.Sequential(nn.Linear(2 * config.keypoints, config.feature_dim), nn.ReLU())

    def cropped(self, images: torch.Tensor) -> torch.Tensor:
        """``[N, 3, H, W]`` -> ``[N, 3, crop, crop]``."""
        n, _, h, w = images.shape
        c = self.crop
        if c == h and c == w:
            return images
        if not self.training:
            top, left = (h - c) // 2, (w - c) // 2
            return images[:, :, top : top + c, left : left + c]
        top = torch.randint(0, h - c + 1, (n,), device=images.device)
        left = torch.randint(0, w - c + 1, (n,), device=images.device)
        rows = (top[:, None] + torch.arange(c, device=images.device))[:, None, :, None]
        cols = (left[:, None] + torch.arange(c, device=images.device))[:, None, None, :]
        batch = torch.arange(n, device=images.device)[:, None, None, None]
        channel = torch.arange(3, device=images.device)[None, :, None, None]
        return images[batch, channel, rows, cols]

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images.permute(0, 3, 1, 2)
        x = x.float() / 255.0 if not x.is_floating_point() else x.float()
        x = 2 * x - 1  # Diffusion Policy's image range normaliser: [0, 1] -> [-1, 1]
        maps = self.keypoints(self.trunk(self.cropped(x)))
        return self.out(self.spatial_softmax(maps).flatten(1))
