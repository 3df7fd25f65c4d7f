"""`DiffusionPolicy`: Diffusion Policy (Chi et al., RSS 2023) on end-effector keyframes, the
paper's DP-EE baseline, and `DiffusionPolicyLoss`, its training loss as a TorchRL loss.

Data flow for a batch of observations ``[B, T = history + 1, ...]`` (raw units):

    grippers, TCP poses (, object poses) --min-max--> [B, T, low-dim]
    each camera's newest-T RGB --ResNet-18 (GroupNorm) + spatial softmax--> [B, T, 64 per camera]
    concatenated and flattened over T --> global condition [B, T * (64 * cameras + low-dim)]
    noisy padded chunk [B, horizon, 10 * arms], step --ConditionalUnet1D (FiLM)--> noise
    DDPM (or DDIM) sampling -> first ``chunk`` keyframes --ActionCodec--> env actions

As in Diffusion Policy the observation encoder reads every frame of the observation horizon,
the condition is global (FiLM on every residual block, not inpainting), and the loss is the
MSE of the predicted noise over the whole horizon. The action representation (position
normalised to [-1, 1], 6-D rotation, gripper) is the library's `ActionCodec`, the absolute
pose + 6-D rotation actions of Diffusion Policy's robomimic runs; the low-dim normaliser is
the library's `MinMaxNormalize` (Diffusion Policy's "limits" normaliser). It has the interface
the library's actor, training loop, evaluation and checkpoints use (`KStarActor` hosts it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives.common import LossModule

from kstar_rl.keys import (
    ACTION,
    ACTION_IS_PAD,
    GRIPPER,
    OBJECT_STATE,
    OBSERVATION,
    RGB,
    TCP_POSE,
)
from kstar_rl.modules.action_codec import ActionCodec
from kstar_rl.modules.baselines.conditional_unet1d import ConditionalUnet1D
from kstar_rl.modules.baselines.dp_config import DiffusionPolicyConfig
from kstar_rl.modules.baselines.resnet_encoder import RgbEncoder
from kstar_rl.modules.diffusion import ChunkDiffusion
from kstar_rl.modules.kstar import (
    POSE_DIM,
    REDUCTIONS,
    action_position_bounds,
    check_low_dim,
    checked_action,
    default_bounds,
)
from kstar_rl.modules.pretrained import PretrainedPolicy
from kstar_rl.robots import make_robot
from kstar_rl.transforms import MinMaxNormalize


class DiffusionPolicy(nn.Module, PretrainedPolicy):
    """Diffusion Policy predicting KStar's end-effector keyframe chunk.

    Args:
        config: `DiffusionPolicyConfig` (``.image_cpu()`` / ``.cpu()`` for CPU scale).
        statistics: `ZarrStorage.statistics()` of the training data; without them the robot's
            workspace bounds the inputs.
        instruction_cache: accepted for the loaders' sake; Diffusion Policy reads no language,
            so it must be empty.

    ``save_pretrained`` / ``from_pretrained`` (`PretrainedPolicy`) share it as a folder.
    """

    config_class = DiffusionPolicyConfig

    def __init__(
        self,
        config: DiffusionPolicyConfig,
        statistics: dict | None = None,
        instruction_cache: dict | None = None,
    ):
        super().__init__()
        if instruction_cache:
            raise ValueError(
                "Diffusion Policy reads no instruction: instruction_cache must be empty"
            )
        self.config = c = config
        self.robot = make_robot(c.robot)
        self.arms = len(self.robot.arm_names)
        self.statistics = dict(statistics or {})
        self.instruction_cache: dict[str, torch.Tensor] = {}
        self.instruction = None
        self.observation = c.observation
        bounds = default_bounds(self.robot, c.n_objects)
        for key in bounds:
            if statistics and key in statistics:
                bounds[key] = (statistics[key]["min"], statistics[key]["max"])
        self.frame_shapes = {
            GRIPPER: (self.arms,),
            TCP_POSE: (self.arms, POSE_DIM),
            OBJECT_STATE: (c.n_objects, POSE_DIM),
        }
        for key in self.observation.state:
            if tuple(np.shape(bounds[key][0])) != self.frame_shapes[key]:
                raise ValueError(
                    f"statistics of {key!r} have shape {tuple(np.shape(bounds[key][0]))}, the "
                    f"{self.robot.name} observation has {self.frame_shapes[key]}"
                )
        self.normalizer = MinMaxNormalize(
            {k: bounds[k] for k in self.observation.state}, min_span=c.normalize_min_span
        )
        self.codec = ActionCodec(*action_position_bounds(bounds[TCP_POSE], statistics))
        low_dim = sum(int(np.prod(self.frame_shapes[k])) for k in self.observation.state)
        self.cameras = self.observation.cameras
        self.rgb_encoders = nn.ModuleDict({cam: RgbEncoder(c.vision) for cam in self.cameras})
        per_frame = low_dim + c.vision.feature_dim * len(self.cameras)
        self.unet = ConditionalUnet1D(
            self.codec.model_dim,
            per_frame * c.timesteps,
            c.step_embedding,
            c.down_dims,
            c.kernel_size,
            c.n_groups,
        )
        self.diffusion = ChunkDiffusion(c.train_steps, c.beta_schedule, c.prediction_type)

    # -- inputs ----------------------------------------------------------------------------
    def validate(self, observation: TensorDictBase) -> None:
        """Raise naming the key when the observation is missing, misshapen or not finite."""
        check_low_dim(
            observation, self.observation.state, self.frame_shapes, self.config, self.robot.name
        )
        present = set(observation.keys(include_nested=True))
        for camera in self.cameras:
            if (RGB, camera) not in present:
                raise KeyError(
                    f"image mode needs ('observation', 'rgb', {camera!r}): the policy observes "
                    f"{list(self.observation.image_keys)}"
                )

    def global_condition(self, observation: TensorDictBase) -> torch.Tensor:
        """``[B, T * (low-dim + features per camera)]``: every frame of the horizon encoded."""
        self.validate(observation)
        b, t = observation.batch_size[0], self.config.timesteps
        parts = [
            self.normalizer.normalize(k, observation.get(k).float()).reshape(b, t, -1)
            for k in self.observation.state
        ]
        for camera, encoder in self.rgb_encoders.items():
            images = observation.get((RGB, camera))
            if images.shape[1] != t:  # windows made with image_history=False: newest only
                raise ValueError(
                    f"('observation', 'rgb', {camera!r}) must hold the {t} frames of the "
                    f"observation horizon, got {images.shape[1]}"
                )
            parts.append(encoder(images.flatten(0, 1)).reshape(b, t, -1))
        return torch.cat(parts, dim=-1).flatten(1)

    def padded(self, chunk: torch.Tensor) -> torch.Tensor:
        """``[B, m, D]`` -> ``[B, horizon, D]``, the last keyframe repeated (as Diffusion
        Policy's sequence sampler pads past an episode's end)."""
        extra = self.config.horizon - chunk.shape[1]
        if extra == 0:
            return chunk
        return torch.cat([chunk, chunk[:, -1:].expand(-1, extra, -1)], dim=1)

    # -- training --------------------------------------------------------------------------
    def losses(
        self,
        batch: TensorDictBase,
        generator: torch.Generator | None = None,
        reduction: str = "mean",
    ) -> dict:
        """``diffusion_mse``: the MSE of the predicted noise (or clean chunk) over the whole
        padded horizon, as Diffusion Policy trains (no mask); ``reduction`` as `KStarDiffuser`'s."""
        c = self.config
        action = checked_action(batch, reduction, c.chunk, self.codec.env_dim)
        clean = self.padded(self.codec.encode(action.float()))
        noisy, noise, step = self.diffusion.add_noise(clean, generator)
        predicted = self.unet(noisy, step, self.global_condition(batch.get(OBSERVATION)))
        squared = (predicted - self.diffusion.target(clean, noise)).square()
        per_sample = squared.mean((1, 2))
        mse = {"mean": per_sample.mean(), "sum": per_sample.sum(), "none": per_sample}[reduction]
        return {"diffusion_mse": mse}

    # -- acting ----------------------------------------------------------------------------
    @torch.inference_mode()
    def sample(
        self,
        observation: TensorDictBase,
        steps: int | None = None,
        sampler: str | None = None,
        generator: torch.Generator | list[torch.Generator] | None = None,
        compiled: bool = False,
    ) -> tuple[torch.Tensor, None]:
        """-> (env keyframe actions ``[B, m, 8 * arms]``, None: no joint prediction).
        ``compiled`` is accepted for the actor's sake and does nothing here."""
        c = self.config
        kind, steps = sampler or c.sampler, steps or c.inference_steps
        cond = self.global_condition(observation)
        timesteps = self.diffusion.timesteps(kind, steps).to(cond.device)
        shape = (cond.shape[0], c.horizon, self.codec.model_dim)
        chunk = self.diffusion.sample(
            lambda x, k: self.unet(x, timesteps[k], cond),
            shape,
            kind,
            steps,
            generator,
            cond.device,
        )
        return self.codec.decode(chunk[:, : c.chunk]), None


