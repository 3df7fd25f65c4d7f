"""A reproduction run's settings, as the cells, stores and tables read them: `ReproduceSettings`
(recipes/reproduce.py checks the composed config by its rules first)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from omegaconf import DictConfig, OmegaConf


@dataclasses.dataclass(frozen=True)
class ReproduceSettings:
    """One reproduction run's settings as plain Python values (lists and dicts, never Hydra's
    containers). recipes/config/reproduce.yaml gives their defaults and explains each (the
    fields are its keys); build one with `from_config`."""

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
