"""Vision encoders over multi-view RGB-D: the paper's ViT (Table B, method §2) and the input
every encoder shares.

A view's channels are RGB (3), optionally depth (1) and the world-frame point coordinates (3),
so geometry enters as input channels (`kstar_rl.modules.vision_input`). In training mode each
view is shifted by up to ``config.shift`` pixels (edge-padded, cropped back at a random offset),
the random-shift augmentation of image diffusion policies (DrQ, Diffusion Policy's crops).

The ViT splits each view into ``patch x patch`` patches; tokens of all views share one
transformer, with learned position and view embeddings; the output is the mean token (the
visual feature H_V). ``config.encoder = "keypoints"`` selects the spatial-softmax CNN of
`kstar_rl.modules.keypoints` instead (`vision_encoder`).
"""

from __future__ import annotations

import torch
from torch import nn

from kstar_rl.modules.config import VisionConfig
from kstar_rl.modules.keypoints import KeypointEncoder
from kstar_rl.modules.layers import activation
from kstar_rl.modules.vision_input import encoder_input, input_channels


def vision_encoder(config: VisionConfig, workspace: torch.Tensor) -> nn.Module:
    """The encoder ``config.encoder`` names; each has ``out_dim`` and is called with the
    cameras' rgb, depth and points dicts."""
    if config.encoder == "keypoints":
        return KeypointEncoder(config, workspace)
    return VisionEncoder(config, workspace)


class VisionEncoder(nn.Module):
    def __init__(self, config: VisionConfig, workspace: torch.Tensor):
        super().__init__()
        c = config
        if c.image_size % c.patch_size:
            raise ValueError(f"image_size {c.image_size} is not a multiple of patch {c.patch_size}")
        self.config = c
        self.channels = input_channels(c)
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
        x, b, v = encoder_input(c, self.workspace, self.training, rgb, depth, points)
        tokens = self.patchify(x).flatten(2).transpose(1, 2)  # [B*V, P, D]
        tokens = tokens.unflatten(0, (b, v)) + self.position + self.view
        encoded = self.transformer(tokens.flatten(1, 2))
        return self.norm(encoded.mean(1))
