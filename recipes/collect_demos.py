"""Collect scripted-expert demonstrations into Zarr stores, one per task.

    python recipes/collect_demos.py 'tasks=[lift_ball,push_box]' episodes=100 workers=2
    python recipes/collect_demos.py 'tasks=[lift_ball]' 'cameras=[front]' image_size=64

Settings: recipes/config/collect_demos.yaml (hydra). Each task goes to ``<out>/<task>.zarr``.
Rerunning the same command after an interruption resumes: committed episodes stay, and
collection goes on from the next seed. Only successful episodes are kept; the failed seeds and
their reasons are printed and kept in the store.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path

import hydra
from omegaconf import DictConfig
from tqdm import tqdm

from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.envs.experts import EXPERTS


@hydra.main(config_path="config", config_name="collect_demos", version_base=None)
def main(cfg: DictConfig) -> None:
    tasks = list(cfg.tasks)
    unknown = sorted(set(tasks) - set(EXPERTS))
    if unknown:
        raise ValueError(f"no expert for task(s) {unknown}; experts: {sorted(EXPERTS)}")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    for task in tasks:
        config = CollectionConfig(
            task=task,
            episodes=int(cfg.episodes),
            first_seed=int(cfg.first_seed),
            workers=int(cfg.workers),
            cameras=tuple(cfg.cameras),
            image_size=int(cfg.image_size),
            depth=bool(cfg.depth),
        )
        store = out / f"{task}.zarr"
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
