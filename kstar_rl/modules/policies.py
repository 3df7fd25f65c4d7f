"""The policies the library trains, by name: their config class, network and loss.

``"kstar"`` is KStar Diffuser (`KStarConfig`, `KStarDiffuser`, `KStarDiffuserLoss`); ``"dp"``
is Diffusion Policy on end-effector keyframes (`kstar_rl.modules.baselines`). Each config class
has the presets ``cpu``, ``image_cpu`` and ``paper``; the training loop, checkpoints and
pretrained folders go through this table, so a policy is trained, saved, loaded and evaluated
by the same code whichever it is.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from torch import nn
from torchrl.objectives.common import LossModule

from kstar_rl.modules.baselines import DiffusionPolicy, DiffusionPolicyConfig, DiffusionPolicyLoss
from kstar_rl.modules.config import KStarConfig
from kstar_rl.modules.kstar import KStarDiffuser
from kstar_rl.modules.loss import KStarDiffuserLoss


@dataclass(frozen=True)
class Policy:
    config: type
    network: type[nn.Module]
    loss: type[LossModule]

    def preset(self, name: str, **changes) -> Any:
        """The config of preset ``name`` (``cpu``, ``image_cpu``, ``paper``) with ``changes``."""
        return getattr(self.config, name)(**changes)


POLICIES: dict[str, Policy] = {
    "kstar": Policy(KStarConfig, KStarDiffuser, KStarDiffuserLoss),
    "dp": Policy(DiffusionPolicyConfig, DiffusionPolicy, DiffusionPolicyLoss),
}


def policy(name: str) -> Policy:
    if name not in POLICIES:
        raise ValueError(f"policy must be one of {sorted(POLICIES)}, got {name!r}")
    return POLICIES[name]


def policy_name(config) -> str:
    """The name of the policy whose config ``config`` is."""
    for name, entry in POLICIES.items():
        if type(config) is entry.config:
            return name
    raise TypeError(f"{type(config).__name__} is not the config of a known policy")


def config_from_dict(values: dict, strict: bool = False):
    """The config of a saved policy, of the class its ``"policy"`` names (KStar's when it names
    none: checkpoints written before baselines existed)."""
    name = values.get("policy", "kstar")
    if name not in POLICIES:
        raise ValueError(f"the config names policy {name!r}; known: {sorted(POLICIES)}")
    return POLICIES[name].config.from_dict(values, strict=strict)


def build_policy(config, statistics: dict | None = None, **kwargs) -> nn.Module:
    """The network of ``config``'s policy."""
    return POLICIES[policy_name(config)].network(config, statistics=statistics, **kwargs)


def loss_for(model: nn.Module, **kwargs) -> LossModule:
    """The training loss of ``model``'s policy."""
    return POLICIES[policy_name(model.config)].loss(model, **kwargs)
