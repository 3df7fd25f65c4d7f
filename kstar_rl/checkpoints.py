"""Checkpoints: writing them atomically, reading them on any device, and the policy they hold.

A checkpoint is a plain dict of tensors, numbers and strings (``torch.load(...,
weights_only=True)`` reads it): the model's config and statistics as JSON, the weights and
their EMA, the optimiser and schedule, the step, the RNG streams, the stores it was trained on
and, with language on, the text feature of every instruction it saw (``instructions``), so
that evaluation needs no text model. Tensors are saved from whatever device trained them and
always loaded onto the CPU first; `load_policy` then moves the policy where it is asked.
"""

from __future__ import annotations

import dataclasses
import json
import pickle
from pathlib import Path

import torch

from kstar_rl.data.statistics import as_tensors
from kstar_rl.devices import resolve_device
from kstar_rl.modules import KStarConfig, VisionConfig
from kstar_rl.modules.baselines import DiffusionPolicyConfig, DPVisionConfig
from kstar_rl.modules.policies import build_policy, policy_name

CHECKPOINT_FORMAT = 1


VISION_CONFIGS = {KStarConfig: VisionConfig, DiffusionPolicyConfig: DPVisionConfig}
CONFIGS = {"kstar": KStarConfig, "dp": DiffusionPolicyConfig}


def config_to_dict(config: KStarConfig | DiffusionPolicyConfig) -> dict:
    """JSON-ready values of a policy config, with the policy's name (``"policy"``)."""
    out = dataclasses.asdict(config)
    out["vision"]["cameras"] = list(out["vision"]["cameras"])
    out["vision"]["zoom"] = dict(out["vision"]["zoom"])
    out["policy"] = policy_name(config)
    return out


def config_from_dict(values: dict, strict: bool = False) -> KStarConfig | DiffusionPolicyConfig:
    """The config of a checkpoint (KStar's when it names no policy); fields it predates take
    their defaults, except that low-dim KStar policies trained before ``object_poses`` existed
    did read the object poses, and training values once kept in the model config are ignored.
    ``strict``: a key the config does not have is refused by name (a hand-edited typo)."""
    values = dict(values)
    name = values.pop("policy", "kstar")
    if name not in CONFIGS:
        raise ValueError(f"the config names policy {name!r}; known: {sorted(CONFIGS)}")
    config_class = CONFIGS[name]
    vision_class = VISION_CONFIGS[config_class]
    vision = dict(values.pop("vision"))
    vision["cameras"] = tuple(vision["cameras"])
    if config_class is KStarConfig:
        values.setdefault("object_poses", values.get("observation_mode") == "low_dim")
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


def statistics_to_lists(statistics: dict) -> dict:
    return {k: {n: v.tolist() for n, v in s.items()} for k, s in statistics.items()}


def save_checkpoint(path: str | Path, state: dict) -> None:
    """Atomic: written next to the target, then renamed over it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial")
    torch.save(state, partial)
    partial.replace(path)


def load_checkpoint(path: str | Path) -> dict:
    """The checkpoint's dict, every tensor on the CPU. A file holding anything but tensors,
    numbers, strings and plain containers is refused: unpickling it could run its code."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        if "weights_only" not in str(error) and "Unsupported global" not in str(error):
            raise ValueError(f"{path}: not a readable checkpoint ({error})") from error
        raise ValueError(
            f"{path}: refused: it holds Python objects other than tensors, numbers, strings "
            "and plain containers, and loading those would run code stored in the file. A "
            "kstar_rl checkpoint holds none; load only files you trust, and only with torch "
            f"itself ({str(error).splitlines()[0]})"
        ) from error
    if state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(
            f"{path}: checkpoint format {state.get('format')!r}, expected {CHECKPOINT_FORMAT}"
        )
    return state


def checkpoint_stores(state: dict) -> list[str]:
    """The stores a checkpoint was trained on (one, or several for multi-task training)."""
    if "stores" in state:
        return list(json.loads(state["stores"]))
    return [state["store"]]


def load_policy(path: str | Path, use_ema: bool = True, device: str = "cpu"):
    """The (EMA) policy of a checkpoint (a `KStarDiffuser` or a baseline) in eval mode on
    ``device`` ("auto", "cpu", "cuda:1"), with the instruction features it was trained with
    (no text model needed for them).
    ``path`` may also be a pretrained folder or a Hub repository id (`kstar_rl.pretrained`;
    it holds one set of weights, so ``use_ema`` does not apply)."""
    if Path(path).suffix == ".pt" and not Path(path).is_file():
        raise FileNotFoundError(f"no checkpoint at {str(path)!r}")
    if not Path(path).is_file():
        from kstar_rl.pretrained import load_pretrained  # that module builds on this one

        return load_pretrained(path, device)
    state = load_checkpoint(path)
    config = config_from_dict(json.loads(state["config"]))
    instructions = json.loads(state.get("instructions", "{}"))
    model = build_policy(
        config,
        statistics=as_tensors(json.loads(state["statistics"])),
        instruction_cache={k: torch.tensor(v) for k, v in instructions.items()}
        if config.use_language
        else None,
    )
    weights = state["ema"] if use_ema else state["model"]
    model.load_state_dict(weights)
    return model.to(resolve_device(device)).eval()