class DiffusionPolicyLoss(LossModule):
    """Diffusion Policy's loss: the MSE of the predicted noise on the (padded) keyframe chunk.

    Returns ``loss_diffusion`` (to train) and ``diffusion_mse``, and, so that the training loop
    logs every policy alike, ``loss_kinematic`` and ``joint_mse`` as zeros (no such term).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from kstar_rl.modules.baselines import DiffusionPolicy, DiffusionPolicyConfig
        >>> from kstar_rl.modules.baselines import DiffusionPolicyLoss
        >>> model = DiffusionPolicy(DiffusionPolicyConfig.cpu())
        >>> B, T, m = 4, 2, 2
        >>> pose = torch.tensor([0.3, 0.3, 1.0, 0.0, 1.0, 0.0, 0.0])
        >>> batch = TensorDict({
        ...     "observation": TensorDict({
        ...         "gripper": torch.ones(B, T, 2), "tcp_pose": pose.expand(B, T, 2, 7),
        ...         "object_state": pose.expand(B, T, 1, 7),
        ...     }, batch_size=[B]),
        ...     "action": torch.cat([pose, torch.ones(1)]).repeat(2).expand(B, m, 16),
        ... }, batch_size=[B])
        >>> DiffusionPolicyLoss(model)(batch)["loss_diffusion"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            observation: the observation sub-tensordict (``[B, T, ...]`` entries).
            action: the target keyframe chunk ``[B, m, 8 * arms]`` (env units).
        """

        observation: NestedKey = OBSERVATION
        action: NestedKey = ACTION
        action_is_pad: NestedKey = ACTION_IS_PAD  # read by no term: Diffusion Policy masks none

    default_keys = _AcceptedKeys

    def __init__(self, model: DiffusionPolicy, reduction: str = "mean"):
        super().__init__()
        self.out_keys = ["loss_diffusion", "loss_kinematic", "diffusion_mse", "joint_mse"]
        self.model = model
        if reduction not in REDUCTIONS:
            raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}")
        self.reduction = reduction

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self):
        return [self.tensor_keys.observation, self.tensor_keys.action]

    def forward(self, tensordict: TensorDictBase, generator: torch.Generator | None = None):
        keys = self.tensor_keys
        batch = TensorDict(
            {OBSERVATION: tensordict.get(keys.observation), ACTION: tensordict.get(keys.action)},
            batch_size=tensordict.batch_size[:1],
        )
        mse = self.model.losses(batch, generator, self.reduction)["diffusion_mse"]
        zero = torch.zeros_like(mse)
        return TensorDict(
            {
                "loss_diffusion": mse,
                "loss_kinematic": zero,
                "diffusion_mse": mse.detach(),
                "joint_mse": zero,
            },
            batch_size=[],
        )
