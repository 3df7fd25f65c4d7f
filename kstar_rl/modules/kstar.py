"""`KStarDiffuser`: the whole policy network (method §2–§5) as one `nn.Module`.

Data flow for a batch of observations ``[B, T = history + 1, ...]`` (raw units):

    low-dim keys --min-max--> StateEncoder --+                      (image mode: + ViT of the
    text feature (frozen CLIP, cached) ------+--> FiLM fusion: H_B     newest RGB-D views)
    joint_pos --FK--> graph nodes --GCN--> H_G
    [H_B, H_G] --joint head--> q_hat [B, m, J] --FK--> H_R (TCP poses, normalised + 6-D)
    noisy chunk, step, [H_B, H_G, H_R] --denoiser--> noise  -> DDPM / DDIM sampling
    chunk [B, m, 10 * arms] --ActionCodec--> env keyframe actions [B, m, 8 * arms]

Switches: ``use_graph`` drops H_G, ``use_kinematics`` drops the joint head and H_R (and
``loss_kinematic``), ``use_language`` drops the text FiLM. DP-EE is both first switches off.
What the network reads is ``config.observation`` (`kstar_rl.observation.PolicyObservation`).
The module follows ``.to(device)`` everywhere, the forward kinematics included.
"""

from __future__ import annotations

import functools
import weakref
from typing import NamedTuple

import numpy as np
import torch
from diffusers.utils.torch_utils import randn_tensor
from tensordict import TensorDictBase
from torch import nn

from kstar_rl.keys import (
    ACTION,
    ACTION_IS_PAD,
    DEPTH,
    GRAPH_NODES,
    GRIPPER,
    JOINT_POS,
    OBJECT_STATE,
    OBSERVATION,
    POINTS,
    RGB,
    TARGET_JOINT_POS,
    TCP_POSE,
    TEXT_FEATURES,
)
from kstar_rl.modules.action_codec import ActionCodec
from kstar_rl.modules.config import KStarConfig
from kstar_rl.modules.denoiser import ChunkDenoiser
from kstar_rl.modules.diffusion import ChunkDiffusion, ddim_chain
from kstar_rl.modules.fusion import FiLMFusion
from kstar_rl.modules.graph_encoder import GraphEncoder
from kstar_rl.modules.kinematic_head import KinematicHead
from kstar_rl.modules.pretrained import PretrainedPolicy
from kstar_rl.modules.state import StateEncoder
from kstar_rl.modules.text import TextEncoder
from kstar_rl.modules.vision import vision_encoder
from kstar_rl.robots import make_robot
from kstar_rl.transforms import MinMaxNormalize, RobotGraphFeatures

POSE_DIM = 7  # position + (w, x, y, z)


class Conditioning(NamedTuple):
    features: torch.Tensor  # [B, C]: [H_B, H_G, H_R] as switched on
    joints: torch.Tensor | None  # [B, m, n_joints] predicted joint angles (kinematics on)


