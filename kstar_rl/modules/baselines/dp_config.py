"""`DiffusionPolicyConfig`: the Diffusion Policy baseline's settings (Chi et al., RSS 2023).

Defaults are Diffusion Policy's CNN image policy (real-stanford/diffusion_policy,
``train_diffusion_unet_hybrid_workspace.yaml``, and LeRobot's ``DiffusionConfig``): observation
horizon 2, a ResNet-18 per camera with GroupNorm and a 32-keypoint spatial softmax on 90% random
crops, a ``ConditionalUnet1D`` (down dims 512/1024/2048, kernel 5, 8 groups, FiLM scale and
bias from the observation), DDPM with 100 training steps on the squared-cosine schedule, noise
prediction, 100 inference steps. What it predicts is the library's end-effector keyframe chunk
(``chunk`` keyframes, padded to the U-Net's horizon), the paper's DP-EE. Presets mirror
KStar's: `paper()`, `image_cpu()` (the same two 64 px cameras, RGB only) and `cpu()` (low-dim
with object poses); the CPU presets narrow the networks and use KStar's CPU diffusion regime
(clean-chunk prediction, 10 DDIM steps)
(docs/policy.md, "Diffusion Policy baseline", says where this departs).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

from kstar_rl.envs.cameras import zoom_pairs
from kstar_rl.keys import GRIPPER, OBJECT_STATE, TCP_POSE
from kstar_rl.modules.config import (
    OBSERVATION_MODES,
    PAPER_CAMERAS,
    PREDICTION_TYPES,
    check_policy_config,
    config_as_dict,
    config_from_values,
)
from kstar_rl.modules.diffusion import SCHEDULERS
from kstar_rl.observation import PolicyObservation


@dataclass(frozen=True)
class DPVisionConfig:
    """Diffusion Policy's image encoder: one ResNet-18 per camera (``width`` channels in its
    first stage; 64 is ResNet-18's), GroupNorm in place of BatchNorm (channels / 16 groups),
    the global pool replaced by a spatial softmax over ``keypoints`` maps and a linear layer to
    ``feature_dim``; random crops of ``crop_ratio`` of each side while training, the centre crop
    when acting."""

    cameras: tuple[str, ...] = PAPER_CAMERAS
    image_size: int = 256
    zoom: tuple[tuple[str, float], ...] = ()  # centre crops of the cameras (`CameraConfig.zoom`)
    width: int = 64
    keypoints: int = 32
    feature_dim: int = 64
    crop_ratio: float = 0.9  # Diffusion Policy crops 76 of 84 pixels

    def __post_init__(self):
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "zoom", zoom_pairs(self.zoom))
        if self.width < 16 or self.width % 16:
            raise ValueError(f"vision.width must be a multiple of 16 (GroupNorm), got {self.width}")
        if not 0.0 < self.crop_ratio <= 1.0:
            raise ValueError(f"vision.crop_ratio must be in (0, 1], got {self.crop_ratio}")
        if self.keypoints < 1 or self.feature_dim < 1:
            raise ValueError(
                f"vision.keypoints and vision.feature_dim must be >= 1, got {self.keypoints}, "
                f"{self.feature_dim}"
            )


@dataclass(frozen=True)
class DiffusionPolicyConfig:
    policy_name: ClassVar[str] = "dp"  # its name in `kstar_rl.modules.policies.POLICIES`

    robot: str = "panda"
    observation_mode: str = "image"
    history: int = 1  # Diffusion Policy's observation horizon of 2 frames (keyframes here)
    chunk: int = 2  # end-effector keyframes predicted, as KStar predicts them
    # the U-Net's shortest sequence: the chunk is padded to it (and to a multiple of the U-Net's
    # downsampling, 4 for three levels, the only padding it needs); 16 is Diffusion Policy's
    # horizon of dense actions, 8x the compute for a 2-keyframe chunk
    min_horizon: int = 0
    n_objects: int = 1
    object_poses: bool = False  # privileged object poses (low-dim mode)
    normalize_min_span: float = 0.05  # as KStar's normaliser (MinMaxNormalize)
    vision: DPVisionConfig = field(default_factory=DPVisionConfig)
    down_dims: tuple[int, ...] = (512, 1024, 2048)  # the image workspace's (low-dim: 256/512/1024)
    kernel_size: int = 5
    n_groups: int = 8
    step_embedding: int = 128  # diffusion_step_embed_dim
    train_steps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    prediction_type: str = "epsilon"
    sampler: str = "ddpm"
    inference_steps: int = 100

    def __post_init__(self):
        object.__setattr__(self, "down_dims", tuple(int(d) for d in self.down_dims))
        check_policy_config(
            self,
            observation_mode=OBSERVATION_MODES,
            sampler=SCHEDULERS.keys(),
            prediction_type=PREDICTION_TYPES,
        )
        if not self.down_dims or any(
            d < self.n_groups or d % self.n_groups for d in self.down_dims
        ):
            raise ValueError(
                f"down_dims must be multiples of n_groups={self.n_groups}, got {self.down_dims}"
            )
        if not 1 <= self.inference_steps <= self.train_steps:
            raise ValueError(
                f"inference_steps must be in [1, {self.train_steps}], got {self.inference_steps}"
            )
        if self.observation_mode == "low_dim" and not self.object_poses:
            raise ValueError(
                "a low-dim Diffusion Policy observes the objects through their poses: "
                "object_poses must be on"
            )

    # what the rest of the library asks of a policy config
    use_language = False
    use_graph = False
    use_kinematics = False
    image_history = True  # the image encoder reads every frame of the observation horizon

    def to_dict(self) -> dict:
        """JSON-ready values, with the policy's name (``"policy": "dp"``)."""
        return config_as_dict(self)

    @classmethod
    def from_dict(cls, values: dict, strict: bool = False) -> DiffusionPolicyConfig:
        """The config of `to_dict`'s form (`config_from_values`)."""
        return config_from_values(cls, DPVisionConfig, values, strict)

    def replace(self, **changes) -> DiffusionPolicyConfig:
        return dataclasses.replace(self, **changes)

    @property
    def timesteps(self) -> int:
        return self.history + 1

    @property
    def horizon(self) -> int:
        """The U-Net's sequence length: ``min_horizon`` or the chunk if longer, rounded up to
        a multiple of its downsampling (2 per level below the top)."""
        factor = 2 ** (len(self.down_dims) - 1)
        return -(-max(self.chunk, self.min_horizon) // factor) * factor

    @property
    def inert(self) -> frozenset[str]:
        return frozenset({"vision"} if self.observation_mode == "low_dim" else ())

    @property
    def observation(self) -> PolicyObservation:
        """The end-effector poses and grippers (Diffusion Policy's low-dim input), the objects'
        poses when given, and in image mode the cameras' RGB; never a joint angle."""
        state = (GRIPPER, TCP_POSE, *((OBJECT_STATE,) if self.object_poses else ()))
        image = self.observation_mode == "image"
        v = self.vision
        return PolicyObservation(
            state=state,
            joints=False,
            cameras=v.cameras if image else (),
            image_size=v.image_size if image else 0,
            rgb=True,
            zoom=v.zoom if image else (),
        )

    @classmethod
    def paper(cls, **changes) -> DiffusionPolicyConfig:
        """Diffusion Policy's own sizes on the paper's six 256 px cameras."""
        return cls(**changes)

    @classmethod
    def image_cpu(cls, **changes) -> DiffusionPolicyConfig:
        """KStar's `image_cpu` views (front and overhead, 64 px; RGB only, as Diffusion Policy
        reads them) with a quarter-width ResNet-18 and `CPU_SCALE`'s U-Net and regime."""
        base = dict(
            observation_mode="image",
            vision=DPVisionConfig(cameras=("front", "overhead"), image_size=64, width=16),
            **CPU_SCALE,
        )
        return cls(**{**base, **changes})

    @classmethod
    def cpu(cls, **changes) -> DiffusionPolicyConfig:
        """Low-dim with object poses (Diffusion Policy's low-dim setting) at CPU scale."""
        base = dict(observation_mode="low_dim", object_poses=True, **CPU_SCALE)
        return cls(**{**base, **changes})


# the narrower U-Net and the diffusion regime of both CPU presets: KStar's CPU presets' own
# (clean-chunk prediction, 10 DDIM steps), so that at CPU training lengths the two policies are
# compared in one regime; the paper preset keeps Diffusion Policy's noise prediction and DDPM
CPU_SCALE = dict(
    down_dims=(64, 128, 256),
    step_embedding=64,
    prediction_type="sample",
    sampler="ddim",
    inference_steps=10,
)
