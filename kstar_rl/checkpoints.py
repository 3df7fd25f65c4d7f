"""Checkpoints: their schema, written and read here only, and the policy they hold.

A checkpoint is a plain dict of tensors, numbers and strings (``torch.load(...,
weights_only=True)`` reads it): the model's config and statistics as JSON, the weights and
their EMA, the optimiser and schedule, the step, the RNG streams, the stores it was trained on
and, with language on, the text feature of every instruction it saw (``instructions``), so
that evaluation needs no text model. `TrainingState` is that schema as Python values; the
training loop fills one to save (`write_training_state`) and reads one to resume
(`read_training_state`). Tensors are saved from whatever device trained them and always
loaded onto the CPU first; `load_policy` then moves the policy where it is asked, and reads
pretrained folders (`kstar_rl.modules.pretrained`) too; `export_pretrained` writes one.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import torch

from kstar_rl.data import ZarrStorage
from kstar_rl.data.statistics import as_lists, as_tensors
from kstar_rl.devices import resolve_device
from kstar_rl.modules.policies import build_policy, config_from_dict, policy
from kstar_rl.modules.pretrained import pretrained_config, resolve_pretrained

CHECKPOINT_FORMAT = 1


@dataclass
class TrainingState:
    """Everything a training checkpoint holds, as Python values."""

    config: object  # the policy's config (`KStarConfig` or a baseline's)
    statistics: dict  # key -> stat -> tensor (the normaliser's)
    stores: list[str]
    model: dict  # the weights
    ema: dict  # their exponential moving average
    ema_count: int
    optimizer: dict
    schedule: dict
    step: int
    rng: torch.Tensor  # this process's CPU stream (rank 0's under data parallelism)
    losses: list = field(default_factory=list)  # (step, loss)
    evaluations: list = field(default_factory=list)  # (step, success rate)
    validation_losses: list = field(default_factory=list)  # (step, diffusion, kinematic)
    best_success: float = -1.0
    instructions: dict = field(default_factory=dict)  # instruction -> text feature (tensor)
    rng_by_rank: list | None = None  # every rank's CPU stream (data parallelism)
    cuda_rng: torch.Tensor | None = None

    def to_checkpoint(self) -> dict:
        """The checkpoint's dict (this module's schema, format `CHECKPOINT_FORMAT`)."""
        return {
            "format": CHECKPOINT_FORMAT,
            "config": json.dumps(self.config.to_dict()),
            "statistics": json.dumps(as_lists(self.statistics)),
            "store": self.stores[0],
            "stores": json.dumps(self.stores),
            "instructions": json.dumps({k: v.tolist() for k, v in self.instructions.items()}),
            "model": self.model,
            "ema": self.ema,
            "ema_count": int(self.ema_count),
            "optimizer": self.optimizer,
            "schedule": self.schedule,
            "step": int(self.step),
            "losses": json.dumps(self.losses),
            "evaluations": json.dumps(self.evaluations),
            "validation_losses": json.dumps(self.validation_losses),
            "best_success": float(self.best_success),
            "rng": self.rng,
            **({"rng_by_rank": self.rng_by_rank} if self.rng_by_rank is not None else {}),
            **({"cuda_rng": self.cuda_rng} if self.cuda_rng is not None else {}),
        }

    @classmethod
    def from_checkpoint(cls, state: dict) -> TrainingState:
        """A checkpoint's dict (`load_checkpoint`) as values; keys older checkpoints lack
        take their defaults."""
        return cls(
            config=config_from_dict(json.loads(state["config"])),
            statistics=as_tensors(json.loads(state["statistics"])),
            stores=checkpoint_stores(state),
            model=state["model"],
            ema=state["ema"],
            ema_count=int(state["ema_count"]),
            optimizer=state["optimizer"],
            schedule=state["schedule"],
            step=int(state["step"]),
            rng=state["rng"],
            losses=[tuple(x) for x in json.loads(state["losses"])],
            evaluations=[tuple(x) for x in json.loads(state["evaluations"])],
            validation_losses=[tuple(x) for x in json.loads(state.get("validation_losses", "[]"))],
            best_success=float(state.get("best_success", -1.0)),
            instructions={
                k: torch.tensor(v) for k, v in json.loads(state.get("instructions", "{}")).items()
            },
            rng_by_rank=state.get("rng_by_rank"),
            cuda_rng=state.get("cuda_rng"),
        )


def save_checkpoint(path: str | Path, state: dict) -> None:
    """Atomic: written next to the target, then renamed over it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial")
    torch.save(state, partial)
    partial.replace(path)


def write_training_state(path: str | Path, state: TrainingState) -> None:
    save_checkpoint(path, state.to_checkpoint())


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


def read_training_state(path: str | Path) -> TrainingState:
    return TrainingState.from_checkpoint(load_checkpoint(path))


def checkpoint_stores(state: dict) -> list[str]:
    """The stores a checkpoint was trained on (one, or several for multi-task training)."""
    if "stores" in state:
        return list(json.loads(state["stores"]))
    return [state["store"]]


def load_policy(path: str | Path, use_ema: bool = True, device: str = "cpu"):
    """The (EMA) policy of a checkpoint (a `KStarDiffuser` or a baseline) in eval mode on
    ``device`` ("auto", "cpu", "cuda:1"), with the instruction features it was trained with
    (no text model needed for them).
    ``path`` may also be a pretrained folder or a Hub repository id (of any policy; it holds
    one set of weights, so ``use_ema`` does not apply)."""
    if Path(path).suffix == ".pt" and not Path(path).is_file():
        raise FileNotFoundError(f"no checkpoint at {str(path)!r}")
    if not Path(path).is_file():
        folder = resolve_pretrained(path)
        name = pretrained_config(folder)["model"].get("policy", "kstar")
        return policy(name).network.from_pretrained(folder, device)
    state = read_training_state(path)
    model = build_policy(
        state.config,
        statistics=state.statistics,
        instruction_cache=state.instructions if state.config.use_language else None,
    )
    model.load_state_dict(state.ema if use_ema else state.model)
    return model.to(resolve_device(device)).eval()


def export_pretrained(
    checkpoint: str | Path,
    directory: str | Path,
    use_ema: bool = True,
    push_to_hub: str | None = None,
) -> Path:
    """A training checkpoint's policy (its EMA weights by default) as a pretrained folder,
    with the tasks of its training stores (those still on disk)."""
    stores = checkpoint_stores(load_checkpoint(checkpoint))
    tasks = [ZarrStorage(s).attributes["task"] for s in stores if Path(s).exists()]
    model = load_policy(checkpoint, use_ema=use_ema)
    return model.save_pretrained(directory, push_to_hub, tasks=list(dict.fromkeys(tasks)))