def default_bounds(robot, n_objects: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Observation bounds without dataset statistics: limits and the robot's workspace."""
    low, high = np.asarray(robot.workspace, dtype=np.float64)
    arms = len(robot.arm_names)

    def pose(count: int) -> tuple[np.ndarray, np.ndarray]:
        lo = np.tile(np.concatenate([low, -np.ones(4)]), (count, 1))
        hi = np.tile(np.concatenate([high, np.ones(4)]), (count, 1))
        return lo, hi

    return {
        JOINT_POS: (robot.joint_limits[:, 0], robot.joint_limits[:, 1]),
        GRIPPER: (np.zeros(arms), np.ones(arms)),
        TCP_POSE: pose(arms),
        OBJECT_STATE: pose(n_objects),
    }


def action_position_bounds(tcp_bounds, statistics: dict | None) -> tuple[torch.Tensor, ...]:
    """``[arms, 3]`` position bounds of the action codec: the TCP positions observed and, when
    the statistics have them, the commanded keyframe positions (per-frame ``action``).

    Commands lie outside the reached poses where contact stops the hand (push_box's strokes
    reach up to 8 cm past where the hand ends up); bounds from the reached poses alone would
    clip those targets at sampling, which keeps samples in [-1, 1].
    """
    low, high = (torch.as_tensor(b, dtype=torch.float32)[:, :3] for b in tcp_bounds)
    if statistics and ACTION in statistics:
        arms = low.shape[0]
        stats = statistics[ACTION]
        command_low, command_high = (
            torch.as_tensor(stats[n], dtype=torch.float32).reshape(arms, -1)[:, :3]
            for n in ("min", "max")
        )
        low, high = torch.minimum(low, command_low), torch.maximum(high, command_high)
    return low, high


REDUCTIONS = ("mean", "sum", "none")


def check_low_dim(
    observation: TensorDictBase, keys, frame_shapes: dict, config, robot_name: str
) -> None:
    """Raise naming the key when one of ``keys`` of a ``[B]`` observation is missing, is not
    ``[B, history + 1, *frame_shapes[key]]`` or holds NaN or inf."""
    if not isinstance(observation, TensorDictBase) or observation.batch_dims != 1:
        raise ValueError("the observation must be a TensorDict with one batch dim [B]")
    for key in keys:
        if key not in observation.keys():
            raise KeyError(f"the batch has no ('observation', {key!r})")
        value = observation.get(key)
        expected = (config.timesteps, *frame_shapes[key])
        if tuple(value.shape[1:]) != expected:
            raise ValueError(
                f"('observation', {key!r}) must be [B, {', '.join(map(str, expected))}] "
                f"for {robot_name} with history {config.history}, got {list(value.shape)}"
            )
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise ValueError(f"('observation', {key!r}) holds NaN or inf")


def checked_action(batch: TensorDictBase, reduction: str, chunk: int, env_dim: int) -> torch.Tensor:
    """A training batch's ``action`` ``[B, chunk, env_dim]``, after checking the reduction, the
    batch's keys and the action's shape and values (each error names what is wrong)."""
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}")
    for key in (OBSERVATION, ACTION):
        if key not in batch.keys():
            raise KeyError(f"the batch has no {key!r}")
    action = batch.get(ACTION)
    if tuple(action.shape[1:]) != (chunk, env_dim):
        raise ValueError(
            f"'action' must be [B, {chunk}, {env_dim}] (chunk x env keyframe), "
            f"got {list(action.shape)}"
        )
    if not torch.isfinite(action).all():
        raise ValueError("'action' holds NaN or inf")
    return action


def masked_mean(squared: torch.Tensor, valid: torch.Tensor, reduction: str) -> torch.Tensor:
    """Mean of ``squared [B, m, D]`` over the entries where ``valid [B, m, 1]`` is 1: over the
    whole batch ("mean"), or per sample ("none"; "sum" adds those)."""
    width = squared.shape[-1]
    if reduction == "mean":
        return (squared * valid).sum() / (valid.sum().clamp(min=1) * width)
    per_sample = (squared * valid).sum((1, 2)) / (valid.sum((1, 2)).clamp(min=1) * width)
    return per_sample if reduction == "none" else per_sample.sum()


