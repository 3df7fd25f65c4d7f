"""What every vision encoder reads: the configured cameras stacked into one input tensor,
and the random-shift augmentation applied to it while training."""

from __future__ import annotations

import torch
from torch import nn

from kstar_rl.modules.config import VisionConfig

RGB_SCALE = 255.0


def random_shift(images: torch.Tensor, pad: int) -> torch.Tensor:
    """``[N, C, H, W]`` images, each moved by its own integer offset in ``[-pad, pad]`` pixels
    along both axes (edges repeated): same content, jittered framing."""
    n, _, h, w = images.shape
    padded = nn.functional.pad(images, (pad, pad, pad, pad), mode="replicate")
    device = images.device
    dy, dx = torch.randint(0, 2 * pad + 1, (2, n, 1), device=device)
    rows = torch.arange(h, device=device) + dy  # [N, H]
    cols = torch.arange(w, device=device) + dx  # [N, W]
    index = torch.arange(n, device=device)[:, None, None]
    shifted = padded.permute(0, 2, 3, 1)[index, rows[:, :, None], cols[:, None, :]]
    return shifted.permute(0, 3, 1, 2)


def stack_views(
    config: VisionConfig,
    workspace: torch.Tensor,
    rgb: dict,
    depth: dict | None = None,
    points: dict | None = None,
) -> torch.Tensor:
    """``[B, V, C, H, W]`` network input of the configured cameras: RGB in [-1, 1], depth in
    metres (clipped at ``max_depth`` when set), points scaled to [-1, 1] over the robot's
    workspace. Per camera: rgb ``[B, H, W, 3]`` uint8, depth ``[B, H, W]`` (m), points
    ``[B, H, W, 3]`` (world frame)."""
    c = config
    views = []
    for name in c.cameras:
        image = rgb[name]
        if image.shape[-3:] != (c.image_size, c.image_size, 3):
            raise ValueError(
                f"rgb {name!r} must be [..., {c.image_size}, {c.image_size}, 3], "
                f"got {tuple(image.shape)}"
            )
        parts = [image.float() / RGB_SCALE * 2 - 1]
        if c.use_depth:
            if depth is None or name not in depth:
                raise KeyError(f"use_depth is on but no depth image of {name!r} was given")
            metres = depth[name].float()
            if c.max_depth is not None:
                metres = metres.clamp(max=c.max_depth)
            parts.append(metres.unsqueeze(-1))
        if c.use_points:
            if points is None or name not in points:
                raise KeyError(f"use_points is on but no point image of {name!r} was given")
            low, high = workspace
            parts.append(2 * (points[name].float() - low) / (high - low) - 1)
        views.append(torch.cat(parts, -1).permute(0, 3, 1, 2))
    return torch.stack(views, 1)


def input_channels(config: VisionConfig) -> int:
    return 3 + int(config.use_depth) + 3 * int(config.use_points)


def encoder_input(
    config: VisionConfig,
    workspace: torch.Tensor,
    training: bool,
    rgb: dict,
    depth: dict | None = None,
    points: dict | None = None,
) -> tuple[torch.Tensor, int, int]:
    """The views as one ``[B*V, C, H, W]`` batch, randomly shifted in training (``config.shift``),
    with B and V to unflatten the encoder's output."""
    x = stack_views(config, workspace, rgb, depth, points)
    b, v = x.shape[:2]
    x = x.flatten(0, 1)
    if training and config.shift:
        x = random_shift(x, config.shift)
    return x, b, v
