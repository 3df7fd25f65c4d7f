"""Offline training of the KStar Diffuser from demonstration stores, with exact resume.

`train(settings)` is the loop behind ``recipes/train.py``, in four pieces: `build_run` (stores,
replay buffer of keyframe windows, the policy's loss (`KStarDiffuserLoss` or a baseline's),
AdamW with a cosine schedule and warmup, EMA of the weights, all on the settings' device),
`restore_run` (a checkpoint's weights, EMA, optimiser, schedule, step and RNG streams), `train_step`
(one update, optionally under bf16 autocast) and `save_run` (a checkpoint). Resuming continues the
loss curve exactly as without the interruption (tests/recipes/test_train_eval.py). Before the
first step every store is checked against what the policy observes
(`PolicyObservation.check_store`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from diffusers.optimization import get_cosine_schedule_with_warmup
from tensordict import TensorDictBase
from torch.nn.parallel import DistributedDataParallel
from torchrl.record.loggers import Logger
from tqdm import tqdm

from kstar_rl.checkpoints import TrainingState, read_training_state, write_training_state
from kstar_rl.data import ZarrStorage, keyframe_replay_buffer
from kstar_rl.data.mixed import MixedReplayBuffer
from kstar_rl.data.statistics import merge_statistics
from kstar_rl.devices import autocast, resolve_device
from kstar_rl.distributed import (
    DistributedContext,
    gather_objects,
    init_distributed,
    mean_over_ranks,
    replicas_agree,
)
from kstar_rl.evaluation import evaluate
from kstar_rl.keys import ACTION, ACTION_IS_PAD, HISTORY_IS_PAD, OBJECT_STATE, TARGET_JOINT_POS
from kstar_rl.modules import KStarConfig, KStarDiffuser, make_ema
from kstar_rl.modules.policies import build_policy, loss_for
from kstar_rl.training.settings import TrainSettings
from kstar_rl.training.trackers import log_video_file, make_logger
from kstar_rl.transforms import InstructionFeatures

# logged every log_every steps; the first two are the loss terms, whose sum is trained
LOGGED = ("loss_diffusion", "loss_kinematic", "diffusion_mse", "joint_mse")
# KStar's blocks, then Diffusion Policy's (its U-Net and each camera's encoder)
COMPILED_BLOCKS = ("state_encoder", "vision", "fusion", "graph_encoder", "denoiser", "unet")


@dataclass
class TrainingRun:
    """Everything one training run holds between steps."""

    settings: TrainSettings
    context: DistributedContext
    device: torch.device
    out: Path
    stores: list[ZarrStorage]
    tasks: list[str]
    config: KStarConfig  # or a baseline's config (kstar_rl.modules.policies)
    statistics: dict
    model: KStarDiffuser  # or a baseline's network
    trainer: torch.nn.Module
    ema: torch.nn.Module
    optimizer: torch.optim.Optimizer
    schedule: object
    buffer: MixedReplayBuffer
    step: int = 0
    losses: list = field(default_factory=list)
    evaluations: list = field(default_factory=list)
    agree: bool = True
    validation: TensorDictBase | None = None  # the fixed batch of held-out windows
    validation_losses: list = field(default_factory=list)  # (step, diffusion, kinematic)
    best_success: float = -1.0  # the best evaluation so far (best.pt holds its weights)


def open_stores(settings: TrainSettings) -> tuple[list[ZarrStorage], str, int]:
    """The training stores, their common robot and object count (a mismatch is an error)."""
    stores = [ZarrStorage(path, cache=settings.cache) for path in settings.stores]
    robots = {s.attributes["robot"] for s in stores}
    if len(robots) != 1:
        raise ValueError(f"the stores hold different robots {sorted(robots)}: train one at a time")
    objects = {s.frame_shape(OBJECT_STATE)[0] for s in stores if OBJECT_STATE in s.keys}
    return stores, robots.pop(), min(objects) if objects else 1


def batch_keys(config: KStarConfig) -> list:
    """The keys of a training batch for ``config``: what it observes, and the targets."""
    return [
        *config.observation.nested_keys(),
        ACTION,
        TARGET_JOINT_POS,
        ACTION_IS_PAD,
        HISTORY_IS_PAD,
    ]


def build_run(settings: TrainSettings) -> TrainingRun:
    """Stores checked against the policy, model, optimiser, EMA and batches, on the device."""
    device = resolve_device(settings.device)
    context = init_distributed(device)
    out = Path(settings.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stores, robot, n_objects = open_stores(settings)
    config = settings.model_config(robot, n_objects)
    for storage in stores:  # before any step: a store without what the policy reads fails here
        config.observation.check_store(storage)
        if config.object_poses and storage.frame_shape(OBJECT_STATE)[0] != config.n_objects:
            raise ValueError(
                f"{storage.store_path} has {storage.frame_shape(OBJECT_STATE)[0]} object "
                f"pose(s), the policy reads {config.n_objects} (model.n_objects)"
            )
    statistics = merge_statistics(
        [s.statistics(write=False) for s in stores], [len(s) for s in stores]
    )
    torch.manual_seed(settings.seed)
    model = build_policy(config, statistics=statistics)
    tasks = [s.attributes["task"] for s in stores]
    per_store = [[] for _ in stores]
    if config.use_language:
        for transforms, storage in zip(per_store, stores, strict=True):
            feature = model.instruction_feature(storage.attributes["instruction"])
            transforms.append(InstructionFeatures(feature))
    model.to(device)
    if settings.compile:
        for name in COMPILED_BLOCKS:
            block = getattr(model, name, None)
            if block is not None:
                block.compile()
        for encoder in getattr(model, "rgb_encoders", {}).values():
            encoder.compile()
    loss_fn = loss_for(model)
    trainer = loss_fn
    if context.enabled:
        ids = [device.index] if device.type == "cuda" else None
        trainer = DistributedDataParallel(loss_fn, device_ids=ids)
    if context.rank:  # same initial weights everywhere, different noise per rank
        torch.manual_seed(settings.seed + context.rank)
    ema = make_ema(model, settings.ema_decay)
    # fused: one kernel for all parameters, 4.8x faster than the per-tensor loop on the CPU
    # (11.6 -> 2.4 ms a step for the CPU preset, docs/performance.md)
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay, fused=True
    )
    schedule = get_cosine_schedule_with_warmup(optimizer, settings.warmup_steps, settings.steps)
    held_out = [validation_split(s, settings.validation_episodes) for s in stores]

    def buffers(split: str) -> MixedReplayBuffer:
        """The training windows (the held-out episodes left out) or the held-out ones."""
        made = [
            keyframe_replay_buffer(
                storage,
                batch_size=settings.batch_size,
                history=config.history,
                chunk=config.chunk,
                observation_keys=config.observation.low_dim_keys,
                transforms=transforms,
                shard=(context.rank, context.world_size) if split == "train" else (0, 1),
                action_source=settings.action_source,
                # a policy without the kinematic module reads no joint target: the measured
                # joints then serve, so that stores without joint_command train it too
                joint_target=settings.joint_target if config.use_kinematics else "measured",
                anchor_last=settings.anchor_last,
                start_weight=settings.start_weight if split == "train" else 1.0,
                held_out=episodes if split == "train" else (),
                only=episodes if split == "validation" else None,
                cache=settings.cache,
                prefetch=(settings.prefetch or None) if split == "train" else None,
                image_history=config.image_history,  # KStar's encoder reads the newest only
            )
            for storage, transforms, episodes in zip(stores, per_store, held_out, strict=True)
        ]
        return MixedReplayBuffer(made, settings.batch_size, batch_keys(config))

    run = TrainingRun(
        settings, context, device, out, stores, tasks, config, statistics, model, trainer,
        ema, optimizer, schedule, buffers("train"),
    )  # fmt: skip
    if settings.validation_episodes:
        with torch.random.fork_rng():  # one fixed batch; the training streams are untouched
            torch.manual_seed(settings.seed)
            run.validation = buffers("validation").sample().to(device)
    return run


def validation_split(storage: ZarrStorage, count: int) -> tuple[int, ...]:
    """The indices of ``storage``'s ``count`` episodes with the highest seeds (held out)."""
    if count == 0:
        return ()
    if count >= storage.n_episodes:
        raise ValueError(
            f"validation_episodes={count} would hold out all {storage.n_episodes} episodes of "
            f"{storage.store_path}: keep at least one for training"
        )
    order = np.argsort(storage.episode_seeds, kind="stable")
    return tuple(sorted(int(e) for e in order[-count:]))