class KStarDiffuser(nn.Module, PretrainedPolicy):
    """The KStar Diffuser network.

    Args:
        config: all settings (`KStarConfig`; ``KStarConfig.cpu()`` for CPU scale).
        statistics: `ZarrStorage.statistics()` of the training data (min/max per key); without
            them the joint limits and the robot's workspace bound the inputs.
        text_encoder: a `TextEncoder` (language on); loaded from ``config.text_model`` if None
            and ``instruction_cache`` is not given.
        instruction: the task instruction whose feature is used when a batch has none.
        instruction_cache: instruction -> feature computed before (a checkpoint's): with it no
            text model is loaded until an instruction outside it is asked for.

    ``save_pretrained`` / ``from_pretrained`` (`PretrainedPolicy`) share it as a folder.
    """

    config_class = KStarConfig

    def __init__(
        self,
        config: KStarConfig,
        statistics: dict | None = None,
        text_encoder: TextEncoder | None = None,
        instruction: str | None = None,
        instruction_cache: dict[str, torch.Tensor] | None = None,
    ):
        super().__init__()
        self.config = config
        self.robot = make_robot(config.robot)
        self.arms = len(self.robot.arm_names)
        self.statistics = dict(statistics or {})  # kept for `save_pretrained`
        self._build_normalization(statistics)
        # the construction order below fixes the parameter initialisation order (seeded runs)
        observation_dim = self._build_observation_encoders()
        self._build_language(text_encoder, instruction, instruction_cache)
        c = config
        self.fusion = FiLMFusion(
            observation_dim, c.fusion_hidden, c.film_layers, c.text_dim if c.use_language else None
        )
        condition_dim = self._build_joint_structure(self.fusion.out_dim)
        self.denoiser = ChunkDenoiser(
            self.codec.model_dim,
            c.chunk,
            condition_dim,
            c.denoiser_hidden,
            c.denoiser_blocks,
            c.step_embedding,
        )
        self.diffusion = ChunkDiffusion(c.train_steps, c.beta_schedule, c.prediction_type)

    def _build_normalization(self, statistics: dict | None) -> None:
        """Input bounds (training statistics over the robot's defaults), the normaliser and the
        action codec; a statistic whose shape is not the robot's is refused here."""
        robot, c = self.robot, self.config
        bounds = default_bounds(robot, c.n_objects)
        for key in bounds:
            if statistics and key in statistics:
                bounds[key] = (statistics[key]["min"], statistics[key]["max"])
        self.frame_shapes = {
            JOINT_POS: (robot.n_joints,),
            GRIPPER: (self.arms,),
            TCP_POSE: (self.arms, POSE_DIM),
            OBJECT_STATE: (c.n_objects, POSE_DIM),
        }
        for key, (low, _) in bounds.items():
            if tuple(np.shape(low)) != self.frame_shapes[key]:
                raise ValueError(
                    f"statistics of {key!r} have shape {tuple(np.shape(low))}, the "
                    f"{robot.name} observation has {self.frame_shapes[key]}"
                )
        self.normalizer = MinMaxNormalize(bounds, min_span=c.normalize_min_span)
        self.codec = ActionCodec(*action_position_bounds(bounds[TCP_POSE], statistics))

    def _build_observation_encoders(self) -> int:
        """The state encoder and, in image mode, the vision encoder; returns their joint width."""
        c = self.config
        self.observation = c.observation
        frame_dims = {k: int(np.prod(self.frame_shapes[k])) for k in self.observation.state}
        self.state_encoder = StateEncoder(frame_dims, c.timesteps, c.state_hidden)
        observation_dim = self.state_encoder.out_dim
        self.vision = None
        if c.observation_mode == "image":
            self.vision = vision_encoder(c.vision, torch.as_tensor(self.robot.workspace))
            observation_dim += self.vision.out_dim
        return observation_dim

    def _build_language(
        self,
        text_encoder: TextEncoder | None,
        instruction: str | None,
        instruction_cache: dict[str, torch.Tensor] | None,
    ) -> None:
        """The instruction cache, the (frozen, unsaved) text encoder when needed, and the
        default instruction's feature."""
        c = self.config
        # kept out of the module tree: frozen, and only its cached features are saved
        object.__setattr__(self, "text_encoder", None)
        self.instruction_cache: dict[str, torch.Tensor] = {
            k: torch.as_tensor(v, dtype=torch.float32).reshape(c.text_dim)
            for k, v in (instruction_cache or {}).items()
        }
        if c.use_language and (text_encoder is not None or instruction_cache is None):
            self._attach_text_encoder(text_encoder)
        self.register_buffer("instruction_features", torch.zeros(c.text_dim))
        self.instruction = None
        if instruction is not None:
            self.set_instruction(instruction)

    def _build_joint_structure(self, feature_dim: int) -> int:
        """What KStar adds to a keyframe diffusion policy: the robot graph and its encoder, then
        the kinematic head; returns the width of the denoiser's condition."""
        c = self.config
        self.graph_features = self.graph_encoder = None
        if c.use_graph:
            self.graph_features = RobotGraphFeatures(
                self.robot, c.history, inter_arm_edges=c.inter_arm_edges
            )
            self.graph_encoder = GraphEncoder(
                self.graph_features.graph, c.graph_encoder, c.graph_layers, c.graph_hidden
            )
            feature_dim += self.graph_encoder.out_dim
        self.kinematic_head = None
        condition_dim = feature_dim
        if c.use_kinematics:
            self.kinematic_head = KinematicHead(
                self.robot, feature_dim, c.joint_head_hidden, c.chunk, self.codec
            )
            condition_dim += self.kinematic_head.pose_dim
        return condition_dim

    # -- language --------------------------------------------------------------------------
    def _attach_text_encoder(self, text_encoder: TextEncoder | None = None) -> TextEncoder:
        c = self.config
        text = text_encoder or TextEncoder.load(c.text_model)
        if text.out_dim != c.text_dim:
            raise ValueError(
                f"the text encoder gives {text.out_dim} features, config.text_dim is {c.text_dim}"
            )
        object.__setattr__(self, "text_encoder", text)
        return text

    def instruction_feature(self, instruction: str) -> torch.Tensor:
        """The frozen CLIP feature ``[text_dim]`` of ``instruction``: computed once, then read
        from ``instruction_cache`` (which checkpoints keep, so evaluation needs no text model)."""
        if not self.config.use_language:
            raise ValueError("language is off (config.use_language=False): no instruction")
        if instruction not in self.instruction_cache:
            text = self.text_encoder or self._attach_text_encoder()
            self.instruction_cache[instruction] = text.encode([instruction])[0].float().cpu()
        return self.instruction_cache[instruction]

    def set_instruction(self, instruction: str) -> None:
        """Keep the feature of the task instruction, used for batches without
        ``("observation", "text_features")``."""
        self.instruction_features.copy_(self.instruction_feature(instruction))
        self.instruction = instruction

    def _text(self, observation: TensorDictBase) -> torch.Tensor | None:
        if not self.config.use_language:
            return None
        if TEXT_FEATURES in observation.keys():
            return observation.get(TEXT_FEATURES).float()
        if self.instruction is None:
            raise KeyError(
                "language is on but the batch has no ('observation', 'text_features') and no "
                "instruction was set (KStarDiffuser.set_instruction)"
            )
        return self.instruction_features.expand(observation.batch_size[0], -1)

    # -- inputs ----------------------------------------------------------------------------
    def required_keys(self) -> list[str]:
        """The low-dimensional observation keys read (``config.observation``)."""
        return list(self.observation.low_dim_keys)

    def validate(self, observation: TensorDictBase) -> None:
        """Raise naming the key when the observation is missing, misshapen or not finite."""
        check_low_dim(observation, self.required_keys(), self.frame_shapes, self.config,
                      self.robot.name)  # fmt: skip

    # -- the network -----------------------------------------------------------------------
    def condition(self, observation: TensorDictBase) -> Conditioning:
        """[H_B, H_G, H_R] and the predicted joint angles for a batch of observations."""
        return self.conditioned(*self.network_inputs(observation))

    def network_inputs(self, observation: TensorDictBase) -> tuple:
        """What the network reads of a checked observation, as plain tensors: the normalised
        low-dim keys ``{key: [B, T, ...]}``, the newest views ``{modality: {camera: ...}}``
        (None without vision), the text feature (None without language) and the graph nodes
        (None without the graph): `conditioned`'s arguments."""
        self.validate(observation)
        state = {
            key: self.normalizer.normalize(key, observation.get(key).float())
            for key in self.state_encoder.keys
        }
        newest = None
        if self.vision is not None:
            newest = {}
            present = set(observation.keys(include_nested=True))
            for modality, camera in self.observation.image_keys:
                if (modality, camera) not in present:
                    raise KeyError(
                        f"image mode needs ('observation', {modality!r}, {camera!r}): the policy "
                        f"observes {list(self.observation.image_keys)}"
                    )
                newest.setdefault(modality, {})[camera] = observation.get((modality, camera))[:, -1]
        nodes = None
        if self.graph_encoder is not None:
            if GRAPH_NODES in observation.keys():
                nodes = observation.get(GRAPH_NODES)
            else:
                nodes = self.graph_features.node_features(observation.get(JOINT_POS).float())
        return state, newest, self._text(observation), nodes

    def conditioned(self, state: dict, newest: dict | None, text, nodes) -> Conditioning:
        """`condition` from `network_inputs`' tensors: no TensorDict, no NumPy, so
        `torch.compile` traces it (`compiled_keyframes`)."""
        h = self.state_encoder(state)
        if newest is not None:
            h = torch.cat([h, self.vision(newest[RGB], newest.get(DEPTH), newest.get(POINTS))], -1)
        parts = [self.fusion(h, text)]
        if self.graph_encoder is not None:
            parts.append(self.graph_encoder(nodes))
        joints = None
        if self.kinematic_head is not None:
            joints, pose = self.kinematic_head(torch.cat(parts, -1))
            parts.append(pose)
        return Conditioning(torch.cat(parts, -1), joints)

    def losses(
        self,
        batch: TensorDictBase,
        generator: torch.Generator | None = None,
        reduction: str = "mean",
    ) -> dict:
        """Unweighted ``diffusion_mse`` (of the noise or, with ``prediction_type="sample"``, the
        clean chunk; masked by ``action_is_pad``) and
        ``joint_mse`` (predicted vs demonstrated joints at the target keyframes).

        ``reduction``: ``"mean"`` over every unpadded keyframe of the batch (a sample counts by
        its unpadded keyframes), ``"none"`` one value per sample ``[B]`` (the mean over its own
        unpadded keyframes; 0 for a sample that is all padding), ``"sum"`` the sum of those."""
        c = self.config
        action = checked_action(batch, reduction, c.chunk, self.codec.env_dim)
        pad = batch.get(ACTION_IS_PAD, None)
        valid = (
            torch.ones(action.shape[:2], device=action.device)
            if pad is None
            else (~pad.bool()).float()
        )
        valid = valid.to(action.device).unsqueeze(-1)
        clean = self.codec.encode(action.float())
        noisy, noise, step = self.diffusion.add_noise(clean, generator)
        conditioning = self.condition(batch.get(OBSERVATION))
        predicted = self.denoiser(noisy, step, conditioning.features)
        objective = self.diffusion.target(clean, noise)
        diffusion_mse = masked_mean((predicted - objective).square(), valid, reduction)
        joint_mse = torch.zeros(
            () if reduction != "none" else action.shape[:1], device=action.device
        )
        if conditioning.joints is not None:
            if TARGET_JOINT_POS not in batch.keys():
                raise KeyError("the kinematic module needs 'target_joint_pos' in the batch")
            target = batch.get(TARGET_JOINT_POS).float()
            if tuple(target.shape[1:]) != (c.chunk, self.robot.n_joints):
                raise ValueError(
                    f"'target_joint_pos' must be [B, {c.chunk}, {self.robot.n_joints}], "
                    f"got {list(target.shape)}"
                )
            joint_mse = masked_mean((conditioning.joints - target).square(), valid, reduction)
        return {"diffusion_mse": diffusion_mse, "joint_mse": joint_mse}

    @torch.inference_mode()
    def sample(
        self,
        observation: TensorDictBase,
        steps: int | None = None,
        sampler: str | None = None,
        generator: torch.Generator | list[torch.Generator] | None = None,
        compiled: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """-> (env keyframe actions ``[B, m, 8 * arms]``, predicted joints or None);
        ``generator``: one, or one per row. ``compiled``: DDIM through `compiled_keyframes`,
        the network and the whole chain as one `torch.compile`d graph (compiled on first use
        per batch shape and step count)."""
        c = self.config
        kind, steps = sampler or c.sampler, steps or c.inference_steps
        if compiled and kind == "ddim":
            inputs = self.network_inputs(observation)
            device = next(self.parameters()).device
            shape = (observation.batch_size[0], c.chunk, self.codec.model_dim)
            noise = randn_tensor(shape, generator=generator, device=device)
            timesteps = self.diffusion.timesteps(kind, steps).to(device)
            table = self.diffusion.ddim_update(steps).table(device)
            return compiled_keyframes(self)(*inputs, noise, timesteps, table)
        conditioning = self.condition(observation)
        features = conditioning.features
        timesteps = self.diffusion.timesteps(kind, steps).to(features.device)
        embeddings = self.denoiser.step(timesteps)
        batch = features.shape[0]
        shape = (batch, c.chunk, self.codec.model_dim)
        prepared = self.denoiser.prepare(features, embeddings)
        chunk = self.diffusion.sample(
            lambda x, k: self.denoiser.denoise(x, k, prepared),
            shape,
            kind,
            steps,
            generator,
            features.device,
        )
        return self.codec.decode(chunk), conditioning.joints


def keyframes_from_inputs(
    model: KStarDiffuser, state, newest, text, nodes, noise, timesteps, table
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """One DDIM keyframe call from `KStarDiffuser.network_inputs` and the chain's ``noise``:
    the network, the FiLM projections, the chain on ``table`` (`DDIMUpdate.table`) at
    ``timesteps`` and the decoding, as `sample` computes them (what `compiled_keyframes`
    compiles)."""
    conditioning = model.conditioned(state, newest, text, nodes)
    prepared = model.denoiser.prepare(conditioning.features, model.denoiser.step(timesteps))
    update = model.diffusion.ddim_update(table.shape[0])
    epsilon = update.prediction_type == "epsilon"
    chunk = ddim_chain(
        lambda x, k: model.denoiser.denoise(x, k, prepared), noise, table, epsilon, update.clip
    )
    return model.codec.decode(chunk), conditioning.joints


_COMPILED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def compiled_keyframes(model: KStarDiffuser):
    """`keyframes_from_inputs` bound to ``model`` under `torch.compile`, built once per model
    (the module bound, not passed per call: guards on a module argument cost what the graph
    saves); at batch 1 on the CPU the fused graph saves most of the eager call's per-operation
    overhead (docs/performance.md)."""
    if model not in _COMPILED:
        _COMPILED[model] = torch.compile(
            functools.partial(keyframes_from_inputs, model), dynamic=False
        )
    return _COMPILED[model]
