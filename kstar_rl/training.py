"""Offline training of the KStar Diffuser from a demonstration store, with exact resume.

`train(settings)` is the loop behind ``recipes/train.py``: replay buffer of keyframe windows,
`KStarDiffuserLoss`, AdamW with a cosine schedule and warmup (diffusers' schedule), EMA of the
weights, a progress bar with loss and rate, TorchRL loggers, checkpoints. A checkpoint is a
plain dict of tensors, numbers and strings (``torch.load(..., weights_only=True)`` reads it);
resuming from one restores the weights, EMA, optimiser, schedule, step and RNG state, so the loss
curve continues exactly as without the interruption (tests/recipes/test_train_eval.py).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from diffusers.optimization import get_cosine_schedule_with_warmup
from torch.nn.parallel import DistributedDataParallel
from torchrl.record.loggers import get_logger
from tqdm import tqdm

from kstar_rl.data import ZarrStorage, keyframe_replay_buffer
from kstar_rl.data.statistics import as_tensors
from kstar_rl.distributed import (
    gather_objects,
    init_distributed,
    mean_over_ranks,
    replicas_agree,
)
from kstar_rl.evaluation import evaluate
from kstar_rl.modules import KStarConfig, KStarDiffuser, KStarDiffuserLoss, VisionConfig, make_ema

CHECKPOINT_FORMAT = 1
# logged every log_every steps; the first two are the loss terms, whose sum is trained
LOGGED = ("loss_diffusion", "loss_kinematic", "diffusion_mse", "joint_mse")


@dataclass
class TrainSettings:
    store: str
    out_dir: str
    steps: int = 2000
    batch_size: int = 64
    lr: float = 2e-4
    weight_decay: float = 1e-6
    warmup_steps: int = 100
    ema_decay: float = 0.999
    seed: int = 0
    log_every: int = 50
    checkpoint_every: int = 500
    eval_every: int = 0  # evaluate the EMA policy every so many steps (0: never)
    eval_episodes: int = 10
    logger: str = "csv"  # csv, tensorboard, wandb (when installed), or "" for none
    resume: str | None = None  # a checkpoint path, or "latest" in out_dir
    stop_after: int | None = None  # end this run after so many steps (time-boxed jobs)
    progress: bool = True
    action_source: str = "command"  # labels: keyframes as sent, or "measured" TCP poses
    anchor_last: bool = False  # train on each episode's final state too, holding it
    model: dict[str, Any] = field(default_factory=dict)  # KStarConfig.cpu(**model)

    def model_config(self, store: ZarrStorage) -> KStarConfig:
        model = dict(self.model)
        if isinstance(model.get("vision"), dict):
            model["vision"] = VisionConfig(**model["vision"])
        n_objects = store.get(0)["object_state"].shape[0] if "object_state" in store.keys else 1
        model.setdefault("robot", store.attributes["robot"])
        model.setdefault("n_objects", n_objects)
        return KStarConfig.cpu(**model)


def config_to_dict(config: KStarConfig) -> dict:
    out = dataclasses.asdict(config)
    out["vision"]["cameras"] = list(out["vision"]["cameras"])
    return out


def config_from_dict(values: dict) -> KStarConfig:
    values = dict(values)
    vision = dict(values.pop("vision"))
    vision["cameras"] = tuple(vision["cameras"])
    return KStarConfig(vision=VisionConfig(**vision), **values)


def statistics_to_lists(statistics: dict) -> dict:
    return {k: {n: v.tolist() for n, v in s.items()} for k, s in statistics.items()}


def save_checkpoint(path: Path, state: dict) -> None:
    """Atomic: written next to the target, then renamed over it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial")
    torch.save(state, partial)
    partial.replace(path)


def load_checkpoint(path: str | Path) -> dict:
    state = torch.load(path, map_location="cpu", weights_only=True)
    if state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(
            f"{path}: checkpoint format {state.get('format')!r}, expected {CHECKPOINT_FORMAT}"
        )
    return state


def load_policy(path: str | Path, use_ema: bool = True) -> KStarDiffuser:
    """The (EMA) model of a checkpoint, ready for `KStarActor`."""
    state = load_checkpoint(path)
    config = config_from_dict(json.loads(state["config"]))
    model = KStarDiffuser(config, statistics=as_tensors(json.loads(state["statistics"])))
    weights = state["ema"] if use_ema else state["model"]
    model.load_state_dict(weights)
    return model.eval()


def _ema_weights(ema) -> dict:
    return {
        k.removeprefix("module."): v for k, v in ema.state_dict().items() if k.startswith("module.")
    }


