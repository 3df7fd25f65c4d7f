"""Small building blocks shared by the encoders and the denoiser."""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn

ACTIVATIONS = {"leaky_relu": nn.LeakyReLU, "relu": nn.ReLU, "gelu": nn.GELU, "mish": nn.Mish}


def activation(name: str) -> nn.Module:
    try:
        return ACTIVATIONS[name]()
    except KeyError:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {name!r}") from None


def mlp(sizes: list[int], act: str = "mish", final_activation: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for k, (a, b) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(a, b))
        if k < len(sizes) - 2 or final_activation:
            layers.append(activation(act))
    return nn.Sequential(*layers)


class SinusoidalEmbedding(nn.Module):
    """Diffusion-step embedding (Transformer positional encoding of the step index)."""

    def __init__(self, dim: int):
        super().__init__()
        if dim % 2:
            raise ValueError(f"embedding dim must be even, got {dim}")
        self.dim = dim

    def forward(self, steps: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        scale = math.log(10000) / max(half - 1, 1)
        freqs = torch.exp(-scale * torch.arange(half, device=steps.device, dtype=torch.float32))
        angles = steps.float()[..., None] * freqs
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class FiLM(nn.Module):
    """Feature-wise linear modulation: ``x * (1 + gamma(c)) + beta(c)``."""

    def __init__(self, features: int, condition: int):
        super().__init__()
        self.project = nn.Linear(condition, 2 * features)

    def forward(self, x: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        gamma, beta = self.project(condition).chunk(2, dim=-1)
        return x * (1 + gamma) + beta
