"""`KStarDiffuserLoss`: the diffusion and kinematic losses of KStar Diffuser as a TorchRL loss."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives.common import LossModule

from kstar_rl.keys import ACTION, ACTION_IS_PAD, OBSERVATION, TARGET_JOINT_POS
from kstar_rl.modules.kstar import REDUCTIONS, KStarDiffuser


class KStarDiffuserLoss(LossModule):
    """``L = lambda * L_EE + (1 - lambda) * L_joint`` (Lv et al., CVPR 2025, "Spatial-Temporal
    Graph Diffusion Policy with Kinematic Modeling for Bimanual Robotic Manipulation", §3.4).

    ``L_EE`` is the noise-prediction MSE of the diffusion model on the end-effector keyframe
    chunk (padded chunk entries masked out by ``action_is_pad``); ``L_joint`` is the MSE between
    the joint head's predicted and the demonstrated joint angles at the target keyframes. The
    gradient of ``L_EE`` also reaches the joint head, through the FK poses H_R it conditions on.

    Returns ``loss_diffusion`` (= lambda * L_EE) and ``loss_kinematic`` (= (1 - lambda) *
    L_joint, zero with the kinematic module off) — sum the ``loss_*`` entries to train — and the
    unweighted ``diffusion_mse`` and ``joint_mse`` for logging.

    Args:
        model: the `KStarDiffuser`.
        loss_lambda: lambda (default: ``model.config.loss_lambda``, the paper's 0.9).
        reduction: ``"mean"`` (default: over every unpadded keyframe of the batch), ``"sum"``
            or ``"none"`` (one value per sample, ``[B]``), as TorchRL's losses take it.

    ``select_out_keys("loss_diffusion", ...)`` keeps only some outputs, as for TorchRL's losses.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from kstar_rl.modules import KStarConfig, KStarDiffuser, KStarDiffuserLoss
        >>> model = KStarDiffuser(KStarConfig.cpu())
        >>> loss_fn = KStarDiffuserLoss(model)
        >>> B, T, m = 4, 3, 2
        >>> pose = torch.tensor([0.3, 0.3, 1.0, 0.0, 1.0, 0.0, 0.0])
        >>> batch = TensorDict({
        ...     "observation": TensorDict({
        ...         "joint_pos": torch.zeros(B, T, 14), "gripper": torch.ones(B, T, 2),
        ...         "tcp_pose": pose.expand(B, T, 2, 7), "object_state": pose.expand(B, T, 1, 7),
        ...     }, batch_size=[B]),
        ...     "action": torch.cat([pose, torch.ones(1)]).repeat(2).expand(B, m, 16),
        ...     "target_joint_pos": torch.zeros(B, m, 14),
        ...     "action_is_pad": torch.zeros(B, m, dtype=torch.bool),
        ... }, batch_size=[B])
        >>> losses = loss_fn(batch)
        >>> total = losses["loss_diffusion"] + losses["loss_kinematic"]
        >>> total.backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            observation: the observation sub-tensordict (``[B, T, ...]`` entries).
            action: the target keyframe chunk ``[B, m, 8 * arms]`` (env units).
            action_is_pad: ``[B, m]`` True where the chunk runs past the episode.
            target_joint_pos: demonstrated joints at the target keyframes ``[B, m, J]``.
        """

        observation: NestedKey = OBSERVATION
        action: NestedKey = ACTION
        action_is_pad: NestedKey = ACTION_IS_PAD
        target_joint_pos: NestedKey = TARGET_JOINT_POS

    default_keys = _AcceptedKeys

    def __init__(
        self, model: KStarDiffuser, loss_lambda: float | None = None, reduction: str = "mean"
    ):
        super().__init__()
        # a plain attribute: TorchRL's select_out_keys assigns it
        self.out_keys = ["loss_diffusion", "loss_kinematic", "diffusion_mse", "joint_mse"]
        self.model = model
        self.loss_lambda = model.config.loss_lambda if loss_lambda is None else float(loss_lambda)
        if not 0.0 <= self.loss_lambda <= 1.0:
            raise ValueError(f"loss_lambda must be in [0, 1], got {self.loss_lambda}")
        if reduction not in REDUCTIONS:
            raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}")
        self.reduction = reduction

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self):
        keys = self.tensor_keys
        return [keys.observation, keys.action, keys.action_is_pad, keys.target_joint_pos]

    def forward(self, tensordict: TensorDictBase, generator: torch.Generator | None = None):
        keys = self.tensor_keys
        batch = TensorDict(
            {
                OBSERVATION: tensordict.get(keys.observation),
                ACTION: tensordict.get(keys.action),
            },
            batch_size=tensordict.batch_size[:1],
        )
        for name, key in (
            (ACTION_IS_PAD, keys.action_is_pad),
            (TARGET_JOINT_POS, keys.target_joint_pos),
        ):
            if key in tensordict.keys(include_nested=True):
                batch.set(name, tensordict.get(key))
        losses = self.model.losses(batch, generator, self.reduction)
        return TensorDict(
            {
                "loss_diffusion": self.loss_lambda * losses["diffusion_mse"],
                "loss_kinematic": (1 - self.loss_lambda) * losses["joint_mse"],
                "diffusion_mse": losses["diffusion_mse"].detach(),
                "joint_mse": losses["joint_mse"].detach(),
            },
            batch_size=[],
        )
