"""A reproduction run's settings: the rules `recipes/reproduce.py` checks them by, and the frozen
`ReproduceSettings` the cells, stores and tables read them from."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from omegaconf import DictConfig, OmegaConf

from kstar_rl.envs.experts import EXPERTS
from kstar_rl.experiments.suites import SUITES
from kstar_rl.recipe_settings import COUNT, FLAG, IMPORTS, Setting
from kstar_rl.training import PRESETS

# recipes/config/reproduce.yaml's keys, each with its rule (`kstar_rl.recipe_settings`)
SETTINGS = {
    "imports": IMPORTS,
    "suite": Setting(str, choices=[*SUITES, "all"]),
    "preset": Setting(str, choices=sorted(PRESETS)),
    "variants": Setting(list, item=str, nullable=True),
    "tasks": Setting(list, item=str, choices=lambda: sorted(EXPERTS)),
    "seeds": Setting(list, item=int, minimum=0),
    "demos": COUNT,
    "steps": COUNT,
    "batch_size": COUNT,
    "episodes": COUNT,
    "keptback_seed": Setting(int, minimum=0, nullable=True),
    "finished_only": FLAG,
    "store_from_other_code": FLAG,
    "eval_every": Setting(int, minimum=0),
    "eval_episodes": COUNT,
    "eval_videos": Setting(int, minimum=0),
    "workers": COUNT,
    "anchor_last": FLAG,
    "joint_target": Setting(str, choices=["label", "measured"]),
    "start_weight": Setting(float),
    "task_options": Setting(dict),
    "progress": FLAG,
    "data_dir": Setting(str),
    "out_dir": Setting(str),
    "model": Setting(dict),
}


@dataclasses.dataclass(frozen=True)
class ReproduceSettings:
    """One reproduction run's settings as plain Python values (lists and dicts, never Hydra's
    containers). recipes/config/reproduce.yaml gives their defaults and explains each (the
    fields are its keys, one rule each in `SETTINGS`); build one with `from_config`."""

    suite: str
    preset: str
    variants: list[str] | None  # a subset of the suite's variants; None: all
    tasks: list[str]
    seeds: list[int]
    demos: int
    steps: int
    batch_size: int
    episodes: int
    keptback_seed: int | None
    finished_only: bool
    store_from_other_code: bool
    eval_every: int
    eval_episodes: int
    eval_videos: int
    workers: int
    anchor_last: bool
    joint_target: str
    start_weight: float
    task_options: dict
    progress: bool
    data_dir: str
    out_dir: str
    model: dict
    imports: list[str]

    @classmethod
    def from_config(cls, cfg: DictConfig | Mapping[str, Any]) -> ReproduceSettings:
        """The settings of a composed configuration (Hydra's, or a plain mapping); keys that
        are not settings (``hydra``, an added ``+name=value``) are left out, as the recipe
        always has."""
        values = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in values.items() if k in names})