@torch.no_grad()
def validation_losses(run: TrainingRun) -> tuple[float, float]:
    """The training loss terms on the fixed held-out batch, with fixed diffusion noise."""
    generator = torch.Generator(run.device).manual_seed(run.settings.seed)
    devices = [run.device] if run.device.type == "cuda" else []
    run.model.eval()  # no augmentation, no running statistics moved
    try:
        with torch.random.fork_rng(devices=devices), autocast(run.device, run.settings.precision):
            losses = loss_for(run.model)(run.validation, generator=generator)
    finally:
        run.model.train()
    return losses["loss_diffusion"].item(), losses["loss_kinematic"].item()


def restore_run(run: TrainingRun, path: str | Path) -> None:
    """Continue ``run`` from a checkpoint, exactly (weights, EMA, optimiser, schedule, step,
    losses, evaluations and this rank's RNG streams)."""
    state = read_training_state(path)
    run.model.load_state_dict(state.model)
    run.ema.module.load_state_dict(state.ema)
    run.ema.n_averaged.fill_(state.ema_count)
    run.optimizer.load_state_dict(state.optimizer)  # moves its state to the params' device
    run.schedule.load_state_dict(state.schedule)
    run.step = state.step
    run.losses = state.losses
    run.evaluations = state.evaluations
    run.validation_losses = state.validation_losses
    run.best_success = state.best_success
    ranks = state.rng_by_rank or [state.rng]
    if len(ranks) != run.context.world_size:
        raise ValueError(
            f"{path} was written by {len(ranks)} rank(s), resuming with "
            f"{run.context.world_size}: the sampling streams cannot continue exactly"
        )
    torch.set_rng_state(ranks[run.context.rank])
    if run.device.type == "cuda" and state.cuda_rng is not None:
        torch.cuda.set_rng_state(state.cuda_rng, run.device)


