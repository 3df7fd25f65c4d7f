"""`KStarConfig`: every setting of the policy, with the paper's values as defaults.

Tables B (backbone), C (graph encoder) and D (training) of the supplement; the method's
decisions in ../shared/paper/method.md. `KStarConfig.cpu()` is the CPU-scale preset
(low-dimensional observations, smaller widths, 10 DDIM steps); `dp_ee()` switches the graph and
the kinematic module off (the DP-EE baseline is the same code).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from kstar_rl.envs.scene import CAMERAS

PAPER_CAMERAS = CAMERAS  # the paper's six views, as the scene names them
OBSERVATION_MODES = ("low_dim", "image")
GRAPH_ENCODERS = ("gcn", "gat", "sage")
SAMPLERS = ("ddpm", "ddim")
PREDICTION_TYPES = ("epsilon", "sample")


@dataclass(frozen=True)
class VisionConfig:
    """ViT trained from scratch over multi-view RGB-D (Table B, vision column)."""

    cameras: tuple[str, ...] = PAPER_CAMERAS
    image_size: int = 256
    patch_size: int = 16
    hidden: int = 64
    layers: int = 6
    heads: int = 8
    mlp: int = 64
    dropout: float = 0.1
    activation: str = "leaky_relu"
    use_depth: bool = True
    use_points: bool = True  # world-frame xyz as three more input channels


@dataclass(frozen=True)
class KStarConfig:
    robot: str = "panda"
    observation_mode: str = "image"
    history: int = 2  # n: previous keyframe observations
    chunk: int = 2  # m: future keyframe actions predicted
    n_objects: int = 1  # object poses in the low-dim observation
    # observation ranges narrower than this are widened (MinMaxNormalize): a feature the
    # demonstrations hold nearly still must not be magnified into the network's input
    normalize_min_span: float = 0.05
    # switches (the ablations and the DP-EE baseline)
    use_graph: bool = True
    use_kinematics: bool = True
    use_language: bool = True
    # encoders
    vision: VisionConfig = field(default_factory=VisionConfig)
    text_model: str = "openai/clip-vit-base-patch32"  # a hub name or a local directory
    text_dim: int = 512
    state_hidden: int = 256
    fusion_hidden: int = 256  # the upsampled visual feature width
    film_layers: int = 3
    graph_encoder: str = "gcn"
    graph_layers: int = 4
    graph_hidden: int = 128
    inter_arm_edges: bool = False
    joint_head_hidden: int = 256
    # denoiser (FiLM-conditioned residual MLP over the chunk: docs/policy.md)
    denoiser_hidden: int = 512
    denoiser_blocks: int = 4
    step_embedding: int = 128
    # diffusion
    train_steps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    sampler: str = "ddpm"
    prediction_type: str = "epsilon"  # what the denoiser predicts: the noise, or the clean chunk
    inference_steps: int = 1  # the supplement's reverse steps; any number works
    # loss and training (Table D)
    loss_lambda: float = 0.9
    ema_decay: float = 0.999
    batch_size: int = 64
    lr: float = 2e-4
    weight_decay: float = 1e-6
    warmup_steps: int = 5000
    train_steps_total: int = 150_000

    def __post_init__(self):
        checks = [
            (self.observation_mode in OBSERVATION_MODES, "observation_mode", OBSERVATION_MODES),
            (self.graph_encoder in GRAPH_ENCODERS, "graph_encoder", GRAPH_ENCODERS),
            (self.sampler in SAMPLERS, "sampler", SAMPLERS),
            (self.prediction_type in PREDICTION_TYPES, "prediction_type", PREDICTION_TYPES),
        ]
        for ok, name, allowed in checks:
            if not ok:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.history < 0 or self.chunk < 1:
            raise ValueError(
                f"history must be >= 0 and chunk >= 1, got {self.history}, {self.chunk}"
            )
        if not 0.0 <= self.loss_lambda <= 1.0:
            raise ValueError(f"loss_lambda must be in [0, 1], got {self.loss_lambda}")
        if self.inference_steps < 1 or self.inference_steps > self.train_steps:
            raise ValueError(
                f"inference_steps must be in [1, {self.train_steps}], got {self.inference_steps}"
            )

    def replace(self, **changes) -> KStarConfig:
        return dataclasses.replace(self, **changes)

    @classmethod
    def paper(cls, **changes) -> KStarConfig:
        """The paper's configuration (image mode, six cameras at 256 px, language on)."""
        return cls(**changes)

    @classmethod
    def cpu(cls, **changes) -> KStarConfig:
        """CPU scale: low-dim observations, single task (no language), 10 DDIM steps, and the
        denoiser predicting the clean chunk."""
        base = dict(
            observation_mode="low_dim",
            use_language=False,
            vision=VisionConfig(cameras=("front",), image_size=64, layers=2),
            state_hidden=256,
            fusion_hidden=256,
            graph_hidden=64,
            graph_layers=4,
            joint_head_hidden=256,
            denoiser_hidden=256,
            denoiser_blocks=3,
            step_embedding=64,
            sampler="ddim",
            inference_steps=10,
            # clean-chunk prediction: at CPU training lengths (3k steps) it places keyframes to
            # 0.4 cm where noise prediction is at 1.1-1.9 cm (docs/results.md)
            prediction_type="sample",
            warmup_steps=500,
            train_steps_total=20_000,
        )
        return cls(**{**base, **changes})

    def dp_ee(self) -> KStarConfig:
        """Diffusion Policy on end-effector keyframes: no graph, no kinematic module."""
        return self.replace(use_graph=False, use_kinematics=False)

    @property
    def timesteps(self) -> int:
        return self.history + 1
