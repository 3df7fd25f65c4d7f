"""Diffusion Policy's ``ConditionalUnet1D``: a 1-D temporal U-Net over the action sequence whose
residual blocks are FiLM-modulated (a scale and a bias per channel) by the diffusion step's
embedding joined with the observation feature (Chi et al., RSS 2023, §3.3 and Fig. 3).

Written after real-stanford/diffusion_policy (``diffusion_policy/model/diffusion/
conditional_unet1d.py``) and LeRobot's ``DiffusionConditionalUnet1d``: Conv1d -> GroupNorm ->
Mish blocks, stride-2 convolutions down and transposed convolutions up, skip connections joined
by concatenation, a sinusoidal step embedding through a Mish MLP.
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn


class SinusoidalStepEmbedding(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, step: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        scale = math.log(10000) / (half - 1)
        frequencies = torch.exp(torch.arange(half, device=step.device) * -scale)
        angles = step.float()[:, None] * frequencies[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks; between them the condition's FiLM (scale and bias per channel)."""

    def __init__(
        self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int, n_groups: int
    ):
        super().__init__()
        self.first = Conv1dBlock(in_channels, out_channels, kernel_size, n_groups)
        self.second = Conv1dBlock(out_channels, out_channels, kernel_size, n_groups)
        self.out_channels = out_channels
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_channels))
        same = in_channels == out_channels
        self.residual = nn.Identity() if same else nn.Conv1d(in_channels, out_channels, 1)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.first(x)
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        out = self.second(scale * out + bias)
        return out + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """``(sample [B, T, D], step [B], global_cond [B, C]) -> [B, T, D]``.

    Args:
        input_dim: action width D.
        global_cond_dim: observation feature width C.
        step_embedding: the diffusion step's embedding width.
        down_dims: channels per level (T must be a multiple of 2 ** (levels - 1)).
        kernel_size, n_groups: the convolutions' kernel and GroupNorm groups.
    """

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        step_embedding: int = 128,
        down_dims: tuple[int, ...] = (256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
    ):
        super().__init__()
        self.levels = len(down_dims)
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embedding),
            nn.Linear(step_embedding, 4 * step_embedding),
            nn.Mish(),
            nn.Linear(4 * step_embedding, step_embedding),
        )
        cond = step_embedding + global_cond_dim
        dims = [input_dim, *down_dims]
        pairs = list(itertools.pairwise(dims))

        def block(a: int, b: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(a, b, cond, kernel_size, n_groups)

        self.down = nn.ModuleList()
        for k, (a, b) in enumerate(pairs):
            last = k == len(pairs) - 1
            sample = nn.Identity() if last else nn.Conv1d(b, b, 3, stride=2, padding=1)
            self.down.append(nn.ModuleList([block(a, b), block(b, b), sample]))
        middle = down_dims[-1]
        self.middle = nn.ModuleList([block(middle, middle), block(middle, middle)])
        self.up = nn.ModuleList()
        for a, b in reversed(pairs[1:]):  # every level up doubles the length back
            sample = nn.ConvTranspose1d(a, a, 4, stride=2, padding=1)
            self.up.append(nn.ModuleList([block(2 * b, a), block(a, a), sample]))
        self.final = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
            nn.Conv1d(down_dims[0], input_dim, 1),
        )

    def forward(
        self, sample: torch.Tensor, step: torch.Tensor, global_cond: torch.Tensor
    ) -> torch.Tensor:
        factor = 2 ** (self.levels - 1)
        if sample.shape[1] % factor:
            raise ValueError(
                f"the U-Net's horizon must be a multiple of {factor}, got {sample.shape[1]}"
            )
        if step.ndim == 0:
            step = step.expand(sample.shape[0])
        cond = torch.cat([self.step_encoder(step), global_cond], dim=-1)
        x = sample.transpose(1, 2)  # [B, D, T]
        skips = []
        for first, second, down in self.down:
            x = second(first(x, cond), cond)
            skips.append(x)
            x = down(x)
        for block in self.middle:
            x = block(x, cond)
        for first, second, up in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(second(first(x, cond), cond))
        return self.final(x).transpose(1, 2)
