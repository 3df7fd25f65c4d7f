"""Evaluate a checkpoint on seeded episodes (seeds disjoint from the demonstrations).

    python recipes/evaluate.py checkpoint=outputs/train/run1/final.pt episodes=100 workers=2
    python recipes/evaluate.py checkpoint=... device=cuda   # the policy on a GPU, envs on CPU
    python recipes/evaluate.py checkpoint=outputs/train/run1/pretrained   # a pretrained folder

A multi-task checkpoint is evaluated on each of its training tasks in turn (or on ``task``).
The envs render what the policy observes (its cameras, size and modalities) and carry its
instruction's feature, cached in the checkpoint: no text model is loaded.

Episodes run in a TorchRL collector: ``collector=sync`` (a `Collector` over a `ParallelEnv` of
``workers`` envs, the policy in this process) or ``collector=multisync`` (`MultiSyncCollector`,
one policy copy per worker process).

Prints the success table (rate with its 95% Wilson interval, IK-failure and self-collision
rates, mean keyframe steps); writes <task>_evaluation.json and mp4 videos of the first
rollouts (GIF without ffmpeg).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import hydra
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from kstar_rl.checkpoints import checkpoint_stores, load_checkpoint, load_policy
from kstar_rl.data import ZarrStorage
from kstar_rl.envs.tasks import TASKS
from kstar_rl.evaluation import BACKENDS, COLLECTORS, evaluate
from kstar_rl.modules.config import SAMPLERS
from kstar_rl.modules.pretrained import is_pretrained_folder, pretrained_tasks
from kstar_rl.recipe_settings import (
    COUNT,
    FLAG,
    IMPORTS,
    SEED,
    Setting,
    check_settings,
    exits_on_bad_settings,
)

SETTINGS = {
    "imports": IMPORTS,
    "checkpoint": Setting(str, exists=True),
    "task": Setting(str, choices=lambda: sorted(TASKS), nullable=True),
    "device": Setting(str),
    "episodes": COUNT,
    "first_seed": SEED,
    "steps": Setting(int, minimum=1, nullable=True),
    "sampler": Setting(str, choices=sorted(SAMPLERS), nullable=True),
    "ik_posture": FLAG,
    "n_execute": COUNT,
    "ensemble": Setting(float, minimum=0, nullable=True),
    "backend": Setting(str, choices=BACKENDS),
    "address": Setting(str, nullable=True),
    "video_episodes": Setting(int, minimum=0),
    "ema": FLAG,
    "workers": COUNT,
    "collector": Setting(str, choices=COLLECTORS),
    "progress": FLAG,
}


@hydra.main(config_path="config", config_name="evaluate", version_base=None)
@exits_on_bad_settings
def main(cfg: DictConfig) -> None:
    check_settings(OmegaConf.to_container(cfg, resolve=True), SETTINGS, "evaluate")
    if cfg.task:
        tasks = [cfg.task]
    elif is_pretrained_folder(cfg.checkpoint):
        tasks = pretrained_tasks(cfg.checkpoint)
        if not tasks:
            raise ValueError(f"{cfg.checkpoint} records no training task: give task=<name>")
    else:
        stores = checkpoint_stores(load_checkpoint(cfg.checkpoint))
        tasks = [ZarrStorage(store).attributes["task"] for store in stores]
    model = load_policy(cfg.checkpoint, use_ema=cfg.ema, device=cfg.device)
    for task in tasks:
        evaluate_task(cfg, model, task)


def evaluate_task(cfg: DictConfig, model, task: str) -> None:
    with tqdm(total=cfg.episodes, unit="episode", disable=not cfg.progress, desc=task) as bar:

        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)

        report = evaluate(
            model,
            task,
            cfg.episodes,
            cfg.first_seed,
            cfg.steps,
            cfg.video_episodes,
            cfg.out_dir,
            progress=progress,
            workers=cfg.workers,
            collector=cfg.collector,
            sampler=cfg.sampler,
            task_options=OmegaConf.to_container(cfg.task_options),
            ik_posture=cfg.ik_posture,
            n_execute=cfg.n_execute,
            ensemble=cfg.ensemble,
            backend=cfg.backend,
            address=cfg.address,
        )
    print(report.table())
    print(f"results: {cfg.out_dir}/{task}_evaluation.json; video: {report.video}")


if __name__ == "__main__":
    main()
