"""Collect scripted-expert demonstrations into Zarr stores, one per task.

    python recipes/collect_demos.py 'tasks=[lift_ball,push_box]' episodes=100 workers=2
    python recipes/collect_demos.py 'tasks=[lift_ball]' 'cameras=[front]' image_size=64
    python recipes/collect_demos.py 'tasks=[lift_ball]' preset=image_cpu   # what it observes
    python recipes/collect_demos.py 'tasks=[lift_ball]' out=s3://bucket/demos \
        hydra.run.dir=outputs/collect   # an object store (docs/scaling.md)

Settings: recipes/config/collect_demos.yaml (hydra). Each task goes to ``<out>/<task>.zarr``.
Rerunning the same command after an interruption resumes: committed episodes stay, and
collection goes on from the next seed. Only successful episodes without arm-arm contact are
kept (``keep_arm_contact=true`` keeps those too); the refused seeds and their reasons are
printed and kept in the store.
"""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.envs.experts import EXPERTS
from kstar_rl.recipe_settings import (
    FLAG,
    IMPORTS,
    Setting,
    SettingsError,
    check_settings,
    exits_on_bad_settings,
    register_schema,
)
from kstar_rl.training import PRESETS

# the recipe's own keys beside CollectionConfig's fields (its ``task`` is each of ``tasks``);
# recipes/config/collect_demos.yaml starts from them
RECIPE_KEYS = {
    # a store per task, <out>/<task>.zarr: the five Panda tasks and the two ALOHA ones
    "tasks": [
        "lift_ball",
        "push_box",
        "handover_item_easy",
        "pick_laptop",
        "sweep_dustpan",
        "aloha_handover_item_easy",
        "aloha_lift_plate",
    ],
    "out": "data/demos",
    # cpu, image_cpu or paper: record what that policy observes (cameras, image_size, depth
    # and points are then the preset's)
    "preset": None,
    "zoom": None,  # {camera: factor}: that camera's centre crop of 1/factor of its field
    "task_options": {},  # every task's options, e.g. +task_options.start_posture=0.3
    "progress": True,
    "imports": [],  # modules that register tasks, robots or encoders (docs/extending.md)
}
register_schema("collect_demos_settings", CollectionConfig, exclude=("task",), **RECIPE_KEYS)
# what only the recipe checks; CollectionConfig checks its own fields
SETTINGS = {
    "imports": IMPORTS,
    "tasks": Setting(list, item=str, choices=lambda: sorted(EXPERTS)),
    "out": Setting(str),
    "preset": Setting(str, choices=sorted(PRESETS), nullable=True),
    "zoom": Setting(dict, nullable=True),
    "task_options": Setting(dict),
    "progress": FLAG,
}


@hydra.main(config_path="config", config_name="collect_demos", version_base=None)
@exits_on_bad_settings
def main(cfg: DictConfig) -> None:
    check_settings(OmegaConf.to_container(cfg, resolve=True), SETTINGS, "collect_demos")
    tasks = list(cfg.tasks)
    remote = "://" in str(cfg.out)  # an object-store URL (s3://bucket/demos): no folder to make
    if not remote:
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
    for task in tasks:
        try:
            config = collection_config(cfg, task)
        except (TypeError, ValueError) as error:  # the dataclass's own checks, refused alike
            raise SettingsError(f"collect_demos: bad settings\n  {error}") from error
        store = (
            f"{str(cfg.out).rstrip('/')}/{task}.zarr" if remote else Path(cfg.out) / f"{task}.zarr"
        )
        with tqdm(total=config.episodes, desc=task, disable=not cfg.progress, unit="ep") as bar:

            def progress(committed: int, failed: int, bar=bar) -> None:
                bar.n = committed
                bar.set_postfix(failed=failed)
                bar.refresh()

            report = collect(str(store), config, progress)
        print(
            f"{task}: {report.committed} episodes in {store} ({report.added} added, "
            f"{len(report.failed)} failed, {report.seconds:.1f} s)"
        )
        for seed, reason in sorted(report.failed.items()):
            print(f"  seed {seed}: {reason}")


def collection_config(cfg: DictConfig, task: str) -> CollectionConfig:
    """``task``'s collection as the settings say (a preset's observation, when one is named)."""
    common = dict(
        episodes=cfg.episodes,
        first_seed=cfg.first_seed,
        workers=cfg.workers,
        keep_arm_contact=cfg.keep_arm_contact,
        backend=cfg.backend,
        address=cfg.address,
        task_options=OmegaConf.to_container(cfg.task_options),
    )
    if cfg.preset is not None:  # record exactly what the preset's policy observes
        observation = PRESETS[cfg.preset].model().observation
        config = CollectionConfig.for_policy(task, observation=observation, **common)
    else:
        config = CollectionConfig(
            task=task,
            cameras=tuple(cfg.cameras),
            image_size=cfg.image_size,
            depth=cfg.depth,
            points=cfg.points,
            **common,
        )
    if cfg.zoom:  # those cameras' centre crops, with a preset or without
        config = dataclasses.replace(config, zoom=OmegaConf.to_container(cfg.zoom))
    return config


if __name__ == "__main__":
    main()
