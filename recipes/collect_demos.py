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
from kstar_rl.envs.scene import CAMERAS
from kstar_rl.recipe_settings import (
    COUNT,
    FLAG,
    IMPORTS,
    SEED,
    Setting,
    check_settings,
    exits_on_bad_settings,
)
from kstar_rl.training import PRESETS

SETTINGS = {
    "imports": IMPORTS,
    "tasks": Setting(list, item=str, choices=lambda: sorted(EXPERTS)),
    "episodes": Setting(int, minimum=0),
    "out": Setting(str),
    "workers": COUNT,
    "first_seed": SEED,
    "preset": Setting(str, choices=sorted(PRESETS), nullable=True),
    "cameras": Setting(list, item=str, choices=CAMERAS),
    "image_size": Setting(int, minimum=8),
    "depth": FLAG,
    "points": FLAG,
    "zoom": Setting(dict, nullable=True),
    "progress": FLAG,
    "keep_arm_contact": FLAG,
    "backend": Setting(str, choices=("local", "ray")),
    "address": Setting(str, nullable=True),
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
        common = dict(
            first_seed=int(cfg.first_seed),
            workers=int(cfg.workers),
            keep_arm_contact=bool(cfg.keep_arm_contact),
            backend=cfg.backend,
            address=cfg.address,
        )
        if cfg.preset is not None:  # record exactly what the preset's policy observes
            observation = PRESETS[cfg.preset].model().observation
            config = CollectionConfig.for_policy(task, int(cfg.episodes), observation, **common)
        else:
            config = CollectionConfig(
                task=task,
                episodes=int(cfg.episodes),
                cameras=tuple(cfg.cameras),
                image_size=int(cfg.image_size),
                depth=bool(cfg.depth),
                points=bool(cfg.points),
                **common,
            )
        if cfg.zoom:  # those cameras' centre crops, with a preset or without
            config = dataclasses.replace(config, zoom=OmegaConf.to_container(cfg.zoom))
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


if __name__ == "__main__":
    main()
