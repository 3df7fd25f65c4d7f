"""Exponential moving average of the policy's weights, with Diffusion Policy's warm-up.

A fixed decay of 0.999 from the first step keeps ``0.999 ** steps`` of the initial (random)
weights in the average: 5% after 3000 steps, which measurably blurs a CPU-length run's actions
(docs/results.md). The decay therefore grows with the number of updates ``n`` as in Diffusion
Policy's ``EMAModel`` (``1 - (1 + n) ** -power``, power 0.75) and is capped at ``decay``.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.optim.swa_utils import AveragedModel

WARMUP_POWER = 0.75


def ema_decay_at(updates: int, decay: float, power: float = WARMUP_POWER) -> float:
    """The decay used for the update after ``updates`` earlier ones."""
    return min(decay, 1.0 - (1.0 + updates) ** -power)


def _warmup_ema(decay: float, power: float):
    @torch.no_grad()
    def update(averaged: list[torch.Tensor], current: list[torch.Tensor], updates) -> None:
        weight = 1.0 - ema_decay_at(int(updates), decay, power)
        if torch.is_floating_point(averaged[0]) or torch.is_complex(averaged[0]):
            torch._foreach_lerp_(averaged, current, weight)
        else:  # integer buffers follow the model
            for a, c in zip(averaged, current, strict=True):
                a.copy_(c)

    return update


def make_ema(
    model: nn.Module, decay: float = 0.999, warmup_power: float | None = WARMUP_POWER
) -> AveragedModel:
    """An averaged copy updated by ``ema.update_parameters(model)`` after each step; buffers
    (normalisation bounds, instruction features) follow the model. ``warmup_power=None`` uses
    the fixed ``decay`` from the first update."""
    if not 0.0 < decay < 1.0:
        raise ValueError(f"EMA decay must be in (0, 1), got {decay}")
    if warmup_power is not None and warmup_power <= 0:
        raise ValueError(f"EMA warm-up power must be > 0 or None, got {warmup_power}")
    power = warmup_power if warmup_power is not None else float("inf")
    return AveragedModel(model, multi_avg_fn=_warmup_ema(decay, power), use_buffers=True)