def train_step(run: TrainingRun, batches: TensorDictBase | list[TensorDictBase]) -> dict:
    """One optimiser update on ``batches``: a batch, or the micro-batches of a gradient
    accumulation (each loss divided by their count: the update of their mean; data-parallel
    gradients are averaged over the ranks once, on the last); returns the mean loss terms."""
    batches = list(batches) if isinstance(batches, list | tuple) else [batches]
    run.optimizer.zero_grad()
    value, terms = 0.0, []
    for k, batch in enumerate(batches):
        last = k == len(batches) - 1
        quiet = run.trainer.no_sync() if run.context.enabled and not last else nullcontext()
        with quiet:
            with autocast(run.device, run.settings.precision):
                losses = run.trainer(batch.to(run.device, non_blocking=True))
                total = (losses["loss_diffusion"] + losses["loss_kinematic"]) / len(batches)
            if not math.isfinite(total.item()):
                raise FloatingPointError(
                    f"loss is {total.item() * len(batches)} at step {run.step}: stopping before "
                    "it spreads"
                )
            total.backward()
        value += total.item()
        terms.append(losses)
    if run.settings.grad_clip_norm is not None:
        torch.nn.utils.clip_grad_norm_(run.model.parameters(), run.settings.grad_clip_norm)
    run.optimizer.step()
    run.schedule.step()
    run.ema.update_parameters(run.model)
    run.step += 1
    run.losses.append((run.step, value))
    return {k: torch.stack([t[k].detach() for t in terms]).mean(0) for k in LOGGED}


