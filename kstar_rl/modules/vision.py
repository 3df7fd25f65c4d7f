"""Vision encoder: a ViT trained from scratch over multi-view RGB-D (Table B, method §2).

Each camera's image is split into ``patch x patch`` patches; a patch's channels are RGB (3),
optionally depth (1) and the world-frame point coordinates (3), so geometry enters as input
channels. Tokens of all views share one transformer, with learned position and view
embeddings; the output is the mean token (the visual feature H_V). In training mode each view
is shifted by up to ``config.shift`` pixels (edge-padded, cropped back at a random offset), the
random-shift augmentation of image diffusion policies (DrQ, Diffusion Policy's crops).
"""

from __future__ import annotations

import torch
from torch import nn

from kstar_rl.modules.config import VisionConfig
from kstar_rl.modules.layers import activation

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


class VisionEncoder(nn.Module):
    def __init__(self, config: VisionConfig, workspace: torch.Tensor):
        super().__init__()
        c = config
        if c.image_size % c.patch_size:
            raise ValueError(f"image_size {c.image_size} is not a multiple of patch {c.patch_size}")
        self.config = c
        self.channels = 3 + int(c.use_depth) + 3 * int(c.use_points)
        patches = (c.image_size // c.patch_size) ** 2
        self.patchify = nn.Conv2d(self.channels, c.hidden, c.patch_size, stride=c.patch_size)
        self.position = nn.Parameter(torch.zeros(1, 1, patches, c.hidden))
        self.view = nn.Parameter(torch.zeros(1, len(c.cameras), 1, c.hidden))
        nn.init.trunc_normal_(self.position, std=0.02)
        nn.init.trunc_normal_(self.view, std=0.02)
        layer = nn.TransformerEncoderLayer(
            c.hidden,
            c.heads,
            c.mlp,
            c.dropout,
            activation=activation(c.activation),
            batch_first=True,
            norm_first=True,
        )
        self.transformer = nn.TransformerEncoder(layer, c.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(c.hidden)
        self.register_buffer("workspace", torch.as_tensor(workspace, dtype=torch.float32))
        self.out_dim = c.hidden

    def forward(self, rgb: dict, depth: dict | None = None, points: dict | None = None):
        """Per camera: rgb ``[B, H, W, 3]`` uint8, depth ``[B, H, W]`` (m), points
        ``[B, H, W, 3]`` (world frame)."""
        c = self.config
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
                parts.append(depth[name].float().unsqueeze(-1))
            if c.use_points:
                if points is None or name not in points:
                    raise KeyError(f"use_points is on but no point image of {name!r} was given")
                low, high = self.workspace
                parts.append(2 * (points[name].float() - low) / (high - low) - 1)
            views.append(torch.cat(parts, -1).permute(0, 3, 1, 2))
        x = torch.stack(views, 1)  # [B, V, C, H, W]
        b, v = x.shape[:2]
        x = x.flatten(0, 1)
        if self.training and c.shift:
            x = random_shift(x, c.shift)
        tokens = self.patchify(x).flatten(2).transpose(1, 2)  # [B*V, P, D]
        tokens = tokens.unflatten(0, (b, v)) + self.position + self.view
        encoded = self.transformer(tokens.flatten(1, 2))
        return self.norm(encoded.mean(1))
