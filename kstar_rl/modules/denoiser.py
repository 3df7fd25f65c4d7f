"""The denoiser: a FiLM-conditioned residual MLP over the whole action chunk.

Diffusion Policy's 1-D temporal U-Net convolves and downsamples along the action horizon
(16 steps there); a keyframe chunk has m = 2 (at most 5) steps, too short for either, so the
chunk is flattened and denoised by residual MLP blocks, each modulated (FiLM) by the
conditioning [H_B, H_G, H_R] and the diffusion-step embedding. Measured in docs/policy.md.
"""

from __future__ import annotations

import torch
from torch import nn

from kstar_rl.modules.layers import FiLM, SinusoidalEmbedding


class _Block(nn.Module):
    def __init__(self, hidden: int, condition: int):
        super().__init__()
        self.norm = nn.LayerNorm(hidden)
        self.inner = nn.Linear(hidden, hidden)
        self.film = FiLM(hidden, condition)
        self.outer = nn.Linear(hidden, hidden)
        self.act = nn.Mish()

    def forward(self, x: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
        return self.modulated(x, 1 + gamma, beta)

    def modulated(self, x: torch.Tensor, scale: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
        """The block with FiLM's ``1 + gamma`` given (sampling computes it once per chain)."""
        h = self.act(torch.addcmul(beta, self.inner(self.norm(x)), scale))
        return x + self.outer(h)


class ChunkDenoiser(nn.Module):
    """Predicts the noise of ``[B, m, A]`` noisy chunks from step ``t`` and a condition.

    The FiLM projections are linear in [condition, step embedding], so sampling projects the
    observation's condition once (`prepare`) and adds the step's part at each step: the
    denoising loop then runs only the MLP itself (measured in docs/performance.md).
    """

    def __init__(
        self,
        action_dim: int,
        chunk: int,
        condition_dim: int,
        hidden: int,
        blocks: int,
        step_dim: int,
    ):
        super().__init__()
        self.action_dim, self.chunk = action_dim, chunk
        self.condition_dim = condition_dim
        self.step = nn.Sequential(
            SinusoidalEmbedding(step_dim),
            nn.Linear(step_dim, 2 * step_dim),
            nn.Mish(),
            nn.Linear(2 * step_dim, step_dim),
        )
        condition = condition_dim + step_dim
        self.inp = nn.Linear(chunk * action_dim, hidden)
        self.blocks = nn.ModuleList(_Block(hidden, condition) for _ in range(blocks))
        self.out = nn.Sequential(nn.LayerNorm(hidden), nn.Linear(hidden, chunk * action_dim))

    def _film_steps(self, condition: torch.Tensor, step_embeddings: torch.Tensor) -> list:
        """Per block, (1 + gamma, beta) ``[S, B, hidden]`` for one condition at S steps."""
        out = []
        for block in self.blocks:
            weight, bias = block.film.project.weight, block.film.project.bias
            base = nn.functional.linear(condition, weight[:, : self.condition_dim], bias)
            step = nn.functional.linear(step_embeddings, weight[:, self.condition_dim :])
            gamma, beta = (base.unsqueeze(0) + step.unsqueeze(1)).chunk(2, dim=-1)
            out.append((1 + gamma, beta))
        return out

    def prepare(self, condition: torch.Tensor, step_embeddings: torch.Tensor) -> list[list]:
        """Every block's FiLM modulation for one condition ``[B, C]`` at each of ``S`` steps
        (``[S, step_dim]``): ``prepared[k][block] = (1 + gamma, beta)``, each ``[B, hidden]``,
        so that the denoising loop runs only the MLP itself (no indexing, no ``1 + gamma``)."""
        per_block = [
            zip(s.unbind(0), b.unbind(0), strict=True)
            for s, b in self._film_steps(condition, step_embeddings)
        ]
        return [list(step) for step in zip(*per_block, strict=True)]

    def denoise(self, noisy: torch.Tensor, k: int, prepared: list[list]) -> torch.Tensor:
        """The noise prediction at the k-th prepared step."""
        return self._modulated(noisy, prepared[k])

    def _modulated(self, noisy: torch.Tensor, film) -> torch.Tensor:
        x = self.inp(noisy.flatten(1))
        for block, (scale, beta) in zip(self.blocks, film, strict=True):
            x = block.modulated(x, scale, beta)
        return self.out(x).unflatten(-1, (self.chunk, self.action_dim))

    def forward(self, noisy: torch.Tensor, step: torch.Tensor, condition: torch.Tensor):
        c = torch.cat([condition, self.step(step)], -1)
        x = self.inp(noisy.flatten(1))
        for block in self.blocks:
            gamma, beta = block.film.project(c).chunk(2, dim=-1)
            x = block(x, gamma, beta)
        return self.out(x).unflatten(-1, (self.chunk, self.action_dim))
