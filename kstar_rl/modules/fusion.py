"""Fusion of the visual (or state) feature with the text feature (method §2).

The feature is upsampled (a linear map to the fusion width), then modulated by the text
feature with FiLM ``film_layers`` times, each time followed by a residual MLP. Without
language the FiLM layers are skipped and only the upsampling and MLPs remain.
"""

from __future__ import annotations

import torch
from torch import nn

from kstar_rl.modules.layers import FiLM, mlp


class FiLMFusion(nn.Module):
    def __init__(self, in_dim: int, hidden: int, layers: int, text_dim: int | None):
        super().__init__()
        self.upsample = nn.Linear(in_dim, hidden)
        self.films = (
            nn.ModuleList(FiLM(hidden, text_dim) for _ in range(layers)) if text_dim else None
        )
        self.blocks = nn.ModuleList(mlp([hidden, hidden, hidden]) for _ in range(layers))
        self.norm = nn.LayerNorm(hidden)
        self.out_dim = hidden

    def forward(self, feature: torch.Tensor, text: torch.Tensor | None = None) -> torch.Tensor:
        x = self.upsample(feature)
        for k, block in enumerate(self.blocks):
            if self.films is not None:
                if text is None:
                    raise ValueError(
                        "this fusion module is language-conditioned: pass text features"
                    )
                x = self.films[k](x, text)
            x = x + block(x)
        return self.norm(x)