def save_run(run: TrainingRun, name: str) -> Path:
    """Write ``out_dir/name``. Collective (every rank calls it); rank 0 writes."""
    path = run.out / name
    rng_by_rank = gather_objects(torch.get_rng_state(), run.context)
    run.agree = replicas_agree(run.model, run.context)
    if not run.agree:
        raise RuntimeError(f"step {run.step}: the data-parallel replicas' weights differ")
    if not run.context.is_main:
        return path
    cpu = lambda weights: {k: v.detach().cpu() for k, v in weights.items()}  # noqa: E731
    state = TrainingState(
        config=run.config,
        statistics=run.statistics,
        stores=list(run.settings.stores),
        instructions=dict(run.model.instruction_cache),
        model=cpu(run.model.state_dict()),
        ema=cpu(_ema_weights(run.ema)),
        ema_count=int(run.ema.n_averaged),
        optimizer=run.optimizer.state_dict(),
        schedule=run.schedule.state_dict(),
        step=run.step,
        losses=run.losses,
        evaluations=run.evaluations,
        validation_losses=run.validation_losses,
        best_success=run.best_success,
        rng=torch.get_rng_state(),
        rng_by_rank=rng_by_rank if run.context.enabled else None,
        cuda_rng=torch.cuda.get_rng_state(run.device) if run.device.type == "cuda" else None,
    )
    write_training_state(path, state)
    return path


def _ema_weights(ema) -> dict:
    return {
        k.removeprefix("module."): v for k, v in ema.state_dict().items() if k.startswith("module.")
    }


def evaluate_run(run: TrainingRun, logger: Logger | None = None) -> tuple[float, dict[str, float]]:
    """The EMA policy on every training task (seeded noise: the training RNG is untouched);
    returns the mean success rate over the tasks and the rate of each. The reports and the
    first ``eval_videos`` episodes' videos go to ``<out_dir>/eval/step<step>/``, and the
    videos to ``logger`` as ``eval/<task>``."""
    rates = {}
    for task, storage in zip(run.tasks, run.stores, strict=True):
        report = evaluate(
            run.ema.module,
            task,
            run.settings.eval_episodes,
            task_options=storage.attributes.get("task_options"),  # as the store was recorded
            video_episodes=run.settings.eval_videos,
            out_dir=run.out / "eval" / f"step{run.step}",
        )
        rates[task] = report.success_rate
        if logger is not None and report.video:
            for path in report.video.split(", "):
                log_video_file(logger, f"eval/{task}", path, run.step)
    run.ema.module.train()
    return sum(rates.values()) / len(rates), rates


