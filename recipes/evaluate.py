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

import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import hydra
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from kstar_rl.checkpoints import checkpoint_stores, load_checkpoint, load_policy
from kstar_rl.data import ZarrStorage
from kstar_rl.envs.tasks import TASKS
from kstar_rl.evaluation import EvalSettings, evaluate
from kstar_rl.modules.pretrained import is_pretrained_folder, pretrained_tasks
from kstar_rl.recipe_settings import (
    COUNT,
    FLAG,
    IMPORTS,
    Setting,
    SettingsError,
    check_settings,
    exits_on_bad_settings,
    register_schema,
)

# the recipe's own keys beside EvalSettings' fields (recipes/config/evaluate.yaml starts from them)
RECIPE_KEYS = {
    "checkpoint": "???",  # a checkpoint (.pt), a pretrained folder or a Hub repository id
    "task": None,  # default: every task of the checkpoint's training stores, in turn
    "episodes": 20,
    "ema": True,  # the EMA weights of a checkpoint
    "progress": True,
    "imports": [],  # modules that register tasks, robots or encoders (docs/extending.md)
}
register_schema("evaluate_settings", EvalSettings, **RECIPE_KEYS)
# what only the recipe checks; EvalSettings checks its own fields
SETTINGS = {
    "imports": IMPORTS,
    "checkpoint": Setting(str, exists=True),
    "task": Setting(str, choices=lambda: sorted(TASKS), nullable=True),
    "episodes": COUNT,
    "ema": FLAG,
    "progress": FLAG,
}
EVAL_FIELDS = [f.name for f in dataclasses.fields(EvalSettings)]


@hydra.main(config_path="config", config_name="evaluate", version_base=None)
@exits_on_bad_settings
def main(cfg: DictConfig) -> None:
    values = OmegaConf.to_container(cfg, resolve=True)
    check_settings(values, SETTINGS, "evaluate")
    try:
        settings = EvalSettings(**{k: values[k] for k in EVAL_FIELDS})
    except (TypeError, ValueError) as error:  # the dataclass's own checks, refused alike
        raise SettingsError(f"evaluate: bad settings\n  {error}") from error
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
        evaluate_task(cfg, settings, model, task)


def evaluate_task(cfg: DictConfig, settings: EvalSettings, model, task: str) -> None:
    with tqdm(total=cfg.episodes, unit="episode", disable=not cfg.progress, desc=task) as bar:

        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)

        report = evaluate(model, task, cfg.episodes, settings, progress=progress)
    print(report.table())
    print(f"results: {cfg.out_dir}/{task}_evaluation.json; video: {report.video}")


if __name__ == "__main__":
    main()
