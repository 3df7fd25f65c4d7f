"""Baselines built as their authors built them, trained and evaluated by the same recipes."""

from kstar_rl.modules.baselines.diffusion_policy import DiffusionPolicy, DiffusionPolicyLoss
from kstar_rl.modules.baselines.dp_config import DiffusionPolicyConfig, DPVisionConfig

__all__ = ["DPVisionConfig", "DiffusionPolicy", "DiffusionPolicyConfig", "DiffusionPolicyLoss"]
