"""`KStarConfig`: every setting of the policy network, with the paper's values as defaults.

Tables B (backbone) and C (graph encoder) of the supplement and the method's decisions
(docs/policy.md). Presets: `paper()` (image mode, six cameras at 256 px, language),
`image_cpu()` (two cameras at 64 px RGB-D, sized for a 2-core machine) and `cpu()` (low-dim
observations with object poses). `dp_ee()` is the paper's baseline: Diffusion Policy on
end-effector keyframes (no graph, no kinematic module, no joint angles at all);
`without_graph_and_kinematics()` is the component ablation (KStar's network with those two
parts off, its state encoder still reading the joints in low-dim mode).
The training values of each preset (Table D for the paper) live with the training settings
(`kstar_rl.training.PRESETS`), not here. `KStarConfig.observation` is what the policy reads.
`to_dict` / `from_dict` are its JSON form, as checkpoints and pretrained folders keep it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

from kstar_rl.envs.cameras import zoom_pairs
from kstar_rl.envs.scene import CAMERAS
from kstar_rl.keys import GRIPPER, JOINT_POS, OBJECT_STATE, TCP_POSE
from kstar_rl.modules.diffusion import SCHEDULERS
from kstar_rl.modules.graph_encoder import CONVOLUTIONS
from kstar_rl.observation import PolicyObservation

PAPER_CAMERAS = CAMERAS  # the paper's six views, as the scene names them
OBSERVATION_MODES = ("low_dim", "image")
VISION_ENCODERS = ("vit", "keypoints")
# the registries themselves (live: `register_graph_convolution` adds to CONVOLUTIONS)
GRAPH_ENCODERS = CONVOLUTIONS.keys()
SAMPLERS = SCHEDULERS.keys()
PREDICTION_TYPES = ("epsilon", "sample")


# the widths and the sampling of both CPU presets; clean-chunk prediction because at CPU
# training lengths (3k steps) it places keyframes to 0.4 cm where noise prediction is at
# 1.1-1.9 cm (docs/results.md)
CPU_SCALE = dict(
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
    prediction_type="sample",
)


def check_policy_config(config, **choices) -> None:
    """Refuse a policy config whose named fields are not among their ``choices``, or whose
    history or chunk is out of range (every policy config checks these alike)."""
    for name, allowed in choices.items():
        if getattr(config, name) not in allowed:
            raise ValueError(
                f"{name} must be one of {sorted(allowed)}, got {getattr(config, name)!r}"
            )
    if config.history < 0 or config.chunk < 1:
        raise ValueError(
            f"history must be >= 0 and chunk >= 1, got {config.history}, {config.chunk}"
        )


def config_as_dict(config) -> dict:
    """JSON-ready values of a policy config (KStar's or a baseline's), with its policy's name
    (``"policy"``) so that a reader knows which config class to build."""
    out = dataclasses.asdict(config)
    out["vision"]["cameras"] = list(out["vision"]["cameras"])
    out["vision"]["zoom"] = dict(out["vision"]["zoom"])
    out["policy"] = type(config).policy_name
    return out


def config_from_values(config_class: type, vision_class: type, values: dict, strict: bool):
    """``config_class`` from its JSON form (`config_as_dict`); fields it predates take their
    defaults and keys it no longer has are dropped (training values once kept in the model
    config). ``strict``: such a key is refused by name instead (a hand-edited typo); a form
    naming another policy is always refused."""
    values = dict(values)
    name = values.pop("policy", config_class.policy_name)
    if name != config_class.policy_name:
        raise ValueError(
            f"the config is policy {name!r}'s, not {config_class.policy_name!r} "
            f"({config_class.__name__})"
        )
    vision = dict(values.pop("vision"))
    vision["cameras"] = tuple(vision["cameras"])
    known = {f.name for f in dataclasses.fields(config_class)}
    known_vision = {f.name for f in dataclasses.fields(vision_class)}
    unknown = sorted(set(values) - known) + sorted(
        f"vision.{k}" for k in set(vision) - known_vision
    )
    if strict and unknown:
        raise ValueError(
            f"the {config_class.__name__} holds no {', '.join(map(repr, unknown))}; its fields "
            f"are {sorted(known)}"
        )
    vision = {k: v for k, v in vision.items() if k in known_vision}
    return config_class(
        vision=vision_class(**vision), **{k: v for k, v in values.items() if k in known}
    )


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
    # depth beyond this many metres enters as this value; None: raw metres. The renderer
    # gives empty background its far plane (83 m in gym-aloha's views, 111 m in the Panda
    # scene's front view), which otherwise dwarfs every other input channel
    max_depth: float | None = None
    # {camera: factor}: that camera's centre crop of 1/factor of its field, rendered at
    # image_size (kstar_rl/envs/cameras.py); stored as sorted (camera, factor) pairs
    zoom: tuple[tuple[str, float], ...] = ()
    # random shift (pad by this many pixels, crop back at a random offset) while training,
    # the augmentation of image diffusion policies; 0: none
    shift: int = 0
    # "vit" (the paper's: mean of the ViT's tokens) or "keypoints" (a CNN whose feature maps
    # become image positions by a spatial softmax, kstar_rl/modules/keypoints.py); the ViT's
    # fields above (patch_size, layers, heads, mlp, dropout) do not apply to "keypoints"
    encoder: str = "vit"
    keypoints: int = 32  # spatial-softmax points per camera
    keypoint_channels: int = 32  # width of the keypoint CNN's convolutions

    def __post_init__(self):
        object.__setattr__(self, "zoom", zoom_pairs(self.zoom))
        if self.encoder not in VISION_ENCODERS:
            raise ValueError(
                f"vision.encoder must be one of {list(VISION_ENCODERS)}, got {self.encoder!r}"
            )
        if self.max_depth is not None and not self.max_depth > 0:
            raise ValueError(f"vision.max_depth must be > 0 metres or None, got {self.max_depth}")
        if self.keypoints < 1 or self.keypoint_channels < 1:
            raise ValueError(
                f"vision.keypoints and vision.keypoint_channels must be >= 1, got "
                f"{self.keypoints}, {self.keypoint_channels}"
            )


@dataclass(frozen=True)
class KStarConfig:
    policy_name: ClassVar[str] = "kstar"  # its name in `kstar_rl.modules.policies.POLICIES`

    robot: str = "panda"
    observation_mode: str = "image"
    history: int = 2  # n: previous keyframe observations
    chunk: int = 2  # m: future keyframe actions predicted
    n_objects: int = 1  # object poses in the observation, when object_poses is on
    # privileged state: the objects' poses (from the simulator) as an input; off in every
    # image preset (the policy sees the objects only through its cameras)
    object_poses: bool = False
    # low-dim mode: the joint angles are a state-encoder input (image mode never feeds them to
    # its state encoder; the graph and the joint head read them whenever they are on)
    joint_state: bool = True
    # the TCP-pose history is a state-encoder input; False: the robot's state reaches the
    # policy only through the graph (and the gripper openings), the supplement's backbone
    # (vision + language) read literally
    tcp_state: bool = True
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
    # loss (Table D; the optimiser's values are training settings)
    loss_lambda: float = 0.9

    def __post_init__(self):
        check_policy_config(
            self,
            observation_mode=OBSERVATION_MODES,
            graph_encoder=GRAPH_ENCODERS,
            sampler=SAMPLERS,
            prediction_type=PREDICTION_TYPES,
        )
        if not 0.0 <= self.loss_lambda <= 1.0:
            raise ValueError(f"loss_lambda must be in [0, 1], got {self.loss_lambda}")
        if not self.tcp_state and not self.use_graph:
            raise ValueError(
                "tcp_state=False leaves the robot's state to the graph: use_graph must be on"
            )
        if self.vision.shift < 0:
            raise ValueError(f"vision.shift must be >= 0 pixels, got {self.vision.shift}")
        if self.inference_steps < 1 or self.inference_steps > self.train_steps:
            raise ValueError(
                f"inference_steps must be in [1, {self.train_steps}], got {self.inference_steps}"
            )

    def to_dict(self) -> dict:
        """JSON-ready values, with the policy's name (``"policy": "kstar"``)."""
        return config_as_dict(self)

    @classmethod
    def from_dict(cls, values: dict, strict: bool = False) -> KStarConfig:
        """The config of `to_dict`'s form (`config_from_values`: older forms read with the
        defaults of what they predate). Low-dim policies saved before ``object_poses`` existed
        did read the object poses."""
        values = dict(values)
        values.setdefault("object_poses", values.get("observation_mode") == "low_dim")
        return config_from_values(cls, VisionConfig, values, strict)

    def replace(self, **changes) -> KStarConfig:
        return dataclasses.replace(self, **changes)

    @classmethod
    def paper(cls, **changes) -> KStarConfig:
        """The paper's configuration (image mode, six cameras at 256 px, language on)."""
        return cls(**changes)

    @classmethod
    def cpu(cls, **changes) -> KStarConfig:
        """CPU scale: low-dim observations with object poses, single task (no language),
        10 DDIM steps, and the denoiser predicting the clean chunk."""
        base = dict(
            CPU_SCALE,
            observation_mode="low_dim",
            object_poses=True,
            use_language=False,
            vision=VisionConfig(cameras=("front",), image_size=64, layers=2),
        )
        return cls(**{**base, **changes})

    @classmethod
    def image_cpu(cls, **changes) -> KStarConfig:
        """The paper's image setting at a size a 2-core machine trains: front and overhead
        cameras at 64 px RGB-D (no point channels), no object poses, a 3-layer ViT over
        8-pixel patches with random-shift augmentation, language off (single task; switch it
        on for multi-task training), and `cpu()`'s widths and sampler."""
        base = dict(
            CPU_SCALE,
            state_hidden=128,  # two numbers per gripper and seven per TCP pose, no joints
            observation_mode="image",
            object_poses=False,
            use_language=False,
            vision=VisionConfig(
                cameras=("front", "overhead"),
                image_size=64,
                patch_size=8,
                hidden=64,
                layers=3,
                heads=4,
                mlp=128,
                use_depth=True,
                use_points=False,
                shift=4,
            ),
        )
        return cls(**{**base, **changes})

    def dp_ee(self) -> KStarConfig:
        """The paper's DP-EE: Diffusion Policy on end-effector keyframes. It observes the images
        (or, in low-dim mode, what the config gives beside the joints: object poses), both
        end-effector poses and the gripper states, and never a joint angle: no graph, no
        kinematic module, no joints in the state. The joint structure is what KStar adds."""
        return self.replace(use_graph=False, use_kinematics=False, joint_state=False)

    def graph_state(self) -> KStarConfig:
        """KStar as the supplement's backbone reads it: the robot state only through the graph
        (and the grippers), no TCP-pose history in the state encoder."""
        return self.replace(tcp_state=False)

    def without_graph_and_kinematics(self) -> KStarConfig:
        """The component ablation: KStar's network with the graph and the kinematic module
        off; in low-dim mode its state encoder still reads the joint angles."""
        return self.replace(use_graph=False, use_kinematics=False)

    @property
    def inert(self) -> frozenset[str]:
        """Fields this configuration never reads: changing one changes neither the network nor
        what it observes (image mode feeds no joint angle to its state encoder, low-dim mode
        builds no vision encoder, the graph's and the joint head's widths act only while they
        are on). `kstar_rl.experiments.suites.run_identity` leaves them out of a cell's
        identity, so two names for one policy train once."""
        inert = {"vision"} if self.observation_mode == "low_dim" else {"joint_state"}
        if not self.use_graph:
            inert |= {"graph_encoder", "graph_layers", "graph_hidden", "inter_arm_edges"}
        if not self.use_kinematics:
            inert.add("joint_head_hidden")
        return frozenset(inert)

    @property
    def timesteps(self) -> int:
        return self.history + 1

    @property
    def image_history(self) -> bool:
        """Whether the vision encoder reads every frame of the history (no: the newest)."""
        return False

    @property
    def observation(self) -> PolicyObservation:
        """What this policy reads: low-dim mode the joints, grippers and TCP poses; image mode
        the grippers and TCP poses plus the configured cameras; either with the objects' poses
        only when ``object_poses`` is on, the joints whenever the graph or the kinematic module
        needs them, and the instruction's feature with language on."""
        state = [GRIPPER, TCP_POSE] if self.tcp_state else [GRIPPER]
        if self.observation_mode == "low_dim" and self.joint_state:
            state.insert(0, JOINT_POS)
        if self.object_poses:
            state.append(OBJECT_STATE)
        image = self.observation_mode == "image"
        v = self.vision
        return PolicyObservation(
            state=tuple(state),
            joints=self.use_graph or self.use_kinematics,
            cameras=v.cameras if image else (),
            image_size=v.image_size if image else 0,
            rgb=True,
            depth=image and v.use_depth,
            points=image and v.use_points,
            zoom=v.zoom if image else (),
            instruction=self.use_language,
        )
