"""State encoder for the low-dimensional observation mode (proprioception + object poses).

Reads the ``T`` timesteps of each low-dimensional key (already min-max normalised), flattens
them and maps them through an MLP to the observation feature.
"""

from __future__ import annotations

import torch
from torch import nn

from kstar_rl.modules.layers import mlp


class StateEncoder(nn.Module):
    def __init__(self, frame_dims: dict[str, int], timesteps: int, hidden: int):
        super().__init__()
        self.keys = tuple(frame_dims)
        self.frame_dims = dict(frame_dims)
        self.timesteps = timesteps
        self.net = mlp(
            [timesteps * sum(frame_dims.values()), hidden, hidden], final_activation=True
        )
        self.out_dim = hidden

    def forward(self, observation) -> torch.Tensor:
        parts = []
        for key in self.keys:
            value = observation.get(key)
            flat = value.flatten(1)  # [B, T * frame]
            if flat.shape[-1] != self.timesteps * self.frame_dims[key]:
                raise ValueError(
                    f"observation {key!r} must hold {self.timesteps} timesteps of "
                    f"{self.frame_dims[key]} numbers, got {tuple(value.shape)}"
                )
            parts.append(flat.float())
        return self.net(torch.cat(parts, -1))
