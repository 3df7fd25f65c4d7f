"""A reproduction run's settings, as the cells, stores and tables read them: `ReproduceSettings`,
every default and every value check in one place (recipes/reproduce.py registers it as its
Hydra schema; its yaml sets nothing beyond it)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import field
from typing import Any

from omegaconf import DictConfig, OmegaConf

from kstar_rl.data.windows import JOINT_TARGETS
from kstar_rl.setting_checks import check_integers
from kstar_rl.training import PRESETS


@dataclasses.dataclass(frozen=True)
class ReproduceSettings:
    """One reproduction run's settings as plain Python values (lists and dicts, never Hydra's
    containers); build one from a composed config with `from_config`."""

    suite: str = "main"  # main, state, demos, chunk, history, lambda, components, all
    preset: str = "cpu"  # cpu (low-dim + object poses) or image_cpu (2 x 64 px RGB-D, no poses)
    variants: list[str] | None = None  # a subset of the suite's variants, e.g. [dp_ee]; None: all
    tasks: list[str] = field(
        default_factory=lambda: [
            "lift_ball",
            "push_box",
            "handover_item_easy",
            "pick_laptop",
            "sweep_dustpan",
        ]
    )
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    demos: int = 100
    steps: int = 3000
    batch_size: int = 64
    episodes: int = 20
    # also evaluate every cell on `episodes` seeds from this one (e.g. 200000), into
    # <cell>/keptback: seeds nobody looked at while choosing settings
    keptback_seed: int | None = None
    finished_only: bool = False  # tabulate the finished cells, list the others as not run
    store_from_other_code: bool = False  # train on a store found by name that other code wrote
    eval_every: int = 1000  # success vs training step (the supplement's Figure C)
    eval_episodes: int = 10
    eval_videos: int = 0  # episodes of each training-time evaluation filmed (a table's: none)
    workers: int = 2
    # the kinematic targets: IK of each command (label) or the joints reached (measured)
    joint_target: str = "label"
    anchor_last: bool = False  # train on each demo's final state too (TrainSettings.anchor_last)
    start_weight: float = 1.0  # episode-start windows drawn so many times as often
    # every task's options for demonstrations and evaluations alike, e.g.
    # +task_options.start_posture=0.3 (varied starts); a store of their own
    task_options: dict = field(default_factory=dict)
    progress: bool = False
    data_dir: str = "data/demos"
    out_dir: str = "outputs/reproduce"
    # KStarConfig overrides for every cell (the variant's own win), e.g.
    # +model.vision.encoder=keypoints; part of what a reused cell must match
    model: dict = field(default_factory=dict)
    imports: list[str] = field(default_factory=list)  # modules that register tasks or robots

    @property
    def warmup_steps(self) -> int:
        """The learning-rate warmup of every cell: a tenth of the run, at most the presets' 500
        (the presets' own warmups are sized for their 6k-150k steps, not a table's 3k)."""
        return min(500, self.steps // 10)

    def __post_init__(self):
        counts = ("demos", "steps", "batch_size", "episodes", "eval_episodes", "workers")
        check_integers(self, counts, 1)
        check_integers(self, ("eval_every", "eval_videos"), 0)
        check_integers(self, ("keptback_seed",), 0, nullable=True)
        if not isinstance(self.seeds, list) or not self.seeds:
            raise ValueError(f"seeds must be a non-empty list of integers, got {self.seeds!r}")
        bad = [s for s in self.seeds if isinstance(s, bool) or not isinstance(s, int) or s < 0]
        if bad:
            raise ValueError(f"seeds must be integers >= 0, got {bad[0]!r}")
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.joint_target not in JOINT_TARGETS:
            raise ValueError(
                f"joint_target must be one of {JOINT_TARGETS}, got {self.joint_target!r}"
            )
        if isinstance(self.start_weight, bool) or not isinstance(self.start_weight, int | float):
            raise ValueError(f"start_weight must be a number, got {self.start_weight!r}")
        flags = ("finished_only", "store_from_other_code", "anchor_last", "progress")
        for name in flags:
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        for name in ("task_options", "model"):
            if not isinstance(getattr(self, name), Mapping):
                raise ValueError(f"{name} must be a mapping, got {getattr(self, name)!r}")
        if self.variants is not None and not isinstance(self.variants, list):
            raise ValueError(f"variants must be a list or null, got {self.variants!r}")

    @classmethod
    def from_config(cls, cfg: DictConfig | Mapping[str, Any]) -> ReproduceSettings:
        """The settings of a composed configuration (Hydra's, or a plain mapping); keys that
        are not settings (``hydra``, an added ``+name=value``) are left out, as the recipe
        always has."""
        values = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in values.items() if k in names})

    @classmethod
    def from_overrides(cls, *overrides: str) -> ReproduceSettings:
        """The defaults under dotted ``overrides`` (``"steps=4"``, ``"model.use_graph=false"``),
        as the recipe's command line gives them."""
        defaults = OmegaConf.create(dataclasses.asdict(cls()))
        return cls.from_config(OmegaConf.merge(defaults, OmegaConf.from_dotlist(list(overrides))))