def train(settings: TrainSettings) -> dict:
    """Train; returns {"checkpoint": path, "losses": [(step, loss)], "evaluations":
    [(step, success rate)], "seconds": s, "rank", "world_size", "episodes" (this rank's shard),
    "replicas_agree"}.

    Under ``torchrun`` (see `kstar_rl.distributed`) every rank trains a `DistributedDataParallel`
    replica on its own shard of the store's episodes with ``batch_size`` windows per rank; rank
    0 writes the checkpoints and logs (losses averaged over the ranks) and runs the
    evaluations, and the replicas' weights are compared at every checkpoint (a mismatch stops
    the run).
    """
    context = init_distributed()
    out = Path(settings.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    storage = ZarrStorage(settings.store, cache=True)
    statistics = storage.statistics(write=False)
    config = settings.model_config(storage)
    torch.manual_seed(settings.seed)
    model = KStarDiffuser(config, statistics=statistics)
    loss_fn = KStarDiffuserLoss(model)
    trainer = DistributedDataParallel(loss_fn) if context.enabled else loss_fn
    if context.rank:  # same initial weights everywhere, different noise per rank
        torch.manual_seed(settings.seed + context.rank)
    ema = make_ema(model, settings.ema_decay)
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay
    )
    schedule = get_cosine_schedule_with_warmup(optimizer, settings.warmup_steps, settings.steps)
    shard = (context.rank, context.world_size)
    rb = keyframe_replay_buffer(
        storage,
        batch_size=settings.batch_size,
        history=config.history,
        chunk=config.chunk,
        shard=shard,
        action_source=settings.action_source,
        anchor_last=settings.anchor_last,
    )
    step, history, evaluations = 0, [], []
    resume = settings.resume
    if resume == "latest":
        resume = str(out / "latest.pt") if (out / "latest.pt").exists() else None
    if resume:
        state = load_checkpoint(resume)
        model.load_state_dict(state["model"])
        ema.module.load_state_dict(state["ema"])
        ema.n_averaged.fill_(int(state["ema_count"]))
        optimizer.load_state_dict(state["optimizer"])
        schedule.load_state_dict(state["schedule"])
        step = int(state["step"])
        history = [tuple(x) for x in json.loads(state["losses"])]
        evaluations = [tuple(x) for x in json.loads(state["evaluations"])]
        ranks = state.get("rng_by_rank", [state["rng"]])
        if len(ranks) != context.world_size:
            raise ValueError(
                f"{resume} was written by {len(ranks)} rank(s), resuming with "
                f"{context.world_size}: the sampling streams cannot continue exactly"
            )
        torch.set_rng_state(ranks[context.rank])
    logger = (
        get_logger(settings.logger, logger_name=str(out / "logs"), experiment_name="train")
        if settings.logger and context.is_main
        else None
    )
    agree = True

    def checkpoint(name: str) -> Path:
        """Collective (every rank calls it); rank 0 writes."""
        nonlocal agree
        path = out / name
        rng_by_rank = gather_objects(torch.get_rng_state(), context)
        agree = replicas_agree(model, context)
        if not agree:
            raise RuntimeError(f"step {step}: the data-parallel replicas' weights differ")
        if not context.is_main:
            return path
        save_checkpoint(
            path,
            {
                "format": CHECKPOINT_FORMAT,
                "config": json.dumps(config_to_dict(config)),
                "statistics": json.dumps(statistics_to_lists(statistics)),
                "store": settings.store,
                "model": model.state_dict(),
                "ema": _ema_weights(ema),
                "ema_count": int(ema.n_averaged),
                "optimizer": optimizer.state_dict(),
                "schedule": schedule.state_dict(),
                "step": step,
                "losses": json.dumps(history),
                "evaluations": json.dumps(evaluations),
                "rng": torch.get_rng_state(),
                **({"rng_by_rank": rng_by_rank} if context.enabled else {}),
            },
        )
        return path

    started = time.perf_counter()
    last = (
        settings.steps
        if settings.stop_after is None
        else min(settings.steps, step + settings.stop_after)
    )
    bar = tqdm(
        total=settings.steps,
        initial=step,
        disable=not (settings.progress and context.is_main),
        unit="step",
    )
    model.train()
    while step < last:
        batch = rb.sample()
        losses = trainer(batch)
        total = losses["loss_diffusion"] + losses["loss_kinematic"]
        value = total.item()
        if not math.isfinite(value):
            raise FloatingPointError(f"loss is {value} at step {step}: stopping before it spreads")
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        schedule.step()
        ema.update_parameters(model)
        step += 1
        history.append((step, value))
        bar.update(1)
        if step % settings.log_every == 0 or step == settings.steps:
            # every rank takes part; the logs show the mean over the ranks' shards
            logged = mean_over_ranks(torch.stack([losses[k].detach() for k in LOGGED]), context)
            bar.set_postfix(loss=f"{logged[:2].sum():.4f}", lr=f"{schedule.get_last_lr()[0]:.1e}")
            if logger is not None:
                for key, mean in zip(LOGGED, logged.tolist(), strict=True):
                    logger.log_scalar(key, mean, step=step)
                logger.log_scalar("lr", schedule.get_last_lr()[0], step=step)
        if settings.eval_every and step % settings.eval_every == 0 and context.is_main:
            # the EMA copy, sampled with seeded noise: the training RNG stream is untouched
            report = evaluate(
                ema.module, storage.attributes["task"], settings.eval_episodes, video_episodes=0
            )
            evaluations.append((step, report.success_rate))
            ema.module.train()
            bar.write(
                f"step {step}: success {report.success_rate:.0%} over "
                f"{settings.eval_episodes} episodes"
            )
            if logger is not None:
                logger.log_scalar("eval_success_rate", report.success_rate, step=step)
        if step % settings.checkpoint_every == 0:
            checkpoint("latest.pt")
    bar.close()
    latest = checkpoint("latest.pt")
    result = {
        "checkpoint": str(latest),
        "losses": history,
        "evaluations": evaluations,
        "seconds": time.perf_counter() - started,
        "rank": context.rank,
        "world_size": context.world_size,
        "episodes": list(rb.sampler.episodes(storage)),
        "replicas_agree": agree,
    }
    if step < settings.steps:  # stopped early: resume with resume="latest"
        return result
    result["checkpoint"] = str(checkpoint("final.pt"))
    if context.is_main:
        (out / "config.json").write_text(
            json.dumps(
                {"settings": dataclasses.asdict(settings), "model": config_to_dict(config)},
                indent=1,
            )
        )
    return result