def train(settings: TrainSettings) -> dict:
    """Train; returns {"checkpoint": path, "losses": [(step, loss)], "evaluations":
    [(step, mean success rate over the tasks)], "validation_losses": [(step, diffusion,
    kinematic)] (with ``validation_episodes``), "seconds": s, "rank", "world_size",
    "episodes" (this rank's shard, per store), "replicas_agree", "device"}.

    With ``validation_episodes=k`` each store's k episodes of the highest seeds are left out
    of training, and the loss on one fixed batch of their windows (fixed noise, eval mode) is
    logged at every ``log_every``. With ``eval_every`` the checkpoint of the best evaluation
    so far is kept as ``best.pt`` (the first of equal ones).

    Under ``torchrun`` (see `kstar_rl.distributed`) every rank trains a `DistributedDataParallel`
    replica on its own shard of the stores' episodes with ``batch_size`` windows per rank; rank
    0 writes the checkpoints and logs (losses averaged over the ranks) and runs the
    evaluations, and the replicas' weights are compared at every checkpoint (a mismatch stops
    the run).
    """
    run = build_run(settings)
    resume = settings.resume
    if resume == "latest":
        resume = str(run.out / "latest.pt") if (run.out / "latest.pt").exists() else None
    if resume:
        restore_run(run, resume)
    context = run.context
    logger = make_logger(settings.logger, run.out / "logs", "train") if context.is_main else None
    started = time.perf_counter()
    last = settings.steps if settings.stop_after is None else settings.stop_after + run.step
    last = min(settings.steps, last)
    bar = tqdm(
        total=settings.steps,
        initial=run.step,
        disable=not (settings.progress and context.is_main),
        unit="step",
    )
    run.model.train()
    while run.step < last:
        losses = train_step(run, [run.buffer.sample() for _ in range(settings.grad_accumulation)])
        step = run.step
        bar.update(1)
        if step % settings.log_every == 0 or step == settings.steps:
            # every rank takes part; the logs show the mean over the ranks' shards
            logged = mean_over_ranks(torch.stack([losses[k] for k in LOGGED]).float(), context)
            lr = run.schedule.get_last_lr()[0]
            bar.set_postfix(loss=f"{logged[:2].sum():.4f}", lr=f"{lr:.1e}")
            if logger is not None:
                for key, mean in zip(LOGGED, logged.tolist(), strict=True):
                    logger.log_scalar(key, mean, step=step)
                logger.log_scalar("lr", lr, step=step)
            if run.validation is not None and context.is_main:
                diffusion, kinematic = validation_losses(run)
                run.validation_losses.append((step, diffusion, kinematic))
                if logger is not None:
                    logger.log_scalar("val_loss_diffusion", diffusion, step=step)
                    logger.log_scalar("val_loss_kinematic", kinematic, step=step)
        if settings.eval_every and step % settings.eval_every == 0:
            improved = 0.0
            if context.is_main:
                mean, rates = evaluate_run(run, logger)
                run.evaluations.append((step, mean))
                bar.write(f"step {step}: success {mean:.0%} over {settings.eval_episodes} episodes")
                if logger is not None:
                    logger.log_scalar("eval_success_rate", mean, step=step)
                    if len(rates) > 1:
                        for task, rate in rates.items():
                            logger.log_scalar(f"eval_success_rate/{task}", rate, step=step)
                if mean > run.best_success:
                    run.best_success, improved = mean, 1.0
            # every rank learns whether rank 0's evaluation improved: saving is collective
            if mean_over_ranks(torch.tensor([improved]), context).item() > 0:
                save_run(run, "best.pt")
        if step % settings.checkpoint_every == 0:
            save_run(run, "latest.pt")
    bar.close()
    result = {
        "checkpoint": str(save_run(run, "latest.pt")),
        "losses": run.losses,
        "evaluations": run.evaluations,
        "validation_losses": run.validation_losses,
        "seconds": time.perf_counter() - started,
        "rank": context.rank,
        "world_size": context.world_size,
        "episodes": run.buffer.episodes()[0] if len(run.stores) == 1 else run.buffer.episodes(),
        "replicas_agree": run.agree,
        "device": str(run.device),
    }
    if run.step < settings.steps:  # stopped early: resume with resume="latest"
        return result
    result["checkpoint"] = str(save_run(run, "final.pt"))
    if context.is_main:  # the EMA policy alone, to share (`kstar_rl.modules.pretrained`)
        shared = run.ema.module.save_pretrained(run.out / "pretrained", tasks=run.tasks)
        result["pretrained"] = str(shared)
        (run.out / "config.json").write_text(
            json.dumps(
                {"settings": dataclasses.asdict(settings), "model": run.config.to_dict()},
                indent=1,
            )
        )
    return result
