"""`EvalSettings`: how a policy is evaluated, every value checked once, here.

`evaluate(model, task, episodes, settings)` takes one (or its fields as keywords, which replace
the defaults'); ``recipes/evaluate.py`` builds one from its yaml, which lists only the values
that differ from these defaults (`kstar_rl.recipe_settings.register_schema`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from kstar_rl.evaluation.report import EVAL_SEED_OFFSET
from kstar_rl.modules.config import SAMPLERS
from kstar_rl.setting_checks import check_integers

COLLECTORS = ("sync", "multisync")
BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class EvalSettings:
    """Every setting of `evaluate` but the policy, the task and the episode count."""

    first_seed: int = EVAL_SEED_OFFSET  # seeds first_seed .. first_seed + episodes - 1
    steps: int | None = None  # sampling steps (None: the model's config)
    sampler: str | None = None  # "ddpm" or "ddim" (None: the model's config)
    # keyframes of each predicted chunk executed before sampling again (1: replan every one)
    n_execute: int = 1
    # ACT's temporal ensembling weight k (e.g. 0.01): every chunk's prediction for a keyframe
    # averaged (replans at each keyframe; n_execute 1)
    ensemble: float | None = None
    ik_posture: bool = False  # seed and pull the controller's IK toward the predicted joints
    task_options: dict = field(default_factory=dict)  # the task's constructor options
    video_episodes: int = 2  # the first seeds filmed (with out_dir)
    out_dir: str | None = None  # reports and videos (None: nothing written)
    workers: int = 1  # envs stepped in parallel (ParallelEnv workers or collector processes)
    collector: str = "sync"  # sync: Collector over a ParallelEnv; multisync: MultiSyncCollector
    device: str | None = None  # where the policy runs (None: where it is); envs step on the CPU
    backend: str = "local"  # local, or ray: the seeds sharded over Ray workers
    address: str | None = None  # with backend="ray": a cluster (None: RAY_ADDRESS or local)

    def __post_init__(self):
        check_integers(self, ("n_execute", "workers"), 1)
        check_integers(self, ("steps",), 1, nullable=True)
        check_integers(self, ("first_seed", "video_episodes"), 0)
        if self.ensemble is not None and not (
            isinstance(self.ensemble, int | float) and self.ensemble >= 0
        ):
            raise ValueError(f"ensemble must be a number >= 0 or None, got {self.ensemble!r}")
        if self.collector not in COLLECTORS:
            raise ValueError(f"collector must be one of {COLLECTORS}, got {self.collector!r}")
        if self.sampler is not None and self.sampler not in SAMPLERS:
            raise ValueError(
                f"sampler must be one of {sorted(SAMPLERS)} or None, got {self.sampler!r}"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        object.__setattr__(self, "task_options", dict(self.task_options or {}))
        if self.out_dir is not None:
            object.__setattr__(self, "out_dir", str(self.out_dir))

    def replace(self, **changes) -> EvalSettings:
        return dataclasses.replace(self, **changes)
