"""Exponential moving average of the policy's weights (Diffusion Policy's practice)."""

from __future__ import annotations

from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn


def make_ema(model: nn.Module, decay: float = 0.999) -> AveragedModel:
    """An averaged copy updated by ``ema.update_parameters(model)`` after each step; buffers
    (normalisation bounds, instruction features) follow the model."""
    if not 0.0 < decay < 1.0:
        raise ValueError(f"EMA decay must be in (0, 1), got {decay}")
    return AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)
