"""`TrainSettings` and the presets: the one home of every training value.

A preset names a policy configuration (`KStarConfig.cpu`, `.image_cpu`, `.paper`) together
with the training values that go with it (Table D of the supplement for ``paper``). A setting
left ``None`` takes its preset's value; ``recipes/config/train.yaml`` only chooses a preset and
overrides what it names.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from kstar_rl.data.windows import ACTION_SOURCES, JOINT_TARGETS
from kstar_rl.devices import PRECISIONS, resolve_device
from kstar_rl.modules import KStarConfig
from kstar_rl.modules.policies import POLICIES, policy
from kstar_rl.setting_checks import check_integers
from kstar_rl.training.trackers import TRACKERS


@dataclass(frozen=True)
class Preset:
    """A policy configuration and the optimisation values it is trained with."""

    model: Callable[..., KStarConfig]
    steps: int
    batch_size: int
    lr: float
    weight_decay: float
    warmup_steps: int
    ema_decay: float


PRESETS: dict[str, Preset] = {
    # low-dim with object poses; 20k steps at 64 (the CPU tables train 3000, docs/results.md)
    "cpu": Preset(KStarConfig.cpu, 20_000, 64, 2e-4, 1e-6, 500, 0.999),
    # two 64 px RGB-D cameras; one Panda cell in about 20 minutes on 2 cores
    "image_cpu": Preset(KStarConfig.image_cpu, 6_000, 32, 3e-4, 1e-6, 300, 0.999),
    # the supplement's Table D
    "paper": Preset(KStarConfig.paper, 150_000, 64, 2e-4, 1e-6, 5_000, 0.999),
}
PRESET_FIELDS = ("steps", "batch_size", "lr", "weight_decay", "warmup_steps", "ema_decay")


@dataclass
class TrainSettings:
    """Every setting of `train`; ``None`` means the preset's value (`PRESETS`).

    ``store`` is one store path or a list of them (multi-task: batches mix the stores, and the
    instruction of each store tells the tasks apart when language is on).
    """

    store: str | list[str]
    out_dir: str
    preset: str = "cpu"
    # "kstar" (KStar Diffuser) or "dp" (Diffusion Policy, the baseline): the preset's config of
    # that policy (`kstar_rl.modules.policies`), with ``model`` overriding its fields
    policy: str = "kstar"
    steps: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    weight_decay: float | None = None
    warmup_steps: int | None = None
    ema_decay: float | None = None
    grad_clip_norm: float | None = None  # clip the gradients' total norm to this (None: off)
    # micro-batches of batch_size per update: the update is that of their mean (effective batch
    # batch_size x grad_accumulation x ranks)
    grad_accumulation: int = 1
    # decompress the stores into memory (fastest); False: lazy chunk reads (a store larger
    # than memory, an object store), with ``prefetch`` batches sampled ahead by threads (which
    # share the global RNG: a run with prefetch is not bit-for-bit repeatable)
    cache: bool = True
    prefetch: int = 0
    # episodes held out of each store (those of its highest seeds) for a validation loss
    validation_episodes: int = 0
    seed: int = 0
    device: str = "auto"  # auto, cpu, cuda, cuda:N
    precision: str = "fp32"  # fp32, or bf16 autocast
    compile: bool = False  # torch.compile the network's blocks
    log_every: int = 50
    checkpoint_every: int = 1000
    eval_every: int = 0  # evaluate the EMA policy every so many steps (0: never)
    eval_episodes: int = 10
    eval_videos: int = 1  # episodes of each training-time evaluation filmed (mp4)
    logger: str = "csv"  # csv, tensorboard, wandb, mlflow (their extras), or "" for none
    resume: str | None = None  # a checkpoint path, or "latest" in out_dir
    stop_after: int | None = None  # end this run after so many steps (time-boxed jobs)
    progress: bool = True
    action_source: str = "command"  # labels: keyframes as sent, or "measured" TCP poses
    # the kinematic module's targets: "label" (joints whose FK is the label: the IK solution of
    # each command) or "measured" (the joints reached, which miss pressed commands)
    joint_target: str = "label"
    anchor_last: bool = False  # train on each episode's final state too, holding it
    # draw windows anchored at an episode's start (the first reach) this many times as often
    start_weight: float = 1.0
    model: dict[str, Any] = field(default_factory=dict)  # overrides of the preset's model

    def __post_init__(self):
        if self.policy not in POLICIES:
            raise ValueError(f"policy must be one of {sorted(POLICIES)}, got {self.policy!r}")
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        preset = PRESETS[self.preset]
        for name in PRESET_FIELDS:
            if getattr(self, name) is None:
                setattr(self, name, getattr(preset, name))
        counts = ("steps", "batch_size", "log_every", "checkpoint_every", "grad_accumulation")
        check_integers(self, counts, 1)
        check_integers(
            self,
            ("warmup_steps", "eval_every", "eval_episodes", "eval_videos", "validation_episodes",
             "prefetch"),
            0,
        )  # fmt: skip
        for name, positive in (("lr", True), ("weight_decay", False)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0 or (positive and value == 0):
                raise ValueError(f"{name} must be {'> 0' if positive else '>= 0'}, got {value}")
        weight = self.start_weight
        if isinstance(weight, bool) or not isinstance(weight, int | float) or not weight > 0:
            raise ValueError(f"start_weight must be a number > 0, got {weight!r}")
        clip = self.grad_clip_norm
        if clip is not None and (
            isinstance(clip, bool) or not isinstance(clip, int | float) or not clip > 0
        ):
            raise ValueError(f"grad_clip_norm must be a number > 0 or null, got {clip!r}")
        if not isinstance(self.ema_decay, int | float) or not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), got {self.ema_decay!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if not self.stores:
            raise ValueError("store must name at least one demonstration store")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        resolve_device(self.device)  # 'tpu', or a GPU that is not there: refused now
        if self.logger not in (*TRACKERS, "", None):
            raise ValueError(f"logger must be one of {TRACKERS} or null, got {self.logger!r}")
        if self.action_source not in ACTION_SOURCES:
            raise ValueError(
                f"action_source must be one of {ACTION_SOURCES}, got {self.action_source!r}"
            )
        if self.joint_target not in JOINT_TARGETS:
            raise ValueError(
                f"joint_target must be one of {JOINT_TARGETS}, got {self.joint_target!r}"
            )
        if self.resume is not None and not isinstance(self.resume, str):
            raise ValueError(f"resume must be a checkpoint path or 'latest', got {self.resume!r}")
        self._check_model_overrides()

    def _check_model_overrides(self) -> None:
        """Unknown or invalid ``model`` overrides are refused before any data is opened."""
        config_class = policy(self.policy).config
        known = {f.name for f in dataclasses.fields(config_class)}
        unknown = sorted(set(self.model) - known)
        if unknown:
            raise ValueError(
                f"model overrides {unknown} are not {config_class.__name__} fields; known: "
                f"{sorted(known)}"
            )
        default = policy(self.policy).preset(self.preset)
        self.model_config(default.robot, default.n_objects)  # the config checks the values

    @property
    def stores(self) -> list[str]:
        return [self.store] if isinstance(self.store, str) else [str(s) for s in self.store]

    def model_config(self, robot: str, n_objects: int):
        """The preset's config of the policy with ``model`` overrides; the robot and object
        count come from the training stores."""
        return preset_config(
            self.preset, self.model, robot=robot, n_objects=n_objects, policy_name=self.policy
        )


def preset_config(
    preset: str, overrides: dict | None = None, policy_name: str = "kstar", **defaults
):
    """``preset``'s config of policy ``policy_name`` with ``overrides`` (a ``vision`` dict
    overrides the preset's vision fields one by one); ``defaults`` fill what the overrides
    leave out."""
    entry = policy(policy_name)
    model = dict(overrides or {})
    if isinstance(model.get("vision"), dict):
        preset_vision = entry.preset(preset).vision
        vision = {**vars(preset_vision), **model["vision"]}
        vision["cameras"] = tuple(vision["cameras"])
        model["vision"] = type(preset_vision)(**vision)
    for key, value in defaults.items():
        model.setdefault(key, value)
    return entry.preset(preset, **model)
